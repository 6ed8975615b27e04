//! `deer bench ...`: throughput figures printed as one JSON object.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::json;

pub use crate::env::random_actions;
use crate::env::{Env, PhysicsSchedule, StepBatch, Task, VecEnv};
use crate::rng::Rng;

/// Render `frames` frames of `task` (random actions, the env stepped between frames, not timed),
/// then encode them as APNG and GIF: frames per second of each.
pub fn bench_render(task: Task, width: usize, height: usize, frames: usize) -> Result<serde_json::Value> {
    let mut r = crate::env::render::Renderer::new(task, width, height, false)?;
    let mut env = Env::new(task)?;
    let mut rng = Rng::new(0, 7);
    env.reset(&mut rng);
    let actions = random_actions(&env, 1, frames, &mut rng);
    let mut shots = Vec::with_capacity(frames);
    let mut render = Duration::ZERO;
    for a in &actions {
        let a: Vec<f64> = a.iter().map(|&x| x as f64).collect();
        let o = env.step(&a)?;
        if o.terminated || o.truncated {
            env.reset(&mut rng);
        }
        let t0 = Instant::now();
        shots.push(r.frame(&mut env)?);
        render += t0.elapsed();
    }
    let dir = std::env::temp_dir().join(format!("deer-bench-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let encode = |name: &str| -> Result<(f64, u64)> {
        let path = dir.join(name);
        let t0 = Instant::now();
        let mut w = crate::video::VideoWriter::create(&path, width, height, frames, 20.0)?;
        for f in &shots {
            w.push(f)?;
        }
        w.finish()?;
        let secs = t0.elapsed().as_secs_f64();
        Ok((frames as f64 / secs, std::fs::metadata(&path)?.len()))
    };
    let (apng_fps, apng_bytes) = encode("v.png")?;
    let (gif_fps, gif_bytes) = encode("v.gif")?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(json!({
        "bench": "render",
        "task": task.name(),
        "width": width,
        "height": height,
        "frames": frames,
        "render_fps": frames as f64 / render.as_secs_f64(),
        "apng_encode_fps": apng_fps,
        "apng_bytes_per_frame": apng_bytes / frames as u64,
        "gif_encode_fps": gif_fps,
        "gif_bytes_per_frame": gif_bytes / frames as u64,
    }))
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
    // the raw loop steps as many copies as the vector env, in turn, so both touch the same memory
    let mut raw_envs = (0..envs).map(|_| Env::new(task)).collect::<Result<Vec<_>>>()?;
    for e in raw_envs.iter_mut() {
        e.reset(&mut rng);
    }
    let ring = random_actions(&raw_envs[0], envs, 64, &mut rng);
    let mut batch = StepBatch::default();
    for a in ring.iter().take(20) {
        vec.step(a, &mut batch)?;
    }
    let per_round = steps.div_ceil(ROUNDS);
    let raw_per_round = (per_round * envs / threads).max(200);
    let (mut best_env, mut best_raw, mut best_reset) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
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
        let (mut raw, mut resets) = (Duration::ZERO, Duration::ZERO);
        for _ in 0..raw_per_round {
            let row = &ring[j % ring.len()];
            for (c, a) in ctrl.iter_mut().zip(&row[(j % envs) * spec.act_dim..]) {
                *c = *a as f64;
            }
            let raw_env = &mut raw_envs[j % envs];
            let t = Instant::now();
            raw_env.raw_steps(&ctrl, spec.frame_skip);
            raw += t.elapsed();
            j += 1;
            if raw_env.terminated_now() || j % 1000 == 0 {
                let t = Instant::now();
                raw_env.reset(&mut rng);
                resets += t.elapsed();
            }
        }
        best_raw = best_raw.min(raw.as_secs_f64() / (raw_per_round * spec.frame_skip) as f64);
        best_reset = best_reset.min((raw + resets).as_secs_f64() / (raw_per_round * spec.frame_skip) as f64);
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
        // the wrapper against raw mj_steps alone, and against raw mj_steps plus the same resets
        // (Gymnasium's mj_resetData + set_state + mj_forward at each episode end, which the raw
        // loop also needs: random-action Hopper episodes last about 20 steps)
        "overhead_ratio": best_env * threads as f64 / (spec.frame_skip as f64 * best_raw),
        "overhead_ratio_with_resets": best_env * threads as f64 / (spec.frame_skip as f64 * best_reset),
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
    use crate::replay::{Batch, ReplayBuffer, ReplayConfig, SamplerKind, SumTree};
    crate::mem::check_fits(
        "bench replay",
        &[
            (
                "replay buffer (--capacity)",
                ReplayBuffer::bytes_for(capacity, obs_dim, act_dim) as u64,
            ),
            ("priority tree", SumTree::bytes_for(capacity)),
        ],
    )?;
    let cfg = ReplayConfig {
        capacity,
        sampler: SamplerKind::Per,
        ..ReplayConfig::default()
    };
    let mut sampler = crate::replay::sampler::new(&cfg)?;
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
    let tree = sampler.priorities().context("PER keeps priorities")?;
    tree.rebuild(&buf, &leaves)?;
    let mut rebuild = t0.elapsed().as_secs_f64();
    for _ in 0..4 {
        let t0 = Instant::now();
        tree.rebuild(&buf, &leaves)?;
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
    let tree_bytes = sampler.memory_bytes();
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
pub fn bench_detector(window: usize, segments: usize, scores: usize, f64: bool) -> Result<serde_json::Value> {
    use crate::adapt::detector::{DetectorConfig, window_score, window_score_f64};
    let score = if f64 { window_score_f64 } else { window_score };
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
        sum += score(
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
        "precision": if f64 { "f64" } else { "f32" },
        "ms_per_step": ms / cfg.score_every as f64,
        "mean_score": sum / scores as f64,
    }))
}

/// A buffer of random transitions at a task's widths, a fresh agent's networks (paper sizes) with
/// another seed's critic as the snapshot, and a change point halfway (both regimes of Eqs. 15-16): the input
/// of the priority benchmarks.
pub struct RefreshFixture {
    pub nets: crate::adapt::refresh::RefreshNets,
    pub rule: crate::adapt::refresh::PriorityParams,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<u8>,
    steps: Vec<u64>,
    obs_dim: usize,
    act_dim: usize,
}

impl RefreshFixture {
    pub fn new(task: Task, algo: crate::agent::Algo, capacity: usize) -> Result<RefreshFixture> {
        use crate::agent::{ActionScale, Agent, AgentConfig};
        let env = Env::new(task)?;
        let spec = task.spec();
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let agent = |seed| {
            Agent::new(
                &AgentConfig {
                    algo,
                    ..AgentConfig::default()
                },
                od,
                ActionScale::from_bounds(&env.action_bounds()),
                &burn::prelude::Device::flex(),
                seed,
            )
        };
        // the snapshot: another initialisation's critic, so DoE is not 0
        let (agent, other) = (agent(0)?, agent(1)?);
        let snapshot = other.critic();
        let mut rng = Rng::new(0, 5);
        let mut f = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
        Ok(RefreshFixture {
            nets: agent.refresh_nets(Some(&snapshot), 0.99),
            rule: crate::adapt::refresh::PriorityParams {
                variant: crate::adapt::Variant::Full,
                boundary: Some(capacity as u64 / 2),
                s_weight: 0.5,
                eps: 1e-6,
                alpha: 0.6,
                scale: 1.0,
            },
            obs: f(capacity * od),
            action: f(capacity * ad),
            reward: f(capacity),
            next_obs: f(capacity * od),
            terminated: vec![0; capacity],
            steps: (0..capacity as u64).collect(),
            obs_dim: od,
            act_dim: ad,
        })
    }

    pub fn transitions(&self) -> crate::adapt::refresh::Transitions<'_> {
        crate::adapt::refresh::Transitions {
            ids: self.steps.clone(),
            obs: &self.obs,
            action: &self.action,
            reward: &self.reward,
            next_obs: &self.next_obs,
            terminated: &self.terminated,
            step: &self.steps,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
        }
    }
}

