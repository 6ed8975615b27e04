//! `deer collect`: run the vector env under a config's physics schedule with a uniform random policy
//! and log every episode. (The learning `deer train` builds on the same loop.)

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;

use crate::config::Config;
use crate::csvio::Csv;
use crate::csvio::Row;
use crate::env::{Env, StepBatch, VecEnv, random_actions};
use crate::rng::Rng;
use crate::run_dir::{CONFIG, EPISODES};
use crate::train::rows::EpisodeRow;

/// Step the copies with uniform random actions for `total_steps`, logging every episode into a new
/// run directory under `out`; progress goes to stderr, the returned summary is the caller's.
pub fn collect(cfg: &Config, out: &Path) -> Result<serde_json::Value> {
    cfg.validate()?;
    let (dir, _lock) = crate::run_dir::create(out, &cfg.env.task.to_string(), cfg.seed, "random")?;
    std::fs::write(dir.join(CONFIG), cfg.to_toml())
        .with_context(|| format!("writing {}", dir.join(CONFIG).display()))?;
    let mut vec = VecEnv::new(
        cfg.env.task,
        cfg.env.num_envs,
        cfg.seed,
        cfg.env.threads,
        cfg.env.schedule()?,
    )?;
    let probe = Env::new(cfg.env.task)?;
    let mut rng = Rng::new(cfg.seed, crate::rng::streams::COLLECT);
    let mut w = Csv::create(&dir.join(EPISODES), EpisodeRow::header())?;
    let phases = vec.schedule().changes.len() + 1;
    let (mut sums, mut counts) = (vec![0.0f64; phases], vec![0u64; phases]);
    let mut batch = StepBatch::default();
    let t0 = Instant::now();
    let total = cfg.total_steps;
    let mut next_report = total / 10;
    while vec.global_step() < total {
        let actions = random_actions(&probe, vec.num_envs(), 1, &mut rng).remove(0);
        vec.step(&actions, &mut batch)?;
        for e in &batch.episodes {
            w.put(&EpisodeRow {
                global_step: vec.global_step(),
                env_id: e.env_id,
                ret: e.ret,
                length: e.len as u64,
                phase: e.phase,
            })?;
            sums[e.phase as usize] += e.ret;
            counts[e.phase as usize] += 1;
        }
        if vec.global_step() >= next_report {
            let sps = vec.global_step() as f64 / t0.elapsed().as_secs_f64();
            crate::train::log::progress_line(&format!(
                "step {:>9}/{total}  phase {:?}  episodes {}  SPS {sps:.0}",
                vec.global_step(),
                vec.max_phase(),
                counts.iter().sum::<u64>()
            ));
            next_report += (total / 10).max(1);
        }
    }
    w.flush()?;
    let wall = t0.elapsed().as_secs_f64();
    let per_phase: Vec<_> = (0..phases)
        .map(|p| json!({"phase": p, "episodes": counts[p], "mean_return": if counts[p] > 0 { sums[p] / counts[p] as f64 } else { f64::NAN }}))
        .collect();
    Ok(json!({
        "run_dir": dir.display().to_string(),
        "task": cfg.env.task.name(),
        "env_steps": vec.global_step(),
        "env_steps_per_s": vec.global_step() as f64 / wall,
        "phases": per_phase,
    }))
}
