//! The training loop: collect from the vector env, store, sample, update, feed priorities back;
//! checkpoints every `train.checkpoint_every` steps, on Ctrl-C and at the end; `resume` continues a
//! run directory from its checkpoint exactly where it stopped.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::log::{Csv, Progress};
use super::tensorboard::EventWriter;
use crate::agent::nets::TwinCritic;
use crate::agent::params::{load_module, save_module};
use crate::agent::{ActionScale, Agent, UpdateStats, device};
use crate::checkpoint;
use crate::config::Config;
use crate::deer::DeerState;
use crate::deer::sweep::{SweepOutput, sweep_cpu};
use crate::env::{Env, PhysicsSchedule, StepBatch, VecEnv, random_actions};
use crate::gpu::{GpuContext, GpuSweep, GpuSweepOptions, PriorityBackend};
use crate::replay::{Batch, ReplayBuffer, Sampler};
use crate::rng::Rng;

/// The checkpoint's file name inside a run directory.
pub const CHECKPOINT: &str = "checkpoint.bin";

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(sig: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
    // a second signal kills at once
    // SAFETY: signal() is async-signal-safe.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
    }
}

/// Make Ctrl-C (SIGINT) and SIGTERM (what Slurm sends before preempting or requeueing a job) stop
/// training at the end of the current step with a checkpoint.
pub fn install_interrupt_handler() {
    // SAFETY: the handler only stores an atomic and resets the disposition.
    unsafe {
        libc::signal(libc::SIGINT, on_sigint as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_sigint as *const () as libc::sighandler_t);
    }
}

/// Whether SIGINT or SIGTERM has arrived since the handler was installed.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// The summary a finished (or interrupted) run writes into its directory.
pub const SUMMARY: &str = "summary.json";

/// What a training call ends with.
pub struct Outcome {
    pub summary: serde_json::Value,
    /// Stopped by Ctrl-C (after writing a checkpoint).
    pub interrupted: bool,
}

/// Wall time spent in each part of the loop.
#[derive(Default)]
struct Timers {
    env: Duration,
    sample: Duration,
    update: Duration,
    /// DEER: the detector, per-batch DoE + priorities, and full sweeps.
    detector: Duration,
    deer_batch: Duration,
    sweep: Duration,
}

/// The latest update's figures, as logged in metrics.csv.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct LastStats {
    critic_loss: f32,
    actor_loss: Option<f32>,
    alpha: f32,
    mean_q: f32,
}

/// The loop's counters and small state, stored as JSON in the checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Counters {
    episodes: u64,
    grad_steps: u64,
    /// Gradient steps owed (fractional replay ratios accumulate).
    #[serde(with = "checkpoint::bits")]
    owed: f64,
    next_log: u64,
    next_eval: u64,
    next_checkpoint: u64,
    /// The last 20 episode returns.
    #[serde(with = "checkpoint::bits::seq")]
    recent: VecDeque<f64>,
    last: Option<LastStats>,
    /// Wall seconds of the earlier segments of this run (before a resume).
    #[serde(with = "checkpoint::bits")]
    elapsed_s: f64,
    /// Lengths of episodes.csv, metrics.csv, eval.csv and the TensorBoard event file at the checkpoint.
    /// (and detector.csv, rewards.csv when written; 0 when not).
    log_bytes: [u64; 6],
    /// act, sample and update streams.
    rngs: [[u64; 4]; 3],
}

struct Logs {
    episodes: Csv,
    metrics: Csv,
    evals: Csv,
    /// The same figures as TensorBoard scalars under CleanRL's tags.
    tb: EventWriter,
    /// DEER samplers: every score of the change detector.
    detector: Option<Csv>,
    /// `train.log_rewards`: the per-vector-step mean reward (the detector's input stream).
    rewards: Option<Csv>,
}

pub const DETECTOR_HEADER: &str = "global_step,stream_t,score,weight,detected,change_step";
const REWARDS_HEADER: &str = "global_step,reward";

