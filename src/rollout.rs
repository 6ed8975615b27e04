//! `deer rollout`: one episode from a given state with given actions, for parity checks.

use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::env::{Env, PhysicsScale, Task};

pub struct RolloutRow {
    pub step: usize,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub obs: Vec<f64>,
}

/// A physics change inside the episode: from action row `at` (counted from 0) on, the episode runs
/// under `scale` (relative to the model's defaults, as `env.changes` with `apply = "immediate"`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MidEpisodeChange {
    pub at: usize,
    pub scale: PhysicsScale,
}

impl MidEpisodeChange {
    /// Parse `K:friction=X,damping=Y` (`--physics-change`).
    pub fn parse(s: &str) -> Result<MidEpisodeChange> {
        let Some((at, scale)) = s.split_once(':') else {
            bail!("--physics-change '{s}': expected STEP:friction=X,damping=Y (e.g. 20:friction=0.5)");
        };
        let at = at.trim().parse().map_err(|_| {
            anyhow::anyhow!("--physics-change '{s}': the step '{at}' is not a whole number >= 0")
        })?;
        let scale = PhysicsScale::parse(scale).context("--physics-change")?;
        Ok(MidEpisodeChange { at, scale })
    }
}

/// Run one episode: from `init` (qpos then qvel; `None` = the model's reset state without noise)
/// under `physics` (then `change`, if given), with one action row per step; stops at termination,
/// truncation or the last row.
pub fn rollout(
    task: Task,
    actions: &[Vec<f64>],
    init: Option<&[f64]>,
    physics: PhysicsScale,
    change: Option<MidEpisodeChange>,
) -> Result<Vec<RolloutRow>> {
    let mut env = Env::new(task)?;
    env.set_physics(physics);
    if let Some(state) = init {
        let nq = env.nq();
        if state.len() != nq + env.nv() {
            bail!(
                "{task}: initial state has {} values, expected qpos ({nq}) then qvel ({})",
                state.len(),
                env.nv()
            );
        }
        env.reset_to(&state[..nq], &state[nq..])?;
    }
    let mut rows = Vec::new();
    for (i, a) in actions.iter().enumerate() {
        if let Some(c) = change.filter(|c| c.at == i) {
            env.set_physics(c.scale);
        }
        let o = env.step(a).with_context(|| format!("action row {}", i + 1))?;
        rows.push(RolloutRow {
            step: i,
            reward: o.reward,
            terminated: o.terminated,
            truncated: o.truncated,
            obs: env.observation(),
        });
        if o.terminated || o.truncated {
            break;
        }
    }
    Ok(rows)
}

/// `step,reward,terminated,truncated,obs_0..` with shortest round-trip (exact) f64 text, written
/// atomically (no partial file is left if it cannot be written).
pub fn write_rollout(path: &Path, rows: &[RolloutRow], obs_dim: usize) -> Result<()> {
    use std::fmt::Write as _;
    if path.is_dir() {
        bail!(
            "--out {}: is a directory; give a file name, e.g. {}/rollout.csv",
            path.display(),
            path.display()
        );
    }
    let mut text = String::from("step,reward,terminated,truncated");
    for i in 0..obs_dim {
        write!(text, ",obs_{i}")?;
    }
    text.push('\n');
    for r in rows {
        write!(
            text,
            "{},{:?},{},{}",
            r.step, r.reward, r.terminated as u8, r.truncated as u8
        )?;
        for x in &r.obs {
            write!(text, ",{x:?}")?;
        }
        text.push('\n');
    }
    crate::checkpoint::write_atomic(path, text.as_bytes())
}
