//! `deer collect`, `deer train`, `deer eval` and `deer demo`: the commands that step the physics.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};

use deer::config::Config;
use deer::env::PhysicsScale;

use super::exit_code;
use super::flags::{BackendArg, DeviceArg, WhichArg};

/// What `collect` and `train` share: config overrides, the seed and the output folder.
#[derive(clap::Args)]
pub struct RunOpts {
    /// Override a config key, e.g. --set env.num_envs=8 or --set agent.algo="td3" (repeatable; every
    /// key with its meaning: `deer config show`)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// A named list of overrides applied before --set, e.g. --preset deer-study (DEER at the
    /// evidence study's importance-sampling setting; docs/deer.md)
    #[arg(long, value_name = "NAME")]
    preset: Option<String>,
    /// Experiment seed (overrides the config's)
    #[arg(long)]
    seed: Option<u64>,
    /// Parent folder of the run directory
    #[arg(long, default_value = "runs")]
    out: PathBuf,
}

impl RunOpts {
    /// The preset's overrides, then --set's.
    fn sets(&self) -> Result<Vec<String>> {
        deer::config::with_preset(self.preset.as_deref(), &self.set)
    }

    fn load(&self, config: &Path) -> Result<Config> {
        if let Some(s) = self.seed
            && let Some(set) = self
                .set
                .iter()
                .find(|kv| kv.split('=').next().map(str::trim) == Some("seed"))
        {
            anyhow::bail!("--seed {s} and --set {set} both set the seed: give one of them");
        }
        let mut cfg = Config::load(config, &self.sets()?)?;
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        Ok(cfg)
    }
}

#[derive(clap::Args)]
pub struct CollectArgs {
    /// Experiment config (TOML), e.g. configs/quick/hopper-random.toml
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    opts: RunOpts,
}

/// `deer collect`
pub fn collect(a: CollectArgs) -> Result<ExitCode> {
    let summary = deer::collect::collect(&a.opts.load(&a.config)?, &a.opts.out)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Experiment config (TOML), e.g. configs/quick/default.toml
    #[arg(long, required_unless_present_any = ["resume", "branch"], conflicts_with_all = ["resume", "branch"])]
    config: Option<PathBuf>,
    /// Continue this run directory from its checkpoint (--set may then change total_steps and train.*)
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["seed", "branch"])]
    resume: Option<PathBuf>,
    /// Start a new run (under --out) from this run's checkpoint: same history, networks, buffer
    /// and random streams; --set may change the sampler (replay.*), total_steps, train.* and the
    /// physics changes after the checkpoint's step
    #[arg(long, value_name = "TRUNK_DIR", conflicts_with = "seed")]
    branch: Option<PathBuf>,
    #[command(flatten)]
    opts: RunOpts,
    /// auto (wgpu only on a real GPU adapter), cpu (burn's flex) or wgpu; overrides train.device
    #[arg(long, value_enum)]
    device: Option<DeviceArg>,
    /// Where DEER's priority refreshes run: auto (WGSL on a real GPU adapter, else CPU), gpu
    /// (WGSL on the best adapter, lavapipe included) or cpu; overrides train.priority_backend
    #[arg(long, value_enum)]
    priority_backend: Option<BackendArg>,
}