impl Logs {
    /// Create a run's logs in `dir`, or, given their lengths at a checkpoint, reopen them cut back
    /// to those lengths (a log the checkpoint did not know, length 0, starts afresh).
    fn open(dir: &Path, cfg: &Config, at: Option<[u64; 6]>) -> Result<Logs> {
        let csv = |name: &str, header: &str, k: usize| match at {
            Some(b) if b[k] > 0 => Csv::resume(&dir.join(name), b[k]),
            _ => Csv::create(&dir.join(name), header),
        };
        Ok(Logs {
            episodes: csv("episodes.csv", EPISODES_HEADER, 0)?,
            metrics: csv("metrics.csv", METRICS_HEADER, 1)?,
            evals: csv("eval.csv", EVAL_HEADER, 2)?,
            tb: match at {
                Some(b) => EventWriter::resume(dir, b[3])?,
                None => EventWriter::create(dir)?,
            },
            detector: match cfg.replay.sampler.deer_variant() {
                Some(_) => Some(csv("detector.csv", DETECTOR_HEADER, 4)?),
                None => None,
            },
            rewards: match cfg.train.log_rewards {
                true => Some(csv("rewards.csv", REWARDS_HEADER, 5)?),
                false => None,
            },
        })
    }

    fn all(&mut self) -> [Option<&mut Csv>; 5] {
        [
            Some(&mut self.episodes),
            Some(&mut self.metrics),
            Some(&mut self.evals),
            self.detector.as_mut(),
            self.rewards.as_mut(),
        ]
    }
}

/// `priorities/step_<N>.csv`, one row per stored transition.
pub const PRIORITIES_HEADER: &str = "slot,inserted_step,phase,pre_change,abs_td,doe,priority";
pub const EPISODES_HEADER: &str = "global_step,env_id,return,length,phase";
const METRICS_HEADER: &str =
    "global_step,critic_loss,actor_loss,alpha,mean_q,env_steps_per_s,grad_steps_per_s";
const EVAL_HEADER: &str = "global_step,mean_return,episodes,phase";

/// Mean deterministic return over `episodes` episodes of a fresh copy (same physics schedule phase
/// as now, its own seed stream).
fn evaluate(
    cfg: &Config,
    agent: &mut Agent,
    schedule: &PhysicsSchedule,
    phase: usize,
    episodes: usize,
    seed: u64,
) -> Result<f64> {
    let mut env = Env::new(cfg.env.task)?;
    env.set_physics(schedule.scale(phase));
    let mut rng = Rng::new(seed, 0xE7A1);
    let mut total = 0.0;
    for _ in 0..episodes {
        env.reset(&mut rng);
        loop {
            let obs: Vec<f32> = env.observation().iter().map(|&x| x as f32).collect();
            let a: Vec<f64> = agent
                .act(&obs, 1, false, &mut rng)
                .iter()
                .map(|&x| x as f64)
                .collect();
            let o = env.step(&a)?;
            total += o.reward;
            if o.terminated || o.truncated {
                break;
            }
        }
    }
    Ok(total / episodes as f64)
}

/// Everything a run holds; a checkpoint stores all of it but the logs' open files.
struct Trainer {
    cfg: Config,
    dir: PathBuf,
    device_kind: String,
    schedule: PhysicsSchedule,
    vec: VecEnv,
    probe: Env,
    agent: Agent,
    buffer: ReplayBuffer,
    sampler: Sampler,
    act_rng: Rng,
    sample_rng: Rng,
    update_rng: Rng,
    c: Counters,
    logs: Logs,
    /// DEER samplers: the detector and priority state, and the critic snapshot Q_{i-1}.
    deer: Option<DeerState>,
    snapshot: Option<TwinCritic>,
    /// DEER's sweeps on the GPU (`train.priority_backend`); None: the CPU path.
    gpu: Option<GpuSweep>,
    /// Where the sweeps run, for the summary.
    sweep_backend: String,
}

