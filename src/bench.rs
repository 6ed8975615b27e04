//! `deer bench ...`: throughput figures printed as one JSON object.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::json;

pub use crate::env::random_actions;
use crate::env::{Env, PhysicsSchedule, StepBatch, Task, VecEnv};
use crate::rng::Rng;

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

/// Prioritised replay at scale: a PER sampler over `capacity` transitions of the given widths.
/// `per_sample_us`: 256 stratified indices + IS weights; `per_update_us`: 256 new priorities;
/// `gather_us`: copying the sampled rows out; `rebuild_ms`: the whole tree from `capacity` priorities.
pub fn bench_replay(
    capacity: usize,
    batch: usize,
    obs_dim: usize,
    act_dim: usize,
    iters: usize,
) -> Result<serde_json::Value> {
    use crate::replay::{Batch, ReplayBuffer, ReplayConfig, Sampler, SamplerKind};
    let cfg = ReplayConfig {
        capacity,
        sampler: SamplerKind::Per,
        ..ReplayConfig::default()
    };
    let mut sampler = Sampler::new(&cfg)?;
    let mut buf = ReplayBuffer::new(capacity, obs_dim, act_dim)?;
    let mut rng = Rng::new(0, 3);
    let chunk = 1000.min(capacity);
    let (o, a, r) = (
        vec![0.5f32; chunk * obs_dim],
        vec![0.1f32; chunk * act_dim],
        vec![1.0f32; chunk],
    );
    let (t, ph) = (vec![false; chunk], vec![0u32; chunk]);
    while buf.inserted() < capacity as u64 {
        let ids = buf.push_batch(&o, &a, &r, &o, &t, &ph, buf.inserted())?;
        sampler.on_insert(&buf, ids)?;
    }
    let leaves: Vec<f64> = (0..capacity).map(|_| rng.uniform_range(0.01, 10.0)).collect();
    let t0 = Instant::now();
    sampler.rebuild(&buf, &leaves)?;
    let mut rebuild = t0.elapsed().as_secs_f64();
    for _ in 0..4 {
        let t0 = Instant::now();
        sampler.rebuild(&buf, &leaves)?;
        rebuild = rebuild.min(t0.elapsed().as_secs_f64());
    }
    // 10 rounds; each figure is the median of the rounds' means (this VM's speed wanders).
    const ROUNDS: usize = 10;
    let per_round = iters.div_ceil(ROUNDS);
    let (mut r_sample, mut r_update, mut r_gather) = (Vec::new(), Vec::new(), Vec::new());
    let mut out = Batch::default();
    let td: Vec<f32> = (0..batch).map(|_| rng.uniform_range(0.0, 5.0) as f32).collect();
    for _ in 0..ROUNDS {
        let (mut t_sample, mut t_update, mut t_gather) = (Duration::ZERO, Duration::ZERO, Duration::ZERO);
        for _ in 0..per_round {
            let t0 = Instant::now();
            let b = sampler.sample(&buf, batch, 0.5, &mut rng)?;
            let t1 = Instant::now();
            buf.gather(&b[0].sample.slots, &mut out);
            let t2 = Instant::now();
            sampler.update(&buf, &b[0].sample.ids, &td)?;
            let t3 = Instant::now();
            t_sample += t1 - t0;
            t_gather += t2 - t1;
            t_update += t3 - t2;
        }
        let us = |d: Duration| d.as_secs_f64() * 1e6 / per_round as f64;
        r_sample.push(us(t_sample));
        r_update.push(us(t_update));
        r_gather.push(us(t_gather));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (sample_us, update_us, gather_us) = (
        median(&mut r_sample),
        median(&mut r_update),
        median(&mut r_gather),
    );
    let tree_bytes = sampler.tree().map_or(0, |t| t.memory_bytes());
    Ok(json!({
        "bench": "replay",
        "capacity": capacity,
        "batch": batch,
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "per_sample_us": sample_us,
        "per_update_us": update_us,
        "sample_plus_update_us": sample_us + update_us,
        "gather_us": gather_us,
        "rebuild_ms": rebuild * 1e3,
        "buffer_bytes": buf.memory_bytes(),
        "tree_bytes": tree_bytes,
    }))
}

/// SAC/TD3 gradient steps per second at a task's dimensions, on random data (uniform batches).
pub fn bench_update(
    algo: crate::agent::Algo,
    task: Task,
    device: crate::agent::device::DeviceChoice,
    batch: usize,
    steps: usize,
) -> Result<serde_json::Value> {
    use crate::agent::{ActionScale, Agent, AgentConfig};
    use crate::replay::{Batch, TrainBatch};
    let chosen = crate::agent::device::choose(device)?;
    let spec = task.spec();
    let env = Env::new(task)?;
    let cfg = AgentConfig {
        algo,
        batch_size: batch,
        ..AgentConfig::default()
    };
    let mut agent = Agent::new(
        &cfg,
        spec.obs_dim,
        ActionScale::from_bounds(&env.action_bounds()),
        &chosen.device,
        0,
    )?;
    let mut rng = Rng::new(0, 9);
    let mut v = |k: usize| {
        (0..k)
            .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
            .collect::<Vec<_>>()
    };
    let data = vec![Batch {
        obs: v(batch * spec.obs_dim),
        action: v(batch * spec.act_dim),
        reward: v(batch),
        next_obs: v(batch * spec.obs_dim),
        done: vec![0.0; batch],
    }];
    let tb = vec![TrainBatch::whole(batch)];
    let mut urng = Rng::new(0, 10);
    for _ in 0..10 {
        agent.update(&tb, &data, &mut urng)?;
    }
    let t0 = Instant::now();
    for _ in 0..steps {
        agent.update(&tb, &data, &mut urng)?;
    }
    let secs = t0.elapsed().as_secs_f64();
    Ok(json!({
        "bench": "update",
        "algo": algo.name(),
        "task": task.name(),
        "batch": batch,
        "steps": steps,
        "device": chosen.kind,
        "device_reason": chosen.reason,
        "grad_steps_per_s": steps as f64 / secs,
        "ms_per_step": secs * 1e3 / steps as f64,
    }))
}

/// Time DEER's score computation (classifier fits on both halves + Eq. 14) at window `m`, on
/// Gaussian rewards; `ms_per_step` spreads one score over the default cadence.
pub fn bench_detector(window: usize, segments: usize, scores: usize) -> Result<serde_json::Value> {
    use crate::deer::detector::{DetectorConfig, window_score};
    let cfg = DetectorConfig {
        window,
        segments,
        ..DetectorConfig::default()
    };
    cfg.validate("--")?;
    if scores == 0 {
        anyhow::bail!("--scores must be at least 1");
    }
    let mut rng = Rng::new(0, 77);
    let stream: Vec<f64> = (0..2 * window + scores).map(|_| rng.normal()).collect();
    let t = Instant::now();
    let mut sum = 0.0;
    for k in 0..scores {
        sum += window_score(
            &stream[k..k + window],
            &stream[k + window..k + 2 * window],
            &cfg,
            &mut rng,
        );
    }
    let ms = 1e3 * t.elapsed().as_secs_f64() / scores as f64;
    Ok(serde_json::json!({
        "bench": "detector",
        "window": window,
        "segments": segments,
        "quantiles": cfg.quantiles,
        "scores": scores,
        "ms_per_score": ms,
        "score_every": cfg.score_every,
        "ms_per_step": ms / cfg.score_every as f64,
        "mean_score": sum / scores as f64,
    }))
}

/// Time one DEER priority sweep (|TD| and DoE for `rows` transitions, twin critics + targets +
/// snapshot + the actor) on the CPU path, at a task's dimensions and the paper's networks.
pub fn bench_sweep(task: Task, rows: usize, chunk: usize) -> Result<serde_json::Value> {
    use crate::agent::{ActionScale, Agent, AgentConfig};
    use crate::deer::sweep::{Transitions, sweep_cpu};
    if rows == 0 || chunk == 0 {
        anyhow::bail!("--rows and --chunk must be at least 1");
    }
    let env = Env::new(task)?;
    let spec = task.spec();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let agent = Agent::new(
        &AgentConfig::default(),
        od,
        ActionScale::from_bounds(&env.action_bounds()),
        &burn::prelude::Device::flex(),
        0,
    )?;
    let snapshot = agent.critic();
    let nets = agent.sweep_nets(Some(&snapshot), 0.99);
    let mut rng = Rng::new(0, 5);
    let mut f = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
    let (obs, action, reward, next_obs) = (f(rows * od), f(rows * ad), f(rows), f(rows * od));
    let terminated = vec![0u8; rows];
    let t = Transitions {
        obs: &obs,
        action: &action,
        reward: &reward,
        next_obs: &next_obs,
        terminated: &terminated,
        obs_dim: od,
        act_dim: ad,
    };
    let _ = sweep_cpu(
        &Transitions {
            reward: &reward[..chunk.min(rows)],
            ..t
        },
        &nets,
        chunk,
    );
    let t0 = Instant::now();
    let out = sweep_cpu(&t, &nets, chunk);
    let secs = t0.elapsed().as_secs_f64();
    Ok(json!({
        "bench": "sweep",
        "path": "cpu (burn flex)",
        "task": task.name(),
        "rows": rows,
        "chunk": chunk,
        "ms": secs * 1e3,
        "transitions_per_s": rows as f64 / secs,
        "mean_abs_td": out.abs_td.iter().map(|&x| x as f64).sum::<f64>() / rows as f64,
    }))
}
