//! `deer tasks` and `deer rollout`: the environments on their own.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow, bail};

use deer::env::{Env, PhysicsScale, Task};

/// `deer tasks`
pub fn tasks() -> Result<ExitCode> {
    println!(
        "{:<30} {:<26} {:>4} {:>4} {:>10}  action bounds",
        "task", "gymnasium", "obs", "act", "frame_skip"
    );
    for t in Task::ALL {
        let s = t.spec();
        let b = Env::new(t)?.action_bounds();
        let (lo, hi) = (
            b.iter().map(|x| x[0]).fold(f64::INFINITY, f64::min),
            b.iter().map(|x| x[1]).fold(f64::NEG_INFINITY, f64::max),
        );
        println!(
            "{:<30} {:<26} {:>4} {:>4} {:>10}  [{lo}, {hi}]",
            s.name, s.gymnasium_id, s.obs_dim, s.act_dim, s.frame_skip
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct RolloutArgs {
    /// Task name (see `deer tasks`)
    #[arg(long)]
    task: Task,
    /// CSV with one action row per step
    #[arg(long)]
    actions: PathBuf,
    /// CSV with one row: qpos then qvel (default: the model's reset state without noise)
    #[arg(long)]
    init_state: Option<PathBuf>,
    /// Physics scaling relative to the model's defaults, e.g. friction=1.5,damping=2
    #[arg(long, default_value = "friction=1,damping=1")]
    physics: String,
    /// Change the physics inside the episode: from action row STEP (from 0) on, run under these
    /// scales (relative to the defaults), e.g. 20:friction=0.5,damping=3
    #[arg(long, value_name = "STEP:SCALES")]
    physics_change: Option<String>,
    /// Output CSV: step,reward,terminated,truncated,obs_0,...
    #[arg(long)]
    out: PathBuf,
}

/// `deer rollout`
pub fn rollout(a: RolloutArgs) -> Result<ExitCode> {
    let spec = a.task.spec();
    let physics = PhysicsScale::parse(&a.physics)?;
    physics.check_for(a.task, "--physics")?;
    let change = a
        .physics_change
        .as_deref()
        .map(deer::rollout::MidEpisodeChange::parse)
        .transpose()?;
    if let Some(c) = &change {
        c.scale.check_for(a.task, "--physics-change")?;
    }
    let acts = deer::csvio::read_matrix(&a.actions, Some(spec.act_dim), "actions")?;
    if acts.is_empty() {
        bail!(
            "actions file {}: no action rows (an empty file, or only a header line); one row of {} \
             numbers per step",
            a.actions.display(),
            spec.act_dim
        );
    }
    let init = a.init_state.as_deref().map(read_initial_state).transpose()?;
    let rows = deer::rollout::rollout(a.task, &acts, init.as_deref(), physics, change)?;
    deer::rollout::write_rollout(&a.out, &rows, spec.obs_dim).context("writing the rollout")?;
    let last = rows.last();
    eprintln!(
        "{} steps, terminated={}, truncated={} -> {}",
        rows.len(),
        last.is_some_and(|r| r.terminated),
        last.is_some_and(|r| r.truncated),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The one row (qpos then qvel) of an initial-state file.
fn read_initial_state(p: &std::path::Path) -> Result<Vec<f64>> {
    let rows = deer::csvio::read_matrix(p, None, "initial state")?;
    let [row] = <[Vec<f64>; 1]>::try_from(rows).map_err(|r| {
        anyhow!(
            "initial state file {}: expected exactly one row (qpos then qvel), found {}",
            p.display(),
            r.len()
        )
    })?;
    Ok(row)
}