impl Trainer {
    /// Build a fresh run's state (the logs are the caller's: created or resumed).
    fn build(
        cfg: &Config,
        dir: &Path,
        chosen: &device::Chosen,
        sweeps: SweepBackend,
        logs: Logs,
    ) -> Result<Trainer> {
        let schedule = cfg.env.schedule()?;
        let vec = VecEnv::new(
            cfg.env.task,
            cfg.env.num_envs,
            cfg.seed,
            cfg.env.threads,
            schedule.clone(),
        )?;
        let spec = vec.spec();
        let probe = Env::new(cfg.env.task)?;
        let scale = ActionScale::from_bounds(&probe.action_bounds());
        let agent = Agent::new(&cfg.agent, spec.obs_dim, scale, &chosen.device, cfg.seed)?;
        let buffer = ReplayBuffer::new(cfg.replay.capacity, spec.obs_dim, spec.act_dim)?;
        let sampler = Sampler::new(&cfg.replay)?;
        let (gpu, sweep_backend) = match sweeps.context {
            Some(ctx) => {
                let nets = agent.sweep_nets(None, cfg.agent.gamma);
                let g = GpuSweep::new(
                    ctx,
                    &nets,
                    spec.obs_dim,
                    spec.act_dim,
                    cfg.replay.capacity,
                    GpuSweepOptions::default(),
                )?;
                let name = format!("gpu ({})", g.adapter());
                (Some(g), name)
            }
            None => (None, "cpu".to_string()),
        };
        let t = &cfg.train;
        Ok(Trainer {
            cfg: cfg.clone(),
            dir: dir.to_path_buf(),
            device_kind: chosen.kind.to_string(),
            schedule,
            vec,
            probe,
            agent,
            buffer,
            sampler,
            act_rng: Rng::new(cfg.seed, 3),
            sample_rng: Rng::new(cfg.seed, 4),
            update_rng: Rng::new(cfg.seed, 5),
            c: Counters {
                episodes: 0,
                grad_steps: 0,
                owed: 0.0,
                next_log: t.log_every,
                next_eval: t.eval_every,
                next_checkpoint: if t.checkpoint_every > 0 {
                    t.checkpoint_every
                } else {
                    u64::MAX
                },
                recent: VecDeque::new(),
                last: None,
                elapsed_s: 0.0,
                log_bytes: [0; 6],
                rngs: [[0; 4]; 3],
            },
            logs,
            deer: match cfg.replay.sampler.deer_variant() {
                Some(v) => Some(DeerState::new(&cfg.replay.deer, v, cfg.seed)?),
                None => None,
            },
            snapshot: None,
            gpu,
            sweep_backend,
        })
    }

    /// Write the checkpoint atomically (logs flushed first, their lengths recorded).
    fn checkpoint(&mut self, elapsed_s: f64) -> Result<u64> {
        for l in self.logs.all().into_iter().flatten() {
            l.flush()?;
        }
        self.logs.tb.flush()?;
        let mut c = self.c.clone();
        c.elapsed_s = elapsed_s;
        c.log_bytes = [
            self.logs.episodes.bytes(),
            self.logs.metrics.bytes(),
            self.logs.evals.bytes(),
            self.logs.tb.bytes(),
            self.logs.detector.as_ref().map_or(0, |l| l.bytes()),
            self.logs.rewards.as_ref().map_or(0, |l| l.bytes()),
        ];
        c.rngs = [
            self.act_rng.state(),
            self.sample_rng.state(),
            self.update_rng.state(),
        ];
        let mut w = checkpoint::Writer::new();
        w.bytes("config.toml", self.cfg.to_toml().into_bytes());
        w.json("counters", &c)?;
        self.vec.save(&mut w, "env");
        self.buffer.save(&mut w, "buffer");
        self.sampler.save(&mut w, "sampler");
        self.agent.save(&mut w)?;
        if let Some(d) = &self.deer {
            w.json("deer", d)?;
            w.array("deer.doe_cache", &d.doe_cache);
        }
        if let Some(snap) = &self.snapshot {
            save_module(snap, &mut w, "deer.snapshot");
        }
        w.save(&self.dir.join(CHECKPOINT))
    }

