//! `deer eval RUN_DIR`: deterministic episodes of a run's exported policy under any physics.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::agent::policy::Policy;
use crate::config::Config;
use crate::env::{Env, PhysicsScale, Task};
use crate::rng::{Rng, streams};

/// Which of a run's policies to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Which {
    /// `policy.safetensors`: as of the latest checkpoint.
    Last,
    /// `best_policy.safetensors`: the best by the run's periodic evaluation (train.eval_every).
    Best,
}

/// The physics to evaluate under.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Physics {
    /// Explicit scales.
    Scale(PhysicsScale),
    /// Phase K of the run's schedule (0: the default physics).
    Phase(usize),
}

#[derive(Clone, Debug, Serialize)]
pub struct Episode {
    pub episode: usize,
    #[serde(rename = "return")]
    pub ret: f64,
    pub length: u32,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalResult {
    pub run_dir: String,
    pub policy: String,
    pub task: String,
    pub friction_scale: f64,
    pub damping_scale: f64,
    pub episodes: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    pub per_episode: Vec<Episode>,
    /// `--video`: the file written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub video: Option<VideoInfo>,
}

/// The policy file of a run.
pub(crate) fn policy_path(run: &Path, which: Which) -> PathBuf {
    run.join(match which {
        Which::Last => crate::run_dir::POLICY,
        Which::Best => crate::run_dir::BEST_POLICY,
    })
}

/// A video of the evaluated episodes (`deer eval --video`).
#[derive(Clone, Debug)]
pub struct VideoSpec {
    pub path: PathBuf,
    pub width: usize,
    pub height: usize,
    /// Frames per second (None: the env's real-time rate, divided by the stride).
    pub fps: Option<f64>,
    /// Render every this many env steps.
    pub stride: usize,
    /// Follow the robot with a tracking camera (Gymnasium's v4 camera is fixed).
    pub track: bool,
}

impl VideoSpec {
    /// What can be checked before any episode runs: the format, the size, the folder, the stride.
    fn check(&self) -> Result<()> {
        crate::video::Format::of(&self.path)?;
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            bail!(
                "--width {} --height {}: each must be 1-8192 pixels",
                self.width,
                self.height
            );
        }
        let dir = self
            .path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if !dir.is_dir() {
            bail!(
                "--video {}: no such folder {}",
                self.path.display(),
                dir.display()
            );
        }
        if self.stride == 0 {
            bail!("--stride must be at least 1");
        }
        if let Some(f) = self.fps
            && !(f > 0.0 && f.is_finite())
        {
            bail!("--fps {f} must be a positive number");
        }
        Ok(())
    }
}

/// A run's policy file, loaded and checked to be the run's, with its task.
fn load_policy(run: &Path, which: Which) -> Result<(Policy, Task, PathBuf)> {
    let path = policy_path(run, which);
    if !path.is_file() {
        bail!(
            "{}: no such policy file ({})",
            path.display(),
            match which {
                Which::Last => "written at every checkpoint and at the end of training",
                Which::Best =>
                    "written when a periodic evaluation (train.eval_every > 0) beats the best so far",
            }
        );
    }
    let policy = Policy::load(&path)?;
    let task: Task = serde_json::from_value(serde_json::Value::String(policy.meta.task.clone()))
        .with_context(|| format!("{}: unknown task {}", path.display(), policy.meta.task))?;
    check_policy_is_the_runs(run, &path, &policy.meta)?;
    Ok((policy, task, path))
}

/// The physics scales to evaluate under.
fn scale_of(run: &Path, physics: Physics, task: Task) -> Result<PhysicsScale> {
    let scale = match physics {
        Physics::Scale(s) => s,
        Physics::Phase(k) => {
            let cfg = Config::load(&run.join(crate::run_dir::CONFIG), &[])?;
            let schedule = cfg.env.schedule()?;
            if k > schedule.changes.len() {
                bail!(
                    "--phase {k}: the run's schedule has phases 0-{}",
                    schedule.changes.len()
                );
            }
            schedule.scale(k)
        }
    };
    scale.check_for(task, "--physics")?;
    Ok(scale)
}