/// Rows of a GPU benchmark's buffer checked against the CPU path.
const CHECK_ROWS: usize = 8192;

/// What one path's timing gives `bench_priorities`: the refreshes' seconds, the last leaves, the
/// adapter's description and the path's own fields.
struct Timed {
    times: Vec<f64>,
    leaves: Vec<f64>,
    adapter: serde_json::Value,
    extra: serde_json::Value,
}

/// The WGSL refresh: the mirror uploaded once, one warm-up, `repeats` timed refreshes, then the
/// check against the CPU path.
fn time_gpu_refresh(fx: &RefreshFixture, capacity: usize, repeats: usize) -> Result<Timed> {
    use crate::gpu::{GpuContext, GpuRefresh, GpuRefreshOptions, PriorityBackend, RefreshTiming};
    let (nets, rule, t) = (&fx.nets, &fx.rule, fx.transitions());
    let (ctx, _) = GpuContext::for_backend(PriorityBackend::Gpu)?;
    let ctx = ctx.expect("for_backend(Gpu) gives a device or an error");
    let adapter = json!({
        "name": ctx.adapter.name,
        "type": ctx.adapter.device_type,
        "api": ctx.adapter.backend,
        "software": ctx.adapter.software,
    });
    let mut g = GpuRefresh::new(
        ctx,
        nets,
        t.obs_dim,
        t.act_dim,
        capacity,
        GpuRefreshOptions::default(),
    )?;
    let t0 = Instant::now();
    g.sync(&t, capacity as u64)?;
    g.run(nets, rule, capacity)?; // warm-up (pipeline compile, first touch)
    let upload_ms = t0.elapsed().as_secs_f64() * 1e3;
    let (mut times, mut timing, mut last) = (Vec::new(), Vec::new(), None);
    for _ in 0..repeats {
        let t0 = Instant::now();
        last = Some(g.run(nets, rule, capacity)?);
        times.push(t0.elapsed().as_secs_f64());
        timing.push(g.last_timing);
    }
    let (out, l) = last.expect("repeats >= 1");
    let med = |f: fn(&RefreshTiming) -> f64| {
        let mut v: Vec<f64> = timing.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let extra = json!({
        "check_vs_cpu": check_gpu_against_cpu(&out, &l, fx, &t, &g.adapter().to_string())?,
        "first_sweep_with_upload_ms": upload_ms,
        "weights_ms": med(|t| t.weights_ms),
        "gpu_ms": med(|t| t.gpu_ms),
        "readback_ms": med(|t| t.read_ms),
        "tile": g.tile(),
        "chunks": g.chunks(),
        "dispatches_per_sweep": g.chunks(),
    });
    Ok(Timed {
        times,
        leaves: l.into_iter().map(f64::from).collect(),
        adapter,
        extra,
    })
}

/// The WGSL refresh's first rows (its last timed output) against the CPU path (the reference): the largest error
/// |g - c| / max(|c|, 1) of |TD|, DoE and the leaf, an error above 1e-4 (or NaN).
fn check_gpu_against_cpu(
    out: &crate::adapt::refresh::RefreshOutput,
    l: &[f32],
    fx: &RefreshFixture,
    t: &crate::adapt::refresh::Transitions,
    adapter: &str,
) -> Result<serde_json::Value> {
    use crate::adapt::refresh::refresh_cpu;
    let (nets, rule) = (&fx.nets, &fx.rule);
    let part = t.head(CHECK_ROWS);
    let k = part.len();
    let cpu = refresh_cpu(&part, nets, 4096);
    let cpu_leaves = rule.leaves(&cpu, part.step);
    let err = |g: &[f32], c: &[f64]| {
        g.iter()
            .zip(c)
            .map(|(&g, &c)| (g as f64 - c).abs() / c.abs().max(1.0))
            .fold(0.0, f64::max)
    };
    let as64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let errs = [
        err(&out.abs_td[..k], &as64(&cpu.abs_td)),
        err(&out.doe[..k], &as64(&cpu.doe)),
        err(&l[..k], &cpu_leaves),
    ];
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN must fail too
    if errs.iter().any(|e| !(*e <= 1e-4)) {
        anyhow::bail!(
            "the GPU refresh on {} disagrees with the CPU path: max error |TD| {:.2e}, DoE {:.2e}, leaf {:.2e} (bound 1e-4)",
            adapter,
            errs[0],
            errs[1],
            errs[2]
        );
    }
    Ok(json!({
        "rows": k,
        "max_err_abs_td": errs[0],
        "max_err_doe": errs[1],
        "max_err_leaf": errs[2],
    }))
}

/// The CPU refresh (burn flex) in the trainer's chunks: one warm-up chunk, `repeats` timed refreshes.
fn time_cpu_refresh(fx: &RefreshFixture, capacity: usize, repeats: usize) -> Timed {
    use crate::adapt::refresh::refresh_cpu;
    let (nets, rule, t) = (&fx.nets, &fx.rule, fx.transitions());
    let chunk = crate::adapt::DeerConfig::default().refresh_chunk;
    let _ = refresh_cpu(&t.head(chunk.min(capacity)), nets, chunk);
    let (mut times, mut leaves) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let t0 = Instant::now();
        let out = refresh_cpu(&t, nets, chunk);
        leaves = rule.leaves(&out, t.step);
        times.push(t0.elapsed().as_secs_f64());
    }
    Timed {
        times,
        leaves,
        adapter: json!({"name": "burn flex (CPU)", "type": "Cpu", "api": "none", "software": true}),
        extra: json!({"chunk": chunk, "threads": rayon::current_num_threads()}),
    }
}