    /// Restore everything from the run directory's checkpoint (the caller opens the logs, cut back
    /// to the lengths the checkpoint's counters record).
    fn restore(&mut self, r: &checkpoint::Reader) -> Result<()> {
        let stored = Config::parse(
            std::str::from_utf8(r.bytes("config.toml")?).context("checkpoint config is not UTF-8")?,
            &[],
        )
        .context("the checkpoint's config")?;
        if !stored.same_experiment(&self.cfg) {
            bail!(
                "the checkpoint was written under another config (env, agent, replay or seed differ from \
                 config.toml)"
            );
        }
        self.c = r.json("counters")?;
        self.vec.load(r, "env")?;
        self.buffer.load(r, "buffer")?;
        self.sampler.load(r, "sampler")?;
        self.agent.load(r)?;
        if self.deer.is_some() {
            let mut d: DeerState = r.json("deer")?;
            // the settings come from this run's config, not from their JSON copy
            d.set_config(&self.cfg.replay.deer);
            d.doe_cache = r.array("deer.doe_cache")?;
            if d.boundary.is_some() {
                self.snapshot = Some(load_module(self.agent.critic(), r, "deer.snapshot")?);
            }
            self.deer = Some(d);
        }
        let [a, s, u] = self.c.rngs;
        (self.act_rng, self.sample_rng, self.update_rng) =
            (Rng::from_state(a), Rng::from_state(s), Rng::from_state(u));
        Ok(())
    }

    /// DEER's full refresh: |TD| and DoE for every stored transition (one sweep), then every
    /// priority from them and a tree rebuild; writes the priority log when one is due.
    fn sweep(&mut self, step: u64) -> Result<()> {
        let d = self.deer.as_mut().expect("sweeps are DEER's");
        let nets = self
            .agent
            .sweep_nets(self.snapshot.as_ref(), self.cfg.agent.gamma);
        let b = &self.buffer;
        let rule = d.priority_params(self.cfg.replay.per.alpha);
        let (out, leaves) = match &mut self.gpu {
            Some(g) => {
                g.sync(&b.transitions(), b.inserted())?;
                let (out, leaves) = g.run(&nets, &rule, b.len())?;
                (out, leaves.into_iter().map(f64::from).collect())
            }
            None => {
                let out = sweep_cpu(&b.transitions(), &nets, d.cfg.sweep_chunk);
                let leaves = rule.leaves(&out, &b.step[..b.len()]);
                (out, leaves)
            }
        };
        self.sampler.rebuild(b, &leaves)?;
        d.next_refresh = step + d.cfg.priority_refresh_every;
        if !d.cfg.batch_doe {
            d.doe_cache.clone_from(&out.doe);
        }
        if d.priority_log_due(step) {
            let steps = &d.cfg.priority_log_steps;
            while d.logged < steps.len() && step >= steps[d.logged] {
                d.logged += 1;
            }
            let p = d.priorities(&out.abs_td, &out.doe, &b.step[..b.len()]);
            write_priority_log(&self.dir, step, b, d.boundary, &out, &p)?;
        }
        Ok(())
    }

    fn mean_return(&self) -> Option<f64> {
        let r = &self.c.recent;
        (!r.is_empty()).then(|| r.iter().sum::<f64>() / r.len() as f64)
    }