/// Where an episode loop is after a step: which episode, its steps so far, the step's reward.
#[derive(Clone, Copy, Debug)]
pub struct At {
    pub episode: usize,
    pub step: u32,
    pub reward: f64,
}

/// `episodes` deterministic episodes on `env`, `act` choosing each action from the observation
/// (resets from `seed`'s evaluation stream), at most `max_steps` steps each; `on_step` sees the env
/// after every step. The one episode loop of `deer eval`, its videos and the trainer's evaluation.
pub fn run_episodes(
    mut act: impl FnMut(&[f32]) -> Result<Vec<f32>>,
    env: &mut Env,
    seed: u64,
    episodes: usize,
    max_steps: u32,
    mut on_step: impl FnMut(&mut Env, At) -> Result<()>,
) -> Result<Vec<Episode>> {
    let mut rng = Rng::new(seed, streams::EVAL);
    let mut per = Vec::with_capacity(episodes);
    for e in 0..episodes {
        env.reset(&mut rng);
        let (mut ret, mut len) = (0.0, 0u32);
        while len < max_steps {
            let obs: Vec<f32> = env.observation().iter().map(|&x| x as f32).collect();
            let a: Vec<f64> = act(&obs)?.iter().map(|&x| x as f64).collect();
            let o = env.step(&a).with_context(|| format!("episode {e}, step {len}"))?;
            (ret, len) = (ret + o.reward, len + 1);
            let at = At {
                episode: e,
                step: len,
                reward: o.reward,
            };
            on_step(env, at)?;
            if o.terminated || o.truncated {
                break;
            }
        }
        per.push(Episode {
            episode: e,
            ret,
            length: len,
        });
    }
    Ok(per)
}

/// Run `episodes` deterministic episodes (resets from `seed`'s evaluation stream), and with `video`
/// render them: every `stride`-th step's frame, in order, into one video.
pub fn eval(
    run: &Path,
    which: Which,
    physics: Physics,
    episodes: usize,
    seed: u64,
    video: Option<&VideoSpec>,
) -> Result<EvalResult> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(v) = video {
        v.check()?;
    }
    let (policy, task, path) = load_policy(run, which)?;
    let scale = scale_of(run, physics, task)?;
    let mut env = Env::new(task)?;
    env.set_physics(scale);
    let act = |obs: &[f32]| policy.act(obs, 1);
    let per = run_episodes(act, &mut env, seed, episodes, u32::MAX, |_, _| Ok(()))?;
    let video_out = match video {
        Some(v) => Some(render_video(v, &policy, &mut env, seed, &per)?),
        None => None,
    };
    let n = per.len() as f64;
    let mean = per.iter().map(|e| e.ret).sum::<f64>() / n;
    let var = per.iter().map(|e| (e.ret - mean).powi(2)).sum::<f64>() / n;
    Ok(EvalResult {
        run_dir: run.display().to_string(),
        policy: path.display().to_string(),
        task: task.name().into(),
        friction_scale: scale.friction,
        damping_scale: scale.damping,
        episodes,
        mean_return: mean,
        std_return: var.sqrt(),
        mean_length: per.iter().map(|e| e.length as f64).sum::<f64>() / n,
        per_episode: per,
        video: video_out,
    })
}

/// The episodes again (they are deterministic: the same returns), rendered into `v.path`.
fn render_video(
    v: &VideoSpec,
    policy: &Policy,
    env: &mut Env,
    seed: u64,
    per: &[Episode],
) -> Result<VideoInfo> {
    let frames: usize = per.iter().map(|e| (e.length as usize).div_ceil(v.stride)).sum();
    let fps = v.fps.unwrap_or(env.real_time_fps() / v.stride as f64);
    let mut r = crate::env::render::Renderer::new(env.task, v.width, v.height, v.track)?;
    let mut w = crate::video::VideoWriter::create(&v.path, v.width, v.height, frames, fps)?;
    let act = |obs: &[f32]| policy.act(obs, 1);
    let again = run_episodes(act, env, seed, per.len(), u32::MAX, |env, at| {
        // the steps 1, 1 + stride, ... of each episode
        if (at.step as usize - 1).is_multiple_of(v.stride) {
            w.push(&r.frame(env)?)?;
        }
        Ok(())
    })?;
    if again
        .iter()
        .zip(per)
        .any(|(a, b)| a.length != b.length || a.ret != b.ret)
    {
        bail!("the episodes rendered for the video differ from the evaluated ones (not deterministic)");
    }
    let path = w.finish()?;
    Ok(VideoInfo {
        path: path.display().to_string(),
        frames,
        fps,
        width: v.width,
        height: v.height,
    })
}