/// `deer train`: a new run from a config, a resumed one or a branch; --device and
/// --priority-backend reach every kind.
pub fn train(a: TrainArgs) -> Result<ExitCode> {
    use deer::train::start::{Start, StartFlags, start};
    deer::signals::install();
    let flags = StartFlags {
        device: a.device.map(Into::into),
        priority_backend: a.priority_backend.map(Into::into),
    };
    let how = if let Some(dir) = &a.resume {
        Start::Resume {
            dir: dir.clone(),
            set: a.opts.sets()?,
        }
    } else if let Some(trunk) = &a.branch {
        Start::Branch {
            trunk: trunk.clone(),
            set: a.opts.sets()?,
            out: a.opts.out.clone(),
        }
    } else {
        let config = a
            .config
            .as_ref()
            .expect("clap requires --config, --resume or --branch");
        Start::Fresh {
            cfg: a.opts.load(config)?,
            out: a.opts.out.clone(),
        }
    };
    let outcome = start(how, flags)?;
    super::print_result(&serde_json::to_string_pretty(&outcome.summary)?);
    Ok(exit_code(outcome.interrupted))
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A run directory of `deer train`
    run_dir: PathBuf,
    /// Episodes to run
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Physics scales relative to the defaults, e.g. friction=0.5,damping=2
    #[arg(long, conflicts_with = "phase")]
    physics: Option<String>,
    /// Phase K of the run's physics schedule (0: the default physics)
    #[arg(long)]
    phase: Option<usize>,
    /// Which policy: last (the latest checkpoint's) or best (by the run's evaluations)
    #[arg(long, value_enum, default_value = "last")]
    checkpoint: WhichArg,
    /// Seed of the evaluation resets
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write episode,return,length rows here
    #[arg(long)]
    out: Option<PathBuf>,
    /// Render the episodes into this video: .png or .apng (animated PNG), .gif; headless (EGL)
    #[arg(long, value_name = "FILE")]
    video: Option<PathBuf>,
    /// Video frame size in pixels (Gymnasium's default 480 x 480)
    #[arg(long, default_value_t = 480, requires = "video")]
    width: usize,
    #[arg(long, default_value_t = 480, requires = "video")]
    height: usize,
    /// Frames per second [default: the env's real-time rate, 1 / (frame_skip x timestep), over --stride]
    #[arg(long, requires = "video")]
    fps: Option<f64>,
    /// Render every this many env steps
    #[arg(long, default_value_t = 1, requires = "video")]
    stride: usize,
    /// Follow the robot with a tracking camera (Gymnasium's v4 camera stays where it starts)
    #[arg(long, requires = "video")]
    track: bool,
}

/// `deer eval`
pub fn eval(a: EvalArgs) -> Result<ExitCode> {
    use deer::eval::Physics;
    let physics = match (a.physics, a.phase) {
        (Some(p), _) => Physics::Scale(PhysicsScale::parse(&p)?),
        (None, Some(k)) => Physics::Phase(k),
        (None, None) => Physics::Scale(PhysicsScale::DEFAULT),
    };
    if let Some(p) = &a.out {
        deer::eval::check_out(&a.run_dir, p)?;
    }
    let video = a.video.as_ref().map(|p| deer::eval::VideoSpec {
        path: p.clone(),
        width: a.width,
        height: a.height,
        fps: a.fps,
        stride: a.stride,
        track: a.track,
    });
    let r = deer::eval::eval(
        &a.run_dir,
        a.checkpoint.into(),
        physics,
        a.episodes,
        a.seed,
        video.as_ref(),
    )?;
    if let Some(p) = &a.out {
        deer::eval::write_csv(p, &r)?;
    }
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct DemoArgs {
    /// The trunk's config (no changes, train.log_rewards = true)
    #[arg(long, default_value = "configs/demo.toml")]
    config: PathBuf,
    /// The physics change at the trunk's end, friction=X,damping=Y (scales)
    #[arg(long, default_value = "damping=15")]
    change: String,
    /// Env steps each branch runs after the change
    #[arg(long, default_value_t = 6000)]
    steps_after: u64,
    /// Override a key of the trunk's config, e.g. --set seed=3 (deer config show lists the keys)
    #[arg(long, value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Folder for the three run directories and demo.json
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
}

/// `deer demo`: the main job.
pub fn demo(a: DemoArgs) -> Result<ExitCode> {
    use deer::experiments::demo;
    deer::signals::install();
    let plan = demo::DemoPlan {
        trunk: demo::load_trunk(&a.config, &a.set)?,
        change: PhysicsScale::parse(&a.change).context("--change")?,
        steps_after: a.steps_after,
        out: a.out,
    };
    let result = demo::run(&plan)?;
    super::print_result(demo::describe(&result).trim_end());
    Ok(ExitCode::SUCCESS)
}