    /// Run from the current state to total_steps (or Ctrl-C).
    fn run(&mut self) -> Result<Outcome> {
        let cfg = self.cfg.clone();
        let mut progress = Progress::new(cfg.total_steps, self.vec.global_step());
        let mut timers = Timers::default();
        let mut step_batch = StepBatch::default();
        let mut data: Vec<Batch> = Vec::new();
        let t0 = Instant::now();
        let start_step = self.vec.global_step();
        let (start_grad, before) = (self.c.grad_steps, self.c.elapsed_s);
        let elapsed = |t0: &Instant| before + t0.elapsed().as_secs_f64();
        let n = self.vec.num_envs();
        let mut interrupted = false;

        while self.vec.global_step() < cfg.total_steps {
            let obs = self.vec.obs().to_vec();
            let actions = if self.vec.global_step() < cfg.train.learning_starts {
                random_actions(&self.probe, n, 1, &mut self.act_rng).remove(0)
            } else {
                self.agent.act(&obs, n, true, &mut self.act_rng)
            };
            let te = Instant::now();
            self.vec.step(&actions, &mut step_batch)?;
            timers.env += te.elapsed();
            let step = self.vec.global_step();
            let ids = self.buffer.push_step(&obs, &actions, &step_batch, step)?;
            self.sampler.on_insert(&self.buffer, ids)?;
            let mean_reward = step_batch.reward.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
            if let Some(l) = self.logs.rewards.as_mut() {
                l.row(&[step.to_string(), mean_reward.to_string()])?;
            }
            if let Some(d) = self.deer.as_mut()
                && step > cfg.train.learning_starts
            {
                let t = Instant::now();
                if let Some(det) = d.on_reward(mean_reward, n, step) {
                    let log = self.logs.detector.as_mut().expect("DEER runs log detector.csv");
                    log.row(&[
                        step.to_string(),
                        det.point.t.to_string(),
                        det.point.score.to_string(),
                        d.score_weight().to_string(),
                        (det.change_step.is_some() as u8).to_string(),
                        det.change_step.map_or(String::new(), |c| c.to_string()),
                    ])?;
                    self.logs.tb.scalar("deer/score", det.point.score, step)?;
                    if let Some(c) = det.change_step {
                        // Q_{i-1}: the critic as it is when the change is declared
                        self.snapshot = Some(self.agent.critic());
                        d.next_refresh = step;
                        self.logs.tb.scalar("deer/change_point", c as f64, step)?;
                        progress.note(&format!("change point at step {c} (declared at {step})"));
                    }
                }
                timers.detector += t.elapsed();
            }
            for e in &step_batch.episodes {
                self.logs.episodes.row(&[
                    step.to_string(),
                    e.env_id.to_string(),
                    e.ret.to_string(),
                    e.len.to_string(),
                    e.phase.to_string(),
                ])?;
                self.logs.tb.scalar("charts/episodic_return", e.ret, step)?;
                self.logs
                    .tb
                    .scalar("charts/episodic_length", e.len as f64, step)?;
                self.c.recent.push_back(e.ret);
                if self.c.recent.len() > 20 {
                    self.c.recent.pop_front();
                }
                self.c.episodes += 1;
            }

            if step > cfg.train.learning_starts {
                self.c.owed += cfg.train.replay_ratio * n as f64;
                let progress_frac = step as f64 / cfg.total_steps as f64;
                while self.c.owed >= 1.0 {
                    self.c.owed -= 1.0;
                    let ts = Instant::now();
                    let batches = self.sampler.sample(
                        &self.buffer,
                        cfg.agent.batch_size,
                        progress_frac,
                        &mut self.sample_rng,
                    )?;
                    data.resize_with(batches.len(), Batch::default);
                    for (b, d) in batches.iter().zip(data.iter_mut()) {
                        self.buffer.gather(&b.sample.slots, d);
                    }
                    timers.sample += ts.elapsed();
                    let tu = Instant::now();
                    let stats: UpdateStats = self
                        .agent
                        .update(&batches, &data[..batches.len()], &mut self.update_rng)
                        .with_context(|| {
                            format!(
                                "update at global step {step}; the last good checkpoint ({}) is left as it was",
                                self.dir.join(CHECKPOINT).display()
                            )
                        })?;
                    timers.update += tu.elapsed();
                    let ts = Instant::now();
                    for (k, (b, td)) in batches.iter().zip(&stats.abs_td).enumerate() {
                        if !b.update_priorities || td.is_empty() {
                            continue;
                        }
                        match &self.deer {
                            Some(d) => {
                                let p = d.batch_priorities(
                                    self.snapshot.as_ref(),
                                    &self.buffer,
                                    &b.sample.slots,
                                    &data[k],
                                    td,
                                    &stats.q_min[k],
                                );
                                self.sampler.set_priorities(&self.buffer, &b.sample.ids, &p)?;
                            }
                            None => {
                                self.sampler.update(&self.buffer, &b.sample.ids, td)?;
                            }
                        }
                    }
                    if self.deer.is_some() {
                        timers.deer_batch += ts.elapsed();
                    }
                    timers.sample += ts.elapsed();
                    self.c.grad_steps += 1;
                    // the actor trains every policy_frequency updates: keep its latest loss for the log
                    let actor_loss = stats
                        .actor_loss
                        .or(self.c.last.as_ref().and_then(|l| l.actor_loss));
                    self.c.last = Some(LastStats {
                        critic_loss: stats.critic_loss,
                        actor_loss,
                        alpha: stats.alpha,
                        mean_q: stats.mean_q,
                    });
                }
            }

            if step > cfg.train.learning_starts
                && let Some(d) = &self.deer
                && (step >= d.next_refresh || d.priority_log_due(step))
            {
                let t = Instant::now();
                self.sweep(step)?;
                timers.sweep += t.elapsed();
            }

            let secs = elapsed(&t0);
            if step >= self.c.next_log {
                self.c.next_log += cfg.train.log_every;
                let (cl, al, alpha, q) = match &self.c.last {
                    Some(s) => (
                        s.critic_loss.to_string(),
                        s.actor_loss.map_or(String::new(), |a| a.to_string()),
                        s.alpha.to_string(),
                        s.mean_q.to_string(),
                    ),
                    None => Default::default(),
                };
                let seg = t0.elapsed().as_secs_f64().max(1e-9);
                let sps = (step - start_step) as f64 / seg;
                let gps = (self.c.grad_steps - start_grad) as f64 / seg;
                self.logs.metrics.row(&[
                    step.to_string(),
                    cl,
                    al,
                    alpha,
                    q,
                    format!("{sps:.1}"),
                    format!("{gps:.1}"),
                ])?;
                let tb = &mut self.logs.tb;
                if let Some(s) = &self.c.last {
                    tb.scalar("losses/qf_loss", s.critic_loss as f64, step)?;
                    if let Some(a) = s.actor_loss {
                        tb.scalar("losses/actor_loss", a as f64, step)?;
                    }
                    if cfg.agent.algo == crate::agent::Algo::Sac {
                        tb.scalar("losses/alpha", s.alpha as f64, step)?;
                    }
                    tb.scalar("losses/qf1_values", s.mean_q as f64, step)?;
                }
                tb.scalar("charts/SPS", sps, step)?;
                tb.scalar("charts/grad_steps_per_s", gps, step)?;
                tb.flush()?;
                self.logs.episodes.flush()?;
                self.logs.metrics.flush()?;
            }
            if cfg.train.eval_every > 0 && step >= self.c.next_eval {
                self.c.next_eval += cfg.train.eval_every;
                let phase = self.vec.max_phase() as usize;
                let r = evaluate(
                    &cfg,
                    &mut self.agent,
                    &self.schedule,
                    phase,
                    cfg.train.eval_episodes,
                    cfg.seed ^ step,
                )?;
                self.logs.evals.row(&[
                    step.to_string(),
                    r.to_string(),
                    cfg.train.eval_episodes.to_string(),
                    phase.to_string(),
                ])?;
                self.logs.evals.flush()?;
                self.logs.tb.scalar("eval/mean_return", r, step)?;
            }
            progress.update(
                step,
                (step - start_step) as f64 / t0.elapsed().as_secs_f64().max(1e-9),
                self.mean_return(),
                self.vec.max_phase(),
            );
            if step >= self.c.next_checkpoint {
                let every = cfg.train.checkpoint_every.max(1);
                self.c.next_checkpoint += (step - self.c.next_checkpoint) / every * every + every;
                self.checkpoint(secs)?;
            }
            if INTERRUPTED.swap(false, Ordering::SeqCst) {
                interrupted = true;
                break;
            }
        }
        progress.finish();
        let secs = elapsed(&t0);
        let bytes = self.checkpoint(secs)?;
        let seg = t0.elapsed().as_secs_f64().max(1e-9);
        let step = self.vec.global_step();
        if interrupted {
            eprintln!(
                "interrupted at step {step}: checkpoint written; continue with `deer train --resume {}`",
                self.dir.display()
            );
        }
        let summary = json!({
                "run_dir": self.dir.display().to_string(),
                "task": cfg.env.task.name(),
                "algo": cfg.agent.algo.name(),
                "sampler": cfg.replay.sampler.name(),
                "device": self.device_kind,
                "priority_sweeps": self.deer.as_ref().map(|_| self.sweep_backend.clone()),
                "env_steps": step,
                "total_steps": cfg.total_steps,
                "segment_env_steps": step - start_step,
                "grad_steps": self.c.grad_steps,
                "episodes": self.c.episodes,
                "mean_return_last_20": self.mean_return(),
                "wall_s": secs,
                "env_steps_per_s": (step - start_step) as f64 / seg,
                "grad_steps_per_s": (self.c.grad_steps - start_grad) as f64 / seg,
                "checkpoint_bytes": bytes,
                "interrupted": interrupted,
                "time_s": {
                    "env": timers.env.as_secs_f64(),
                    "sample_and_priorities": timers.sample.as_secs_f64(),
                    "update": timers.update.as_secs_f64(),
                    "deer_detector": timers.detector.as_secs_f64(),
                    "deer_batch_priorities": timers.deer_batch.as_secs_f64(),
                    "deer_sweeps": timers.sweep.as_secs_f64(),
                },
                "change_points": self.deer.as_ref().map(|d| d.changes.clone()),
        });
        crate::checkpoint::write_atomic(
            &self.dir.join(SUMMARY),
            serde_json::to_string_pretty(&summary)?.as_bytes(),
        )?;
        Ok(Outcome { interrupted, summary })
    }
}