/// `steps` env steps of a run's policy under `scale`, episode after episode (a new one when one
/// ends), each step's frame at `width` x `height` (the demo's side-by-side clip).
pub fn clip(
    run: &Path,
    which: Which,
    scale: PhysicsScale,
    steps: usize,
    (width, height): (usize, usize),
    seed: u64,
) -> Result<Vec<Vec<u8>>> {
    let (policy, task, _) = load_policy(run, which)?;
    scale.check_for(task, "the clip's physics")?;
    let mut env = Env::new(task)?;
    env.set_physics(scale);
    let mut r = crate::env::render::Renderer::new(task, width, height, false)?;
    let mut frames = Vec::with_capacity(steps);
    let mut k = 0;
    while frames.len() < steps {
        let left = (steps - frames.len()) as u32;
        let act = |obs: &[f32]| policy.act(obs, 1);
        run_episodes(act, &mut env, seed + k, 1, left, |env, _| {
            frames.push(r.frame(env)?);
            Ok(())
        })?;
        k += 1;
    }
    Ok(frames)
}

/// What `--video` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct VideoInfo {
    pub path: String,
    pub frames: usize,
    pub fps: f64,
    pub width: usize,
    pub height: usize,
}

/// A policy file in a run directory must be that run's: its task, algorithm and hidden sizes are
/// config.toml's (a policy copied in from another run is refused). A folder without a config.toml
/// (a policy on its own) is taken on the policy's own metadata.
fn check_policy_is_the_runs(run: &Path, path: &Path, meta: &crate::agent::policy::PolicyMeta) -> Result<()> {
    let cfg_path = run.join(crate::run_dir::CONFIG);
    if !cfg_path.is_file() {
        return Ok(());
    }
    let cfg = Config::load(&cfg_path, &[])?;
    let (want_task, want_algo) = (cfg.env.task.name(), cfg.agent.algo.name());
    let (got_algo, got_task) = (meta.algo.name(), meta.task.as_str());
    if got_task != want_task || got_algo != want_algo || meta.hidden != cfg.agent.hidden {
        bail!(
            "{}: a {got_algo} policy for {got_task} with hidden {:?}, but the run's config.toml is {want_algo} \
             on {want_task} with hidden {:?}: the policy file is not this run's",
            path.display(),
            meta.hidden,
            cfg.agent.hidden
        );
    }
    Ok(())
}

/// `--out` of `deer eval` may not be inside the run directory: the run's own files (episodes.csv,
/// the checkpoint, ...) are not to be overwritten by an evaluation.
pub fn check_out(run: &Path, out: &Path) -> Result<()> {
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let (dir, at) = (abs(run), abs(parent));
    let same = match (dir.canonicalize(), at.canonicalize()) {
        (Ok(a), Ok(b)) => b.starts_with(a),
        _ => at.starts_with(&dir),
    };
    if same {
        bail!(
            "--out {}: inside the run directory {}; write the evaluation elsewhere (the run's files are its own)",
            out.display(),
            run.display()
        );
    }
    Ok(())
}

/// `episode,return,length` rows.
pub fn write_csv(path: &Path, r: &EvalResult) -> Result<()> {
    let mut text = String::from("episode,return,length\n");
    for e in &r.per_episode {
        text.push_str(&format!("{},{:?},{}\n", e.episode, e.ret, e.length));
    }
    crate::checkpoint::write_atomic(path, text.as_bytes())
}