/// Time DEER's whole-buffer priority refresh (|TD|, DoE and the leaf p^alpha for `capacity`
/// transitions: twin critics, targets and snapshot, and the actor) on the GPU (WGSL) or CPU path, at
/// a task's dimensions and the paper's networks ([256, 256]). `sweep_ms` is the median of `repeats`
/// refreshes after one warm-up, each with its weight upload and the results' readback (the buffer
/// mirror is uploaded once before, as in training, where only new rows follow); `rebuild_ms` is
/// the sum-tree rebuild from the leaves on the CPU, which follows every refresh. The GPU path is also
/// checked: its first 8192 rows against the CPU path (`check_vs_cpu`).
pub fn bench_priorities(
    task: Task,
    algo: crate::agent::Algo,
    capacity: usize,
    backend: crate::gpu::PriorityBackend,
    repeats: usize,
) -> Result<serde_json::Value> {
    use crate::adapt::refresh::refresh_flops;
    use crate::gpu::PriorityBackend;
    if capacity == 0 || repeats == 0 {
        anyhow::bail!("--capacity and --repeats must be at least 1");
    }
    if backend == PriorityBackend::Auto {
        anyhow::bail!("--backend must be gpu or cpu (the path to time)");
    }
    let fx = RefreshFixture::new(task, algo, capacity)?;
    let flops = refresh_flops(&fx.nets) * capacity as f64;
    let Timed {
        mut times,
        leaves,
        adapter,
        extra,
    } = match backend {
        PriorityBackend::Gpu => time_gpu_refresh(&fx, capacity, repeats)?,
        _ => time_cpu_refresh(&fx, capacity, repeats),
    };
    // the CPU sum-tree rebuild that follows every refresh
    let mut tree = crate::replay::sum_tree::SumTree::new(capacity)?;
    let t0 = Instant::now();
    tree.rebuild(&leaves)?;
    let rebuild_ms = t0.elapsed().as_secs_f64() * 1e3;
    times.sort_by(f64::total_cmp);
    let secs = times[times.len() / 2];
    let mut r = json!({
        "bench": "priorities",
        "task": task.name(),
        "algo": algo.name(),
        "capacity": capacity,
        "backend": match backend { PriorityBackend::Gpu => "gpu", _ => "cpu" },
        "adapter": adapter,
        "repeats": repeats,
        "sweep_ms": secs * 1e3,
        "transitions_per_s": capacity as f64 / secs,
        "flops_per_sweep": flops,
        "gflops": flops / secs / 1e9,
        "rebuild_ms": rebuild_ms,
        "mean_leaf": leaves.iter().sum::<f64>() / capacity as f64,
    });
    if let (Some(r), serde_json::Value::Object(e)) = (r.as_object_mut(), extra) {
        r.extend(e);
    }
    Ok(r)
}