/// `priorities/step_<step>.csv`: every held transition's sweep figures and priority (Fig. 7).
fn write_priority_log(
    dir: &Path,
    step: u64,
    b: &ReplayBuffer,
    boundary: Option<u64>,
    out: &SweepOutput,
    p: &[f64],
) -> Result<()> {
    let dir = dir.join("priorities");
    std::fs::create_dir_all(&dir)?;
    let mut w = Csv::create(&dir.join(format!("step_{step}.csv")), PRIORITIES_HEADER)?;
    for k in 0..b.len() {
        let pre = boundary.is_some_and(|bd| b.step[k] <= bd);
        w.row(&[
            k.to_string(),
            b.step[k].to_string(),
            b.phase[k].to_string(),
            (pre as u8).to_string(),
            out.abs_td[k].to_string(),
            out.doe[k].to_string(),
            p[k].to_string(),
        ])?;
    }
    w.flush()
}

/// Where DEER's sweeps run: a GPU context or the CPU path, and why.
struct SweepBackend {
    context: Option<GpuContext>,
    reason: String,
}

impl SweepBackend {
    /// Open a device only for DEER samplers (the others never sweep).
    fn choose(cfg: &Config) -> Result<SweepBackend> {
        if cfg.replay.sampler.deer_variant().is_none() {
            return Ok(SweepBackend {
                context: None,
                reason: "no sweeps (not a DEER sampler)".into(),
            });
        }
        let (context, reason) = GpuContext::for_backend(cfg.train.priority_backend)?;
        eprintln!("priority sweeps: {reason}");
        Ok(SweepBackend { context, reason })
    }
}

