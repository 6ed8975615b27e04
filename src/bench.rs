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
/// the CPU time one env step costs over the physics it must do (1.0 = no overhead).
pub fn bench_env(
    task: Task,
    envs: usize,
    threads: usize,
    steps: usize,
    seed: u64,
) -> Result<serde_json::Value> {
    let mut vec = VecEnv::new(task, envs, seed, threads, PhysicsSchedule::default())?;
    let threads = vec.threads();
    let mut rng = Rng::new(seed, 1);
    let probe = Env::new(task)?;
    let ring = random_actions(&probe, envs, 64, &mut rng);
    let mut batch = StepBatch::default();
    for a in ring.iter().take(20) {
        vec.step(a, &mut batch)?;
    }
    let t0 = Instant::now();
    for i in 0..steps {
        vec.step(&ring[i % ring.len()], &mut batch)?;
    }
    let wall = t0.elapsed().as_secs_f64();
    let env_steps = (steps * envs) as f64;

    // Raw mj_step on one copy, one thread.
    let spec = task.spec();
    let mut env = Env::new(task)?;
    env.reset(&mut rng);
    let raw_env_steps = (steps * envs).clamp(2_000, 50_000);
    let mut raw = Duration::ZERO;
    let mut ctrl = vec![0.0f64; spec.act_dim];
    for i in 0..raw_env_steps {
        let row = &ring[i % ring.len()];
        for (c, a) in ctrl.iter_mut().zip(&row[(i % envs) * spec.act_dim..]) {
            *c = *a as f64;
        }
        let t = Instant::now();
        env.raw_steps(&ctrl, spec.frame_skip);
        raw += t.elapsed();
        if env.terminated_now() || (i + 1) % 1000 == 0 {
            env.reset(&mut rng);
        }
    }
    let raw_rate = (raw_env_steps * spec.frame_skip) as f64 / raw.as_secs_f64();
    let env_step_cpu = wall * threads as f64 / env_steps;
    Ok(json!({
        "bench": "env",
        "task": task.name(),
        "envs": envs,
        "threads": threads,
        "steps": steps,
        "env_steps": env_steps as u64,
        "wall_s": wall,
        "env_steps_per_s": env_steps / wall,
        "raw_mj_steps_per_s": raw_rate,
        "raw_env_steps_per_s": raw_rate / spec.frame_skip as f64,
        "overhead_ratio": env_step_cpu / (spec.frame_skip as f64 / raw_rate),
    }))
}
