//! `deer bench ...`: throughput figures printed as one JSON object.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::json;

use crate::env::{Env, PhysicsSchedule, StepBatch, Task, VecEnv};
use crate::rng::Rng;

/// Uniform random actions within the task's bounds: `rows` vector steps of `envs * act_dim`.
pub fn random_actions(env: &Env, envs: usize, rows: usize, rng: &mut Rng) -> Vec<Vec<f32>> {
    let b = env.action_bounds();
    (0..rows)
        .map(|_| {
            (0..envs)
                .flat_map(|_| {
                    b.iter()
                        .map(|[l, h]| rng.uniform_range(*l, *h) as f32)
                        .collect::<Vec<_>>()
                })
                .collect()
        })
        .collect()
}

/// Vector-env throughput against plain `mj_step` on the same model.
///
/// `raw_mj_steps_per_s` times only the `mj_step` calls of one copy driven by the same random controls
/// (reset with Gymnasium's noise whenever the task's termination rule fires, so the states visited
/// match the env's). `overhead_ratio` = (wall time x threads / env steps) / (frame_skip / raw rate):
/// the CPU time one env step costs over the physics it must do (1.0 = no overhead). Env and raw
/// timings alternate in 20 rounds and each side keeps its fastest round, so a noisy neighbour or a
/// clock change skews both alike.
pub fn bench_env(
    task: Task,
    envs: usize,
    threads: usize,
    steps: usize,
    seed: u64,
) -> Result<serde_json::Value> {
    const ROUNDS: usize = 20;
    let spec = task.spec();
    let mut vec = VecEnv::new(task, envs, seed, threads, PhysicsSchedule::default())?;
    let threads = vec.threads();
    let mut rng = Rng::new(seed, 1);
    let mut raw_env = Env::new(task)?;
    raw_env.reset(&mut rng);
    let ring = random_actions(&raw_env, envs, 64, &mut rng);
    let mut batch = StepBatch::default();
    for a in ring.iter().take(20) {
        vec.step(a, &mut batch)?;
    }
    let per_round = steps.div_ceil(ROUNDS);
    let raw_per_round = (per_round * envs / threads).max(200);
    let (mut best_env, mut best_raw) = (f64::INFINITY, f64::INFINITY);
    let (mut wall, mut i, mut j) = (0.0, 0, 0);
    let mut ctrl = vec![0.0f64; spec.act_dim];
    for _ in 0..ROUNDS {
        let t0 = Instant::now();
        for _ in 0..per_round {
            vec.step(&ring[i % ring.len()], &mut batch)?;
            i += 1;
        }
        let t = t0.elapsed().as_secs_f64();
        wall += t;
        best_env = best_env.min(t / (per_round * envs) as f64);
        let mut raw = Duration::ZERO;
        for _ in 0..raw_per_round {
            let row = &ring[j % ring.len()];
            for (c, a) in ctrl.iter_mut().zip(&row[(j % envs) * spec.act_dim..]) {
                *c = *a as f64;
            }
            let t = Instant::now();
            raw_env.raw_steps(&ctrl, spec.frame_skip);
            raw += t.elapsed();
            j += 1;
            if raw_env.terminated_now() || j % 1000 == 0 {
                raw_env.reset(&mut rng);
            }
        }
        best_raw = best_raw.min(raw.as_secs_f64() / (raw_per_round * spec.frame_skip) as f64);
    }
    let env_steps = (per_round * ROUNDS * envs) as f64;
    Ok(json!({
        "bench": "env",
        "task": task.name(),
        "envs": envs,
        "threads": threads,
        "steps": per_round * ROUNDS,
        "env_steps": env_steps as u64,
        "wall_s": wall,
        "env_steps_per_s": 1.0 / best_env,
        "mean_env_steps_per_s": env_steps / wall,
        "raw_mj_steps_per_s": 1.0 / best_raw,
        "raw_env_steps_per_s": 1.0 / (best_raw * spec.frame_skip as f64),
        "overhead_ratio": best_env * threads as f64 / (spec.frame_skip as f64 * best_raw),
    }))
}