fn record_device(dir: &Path, chosen: &device::Chosen, sweeps: &SweepBackend) -> Result<()> {
    std::fs::write(
        dir.join("device.txt"),
        format!(
            "{}\n{}\npriority sweeps: {}\n",
            chosen.kind, chosen.reason, sweeps.reason
        ),
    )?;
    Ok(())
}

/// Train from a config into a new run directory under `out`.
pub fn train(cfg: &Config, out: &Path) -> Result<Outcome> {
    let dir = crate::collect::make_run_dir(
        out,
        cfg,
        &format!("{}__{}", cfg.agent.algo.name(), cfg.replay.sampler.name()),
    )?;
    train_in(cfg, &dir)
}

/// Train from a config into the given (new or empty) run directory.
pub fn train_in(cfg: &Config, dir: &Path) -> Result<Outcome> {
    let chosen = device::choose(cfg.train.device)?;
    eprintln!("device: {} ({})", chosen.kind, chosen.reason);
    std::fs::create_dir_all(dir).with_context(|| format!("creating run directory {}", dir.display()))?;
    std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
    let dir = dir.to_path_buf();
    let sweeps = SweepBackend::choose(cfg)?;
    record_device(&dir, &chosen, &sweeps)?;
    let logs = Logs::open(&dir, cfg, None)?;
    Trainer::build(cfg, &dir, &chosen, sweeps, logs)?.run()
}

