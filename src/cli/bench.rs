//! `deer bench ...`: each benchmark prints one JSON object.

use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;

use deer::env::Task;

use super::flags::{AlgoArg, BackendArg, DeviceArg};

#[derive(Subcommand)]
pub enum BenchCmd {
    /// Vector-env throughput and its overhead over plain mj_step.
    Env {
        #[arg(long, default_value = "hopper-v4")]
        task: Task,
        #[arg(long, default_value_t = 16, value_parser = at_least_one)]
        envs: usize,
        /// rayon threads (0 = one per core)
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Vector steps to time
        #[arg(long, default_value_t = 2000, value_parser = at_least_one)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Gradient steps per second of SAC or TD3 at a task's dimensions (batch 256 by default).
    Update {
        #[arg(long, value_enum, default_value = "sac")]
        algo: AlgoArg,
        #[arg(long, default_value = "hopper-v4")]
        task: Task,
        #[arg(long, value_enum, default_value = "cpu")]
        device: DeviceArg,
        #[arg(long, default_value_t = 256, value_parser = at_least_one)]
        batch: usize,
        /// Gradient steps to time (after 10 warm-up steps)
        #[arg(long, default_value_t = 200, value_parser = at_least_one)]
        steps: usize,
    },
    /// DEER's change detector: time per score (classifier fit + Eq. 14) at a window size.
    Detector {
        #[arg(long, default_value_t = 500)]
        window: usize,
        #[arg(long, default_value_t = 10)]
        segments: usize,
        /// Scores to time
        #[arg(long, default_value_t = 200, value_parser = at_least_one)]
        scores: usize,
        /// The classifier's float type: f32 (training's fast path) or f64 (the reference)
        #[arg(long, default_value = "f32", value_parser = ["f32", "f64"])]
        precision: String,
    },
    /// DEER's whole-buffer priority refresh (|TD|, DoE, p^alpha for every transition, paper
    /// networks) on the WGSL (gpu) or CPU path: sweep_ms, transitions_per_s, gflops, adapter.
    Priorities {
        #[arg(long, default_value = "ant-v4")]
        task: Task,
        #[arg(long, value_enum, default_value = "sac")]
        algo: AlgoArg,
        /// Transitions in the buffer
        #[arg(long, default_value_t = 100_000)]
        capacity: usize,
        /// gpu (the WGSL refresh on the best adapter, software ones included) or cpu
        #[arg(long, value_enum, default_value = "gpu")]
        backend: BackendArg,
        /// Timed refreshes (the median is reported)
        #[arg(long, default_value_t = 5, value_parser = at_least_one)]
        repeats: usize,
    },
    /// Offscreen rendering (deer eval --video): frames per second of one task, and the APNG and
    /// GIF encoders' frames per second on them.
    Render {
        #[arg(long, default_value = "hopper-v4")]
        task: Task,
        #[arg(long, default_value_t = 480, value_parser = at_least_one)]
        width: usize,
        #[arg(long, default_value_t = 480, value_parser = at_least_one)]
        height: usize,
        /// Frames to time
        #[arg(long, default_value_t = 200, value_parser = at_least_one)]
        frames: usize,
    },
    /// How close the update is to the machine: the gemm's FP32 peak (all threads and one), the
    /// FLOPs of one SAC or TD3 update product by product, the achieved fraction, the products'
    /// share of the update's time, and the CPU refresh on the same roofline.
    Roofline {
        #[arg(long, value_enum, default_value = "sac")]
        algo: AlgoArg,
        #[arg(long, default_value = "hopper-v4")]
        task: Task,
        #[arg(long, default_value_t = 256, value_parser = at_least_one)]
        batch: usize,
        /// Gradient steps to time (after 10 warm-up steps)
        #[arg(long, default_value_t = 300, value_parser = at_least_one)]
        steps: usize,
        /// The square product that measures the peak (n x n x n)
        #[arg(long, default_value_t = 1024, value_parser = at_least_one)]
        size: usize,
        /// Transitions in the CPU refresh put on the same roofline
        #[arg(long, default_value_t = 100_000, value_parser = at_least_one)]
        refresh_capacity: usize,
    },
    /// The twin critics' step composed (two critics on two threads, as the trainer runs it)
    /// against both critics as one batched product, interleaved rounds (docs/benchmarks.md).
    Twin {
        #[arg(long, default_value = "hopper-v4")]
        task: Task,
        #[arg(long, default_value_t = 256, value_parser = at_least_one)]
        hidden: usize,
        #[arg(long, default_value_t = 256, value_parser = at_least_one)]
        batch: usize,
        /// Critic steps per round (after 10 warm-up steps of each)
        #[arg(long, default_value_t = 200, value_parser = at_least_one)]
        steps: usize,
        #[arg(long, default_value_t = 7, value_parser = at_least_one)]
        rounds: usize,
    },
    /// Prioritised replay: sample, update and rebuild times at a given capacity.
    Replay {
        #[arg(long, default_value_t = 1_000_000)]
        capacity: usize,
        #[arg(long, default_value_t = 256, value_parser = at_least_one)]
        batch: usize,
        /// Transition widths (default: Ant's 27 / 8)
        #[arg(long, default_value_t = 27)]
        obs_dim: usize,
        #[arg(long, default_value_t = 8)]
        act_dim: usize,
        /// Sample/update rounds to average over
        #[arg(long, default_value_t = 2000, value_parser = at_least_one)]
        iters: usize,
    },
}

/// A count of at least 1 (a benchmark of zero steps measures nothing).
fn at_least_one(s: &str) -> std::result::Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

/// `deer bench WHAT`
pub fn bench(what: BenchCmd) -> Result<ExitCode> {
    use deer::bench::*;
    let r = match what {
        BenchCmd::Env {
            task,
            envs,
            threads,
            steps,
            seed,
        } => bench_env(task, envs, threads, steps, seed)?,
        BenchCmd::Update {
            algo,
            task,
            device,
            batch,
            steps,
        } => bench_update(algo.into(), task, device.into(), batch, steps)?,
        BenchCmd::Detector {
            window,
            segments,
            scores,
            precision,
        } => bench_detector(window, segments, scores, precision == "f64")?,
        BenchCmd::Priorities {
            task,
            algo,
            capacity,
            backend,
            repeats,
        } => bench_priorities(task, algo.into(), capacity, backend.into(), repeats)?,
        BenchCmd::Render {
            task,
            width,
            height,
            frames,
        } => bench_render(task, width, height, frames)?,
        BenchCmd::Roofline {
            algo,
            task,
            batch,
            steps,
            size,
            refresh_capacity,
        } => deer::roofline::bench_roofline(algo.into(), task, batch, steps, size, refresh_capacity)?,
        BenchCmd::Twin {
            task,
            hidden,
            batch,
            steps,
            rounds,
        } => {
            let spec = task.spec();
            deer::agent::stacked::bench_twin(spec.obs_dim, spec.act_dim, hidden, batch, steps, rounds)?
        }
        BenchCmd::Replay {
            capacity,
            batch,
            obs_dim,
            act_dim,
            iters,
        } => bench_replay(capacity, batch, obs_dim, act_dim, iters)?,
    };
    println!("{}", serde_json::to_string(&r)?);
    Ok(ExitCode::SUCCESS)
}