/// Continue the run in `dir` from its checkpoint. `overrides` (`key=value`) may change only
/// `total_steps` and `train.*` (e.g. to extend a finished run or move to another device).
pub fn resume(
    dir: &Path,
    overrides: &[String],
    device: Option<device::DeviceChoice>,
    priority_backend: Option<PriorityBackend>,
) -> Result<Outcome> {
    if !dir.is_dir() {
        bail!("--resume {}: no such run directory", dir.display());
    }
    let ckpt = dir.join(CHECKPOINT);
    if !ckpt.is_file() {
        bail!(
            "--resume {}: no {CHECKPOINT} in it (checkpoints are written every train.checkpoint_every steps, \
             on Ctrl-C and at the end)",
            dir.display()
        );
    }
    let path = dir.join("config.toml");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading config {}", path.display()))?;
    let stored = Config::parse(&text, &[]).with_context(|| format!("config {}", path.display()))?;
    let mut cfg = Config::parse(&text, overrides).with_context(|| format!("config {}", path.display()))?;
    if let Some(d) = device {
        cfg.train.device = d;
    }
    if let Some(p) = priority_backend {
        cfg.train.priority_backend = p;
    }
    if !cfg.same_experiment(&stored) {
        bail!("--set on --resume may change only total_steps and train.* keys");
    }
    let reader = checkpoint::Reader::open(&ckpt)?;
    let chosen = device::choose(cfg.train.device)?;
    eprintln!("device: {} ({})", chosen.kind, chosen.reason);
    // cut each log back to its length at the checkpoint
    let counters: Counters = reader.json("counters")?;
    let logs = Logs::open(dir, &cfg, Some(counters.log_bytes))?;
    let sweeps = SweepBackend::choose(&cfg)?;
    let reason = sweeps.reason.clone();
    let mut t = Trainer::build(&cfg, dir, &chosen, sweeps, logs)?;
    t.restore(&reader)?;
    drop(reader);
    // train.checkpoint_every may have changed with --set
    t.c.next_checkpoint = match cfg.train.checkpoint_every {
        0 => u64::MAX,
        every if t.c.next_checkpoint == u64::MAX => t.vec.global_step() + every,
        _ => t.c.next_checkpoint,
    };
    if cfg != stored {
        std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
    }
    record_device(
        dir,
        &chosen,
        &SweepBackend {
            context: None,
            reason,
        },
    )?;
    eprintln!("resuming {} at step {}", dir.display(), t.vec.global_step());
    t.run()
}
