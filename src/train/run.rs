//! The training loop, CleanRL's shape: collect from the vector env, store, sample, update, set
//! priorities, log, evaluate, checkpoint. DEER samplers plug in through the `Deer` component's hooks;
//! every other sampler never sees DEER's types. Checkpoints every `train.checkpoint_every` steps, on
//! a stop signal and at the end; `resume` continues a run directory from its checkpoint exactly where
//! it stopped.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::log::{Csv, Progress};
use super::summary::{PhysicsSwitch, Summary, TimeSplit};
use super::tensorboard::EventWriter;
use crate::adapt::{Deer, Detection};
use crate::agent::{ActionScale, Agent, UpdateStats, device};
use crate::checkpoint;
use crate::config::Config;
use crate::env::{Env, PhysicsSchedule, StepBatch, VecEnv, random_actions};
use crate::gpu::{GpuContext, GpuRefresh, GpuRefreshOptions, PriorityBackend};
use crate::replay::{Batch, ReplayBuffer, Sampler};
use crate::rng::{Rng, streams};

pub use super::summary::SUMMARY;
/// The checkpoint's file name inside a run directory.
pub const CHECKPOINT: &str = "checkpoint.bin";
/// The policy as of the latest checkpoint, and the best one by evaluation return (`deer eval`).
pub const POLICY: &str = "policy.safetensors";
pub const BEST_POLICY: &str = "best_policy.safetensors";

/// What a training call ends with.
pub struct Outcome {
    pub summary: Summary,
    /// Stopped by a signal (after writing a checkpoint).
    pub interrupted: bool,
}

/// Wall time spent in each part of the loop in this segment.
#[derive(Default)]
struct Timers {
    env: Duration,
    sample: Duration,
    update: Duration,
}

/// The latest update's figures, as logged in metrics.csv and under CleanRL's TensorBoard tags
/// (only logged: a checkpoint from an older deer without some of them reads them as 0).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct LastStats {
    qf1_loss: f32,
    qf2_loss: f32,
    qf1_values: f32,
    qf2_values: f32,
    actor_loss: Option<f32>,
    alpha: f32,
    alpha_loss: Option<f32>,
}

/// Each log's length in bytes at a checkpoint (0: the log is not written by this run).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
struct LogBytes {
    episodes: u64,
    metrics: u64,
    eval: u64,
    tensorboard: u64,
    detector: u64,
    rewards: u64,
}

/// The states of the run's random streams (see `rng::streams`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct RngStates {
    act: [u64; 4],
    sample: [u64; 4],
    update: [u64; 4],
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
    /// Time split of the earlier segments.
    earlier: TimeSplit,
    log_bytes: LogBytes,
    rngs: RngStates,
    /// When each scheduled physics change reached the copies.
    switches: Vec<PhysicsSwitch>,
    /// The best evaluation return so far as f64 bits (its policy is `best_policy.safetensors`).
    #[serde(default)]
    best_eval: Option<u64>,
    /// PER and DEER: the importance weights drawn since the last metrics row.
    #[serde(default)]
    is_weights: super::is_weights::IsWeightSums,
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

pub use super::rows::{DETECTOR_HEADER, EPISODES_HEADER, EVAL_HEADER, METRICS_HEADER, REWARDS_HEADER};
use super::rows::{DetectorRow, EpisodeRow, EvalRow, MetricsRow, RewardRow};
pub use crate::adapt::PRIORITIES_HEADER;

impl Logs {
    /// Create a run's logs in `dir`, or, given their lengths at a checkpoint, reopen them cut back
    /// to those lengths (a log the checkpoint did not know, length 0, starts afresh).
    fn open(dir: &Path, cfg: &Config, at: Option<LogBytes>) -> Result<Logs> {
        let csv = |name: &str, header: &str, bytes: fn(&LogBytes) -> u64| match at.map(|b| bytes(&b)) {
            Some(n) if n > 0 => Csv::resume(&dir.join(name), n, header),
            _ => Csv::create(&dir.join(name), header),
        };
        Ok(Logs {
            episodes: csv("episodes.csv", EPISODES_HEADER, |b| b.episodes)?,
            metrics: csv("metrics.csv", METRICS_HEADER, |b| b.metrics)?,
            evals: csv("eval.csv", EVAL_HEADER, |b| b.eval)?,
            tb: match at {
                Some(b) => EventWriter::resume(dir, b.tensorboard)?,
                None => {
                    let mut tb = EventWriter::create(dir)?;
                    tb.text("hyperparameters", &hyperparameters(cfg), 0)?;
                    tb
                }
            },
            detector: match cfg.replay.sampler.deer_variant() {
                Some(_) => Some(csv("detector.csv", DETECTOR_HEADER, |b| b.detector)?),
                None => None,
            },
            rewards: match cfg.train.log_rewards {
                true => Some(csv("rewards.csv", REWARDS_HEADER, |b| b.rewards)?),
                false => None,
            },
        })
    }

    fn flush(&mut self) -> Result<()> {
        for l in [
            Some(&mut self.episodes),
            Some(&mut self.metrics),
            Some(&mut self.evals),
        ]
        .into_iter()
        .chain([self.detector.as_mut(), self.rewards.as_mut()])
        .flatten()
        {
            l.flush()?;
        }
        self.tb.flush()
    }

    fn bytes(&self) -> LogBytes {
        LogBytes {
            episodes: self.episodes.bytes(),
            metrics: self.metrics.bytes(),
            eval: self.evals.bytes(),
            tensorboard: self.tb.bytes(),
            detector: self.detector.as_ref().map_or(0, |l| l.bytes()),
            rewards: self.rewards.as_ref().map_or(0, |l| l.bytes()),
        }
    }
}

/// The config as CleanRL's hyperparameter table: `|param|value|` rows of every key, dotted.
fn hyperparameters(cfg: &Config) -> String {
    fn walk(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }
            }
            toml::Value::String(s) => out.push(format!("|{prefix}|{s}|")),
            other => out.push(format!("|{prefix}|{other}|")),
        }
    }
    let table: toml::Value = toml::from_str(&cfg.to_toml()).expect("a config serialises to TOML");
    let mut rows = vec!["|param|value|".to_string(), "|-|-|".to_string()];
    walk("", &table, &mut rows);
    rows.join("\n")
}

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
    let mut rng = Rng::new(seed, streams::EVAL);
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
    /// DEER samplers: the detector, snapshots, per-slot caches and refreshes.
    deer: Option<Deer>,
    /// The run directory's writer lock, held while the trainer lives.
    _lock: crate::lock::DirLock,
}

impl Trainer {
    /// Build a fresh run's state (the logs are the caller's: created or resumed).
    fn build(
        cfg: &Config,
        dir: &Path,
        chosen: &device::Chosen,
        refresh: RefreshChoice,
        logs: Logs,
        lock: crate::lock::DirLock,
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
        let deer = match cfg.replay.sampler.deer_variant() {
            Some(v) => {
                let gpu = match refresh.context {
                    Some(ctx) => {
                        let nets = agent.refresh_nets(None, cfg.agent.gamma);
                        let (od, ad) = (spec.obs_dim, spec.act_dim);
                        let opts = GpuRefreshOptions::default();
                        let g = GpuRefresh::new(ctx, &nets, od, ad, cfg.replay.capacity, opts)?;
                        Some(Box::new(g) as Box<dyn crate::adapt::refresh::RefreshBackend>)
                    }
                    None => None,
                };
                Some(Deer::new(
                    &cfg.replay.deer,
                    v,
                    cfg.seed,
                    cfg.replay.capacity,
                    gpu,
                )?)
            }
            None => None,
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
            act_rng: Rng::new(cfg.seed, streams::ACT),
            sample_rng: Rng::new(cfg.seed, streams::SAMPLE),
            update_rng: Rng::new(cfg.seed, streams::UPDATE),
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
                earlier: TimeSplit::default(),
                log_bytes: LogBytes::default(),
                rngs: RngStates::default(),
                switches: Vec::new(),
                best_eval: None,
                is_weights: Default::default(),
            },
            logs,
            deer,
            _lock: lock,
        })
    }

    /// Write the checkpoint atomically (logs flushed first, their lengths recorded).
    fn checkpoint(&mut self, elapsed_s: f64, split: TimeSplit) -> Result<u64> {
        self.logs.flush()?;
        let mut c = self.c.clone();
        c.elapsed_s = elapsed_s;
        c.earlier = split;
        c.log_bytes = self.logs.bytes();
        c.rngs = RngStates {
            act: self.act_rng.state(),
            sample: self.sample_rng.state(),
            update: self.update_rng.state(),
        };
        let mut w = checkpoint::Writer::new();
        w.bytes("config.toml", self.cfg.to_toml().into_bytes());
        w.json("counters", &c)?;
        self.vec.save(&mut w, "env");
        self.buffer.save(&mut w, "buffer");
        self.sampler.save(&mut w, "sampler");
        self.agent.save(&mut w)?;
        if let Some(d) = &self.deer {
            d.save(&mut w)?;
        }
        let bytes = w.save(&self.dir.join(CHECKPOINT))?;
        self.agent
            .export_policy(self.cfg.env.task, &self.dir.join(POLICY))?;
        Ok(bytes)
    }

    /// Restore everything from the run directory's checkpoint (the caller opens the logs, cut back
    /// to the lengths the checkpoint's counters record).
    fn restore(&mut self, r: &checkpoint::Reader) -> Result<()> {
        if !checkpoint_config(r)?.same_experiment(&self.cfg) {
            bail!(
                "the checkpoint was written under another config (env, agent, replay or seed differ from \
                 config.toml)"
            );
        }
        self.restore_learning(r)?;
        self.sampler.load(r, "sampler")?;
        if let Some(d) = self.deer.as_mut() {
            d.load(r, &self.agent.critic())?;
        }
        Ok(())
    }

    /// Restore what a branch shares with its trunk: counters, env copies, buffer, networks and
    /// optimizers, random streams. The sampler starts as it defines for data already held (PER and
    /// LA3P: every transition at the initial maximum priority; DEER: a full refresh at the first
    /// learning step), and DEER's detector is warmed with the trunk's reward stream.
    fn restore_branch(&mut self, r: &checkpoint::Reader, rewards: &[f64]) -> Result<()> {
        self.restore_learning(r)?;
        let held = self.buffer.inserted() - self.buffer.len() as u64..self.buffer.inserted();
        self.sampler.on_insert(&self.buffer, held.clone())?;
        if let Some(d) = self.deer.as_mut() {
            d.on_insert(&self.buffer, held);
            d.warm(rewards, self.vec.num_envs(), self.vec.global_step(), self.agent.critic());
        }
        Ok(())
    }

    fn restore_learning(&mut self, r: &checkpoint::Reader) -> Result<()> {
        self.c = r.json("counters")?;
        self.vec.load(r, "env")?;
        self.buffer.load(r, "buffer")?;
        self.check_counters()?;
        self.agent.load(r)?;
        let g = &self.c.rngs;
        (self.act_rng, self.sample_rng, self.update_rng) = (
            Rng::from_state(g.act),
            Rng::from_state(g.sample),
            Rng::from_state(g.update),
        );
        Ok(())
    }

    /// What the restored counters must satisfy: one transition stored per env step, the sampler's
    /// and the loop's counters within what that many steps allow.
    fn check_counters(&self) -> Result<()> {
        let (step, c) = (self.vec.global_step(), &self.c);
        let bad = |what: String| anyhow::anyhow!("checkpoint counters are inconsistent: {what}");
        if self.buffer.inserted() != step {
            return Err(bad(format!(
                "env.global_step = {step} but buffer.inserted = {} (one transition per env step)",
                self.buffer.inserted()
            )));
        }
        if c.episodes > step {
            return Err(bad(format!("{} episodes in {step} env steps", c.episodes)));
        }
        let most_grad = (step as f64 * self.cfg.train.replay_ratio).ceil() as u64 + 1;
        if c.grad_steps > most_grad {
            return Err(bad(format!(
                "{} gradient steps in {step} env steps at replay ratio {}",
                c.grad_steps, self.cfg.train.replay_ratio
            )));
        }
        if !(c.elapsed_s.is_finite() && c.elapsed_s >= 0.0 && (0.0..1.0 + 1e-9).contains(&c.owed.fract())) {
            return Err(bad(format!("elapsed {} s, owed {}", c.elapsed_s, c.owed)));
        }
        Ok(())
    }

    fn mean_return(&self) -> Option<f64> {
        let r = &self.c.recent;
        (!r.is_empty()).then(|| r.iter().sum::<f64>() / r.len() as f64)
    }

    fn learning(&self, step: u64) -> bool {
        step > self.cfg.train.learning_starts
    }

    /// Collect: one vector step with the policy (random actions before learning starts), stored in
    /// the buffer and registered with the sampler (and DEER). Returns the new global step.
    fn collect(&mut self, sb: &mut StepBatch, timers: &mut Timers) -> Result<u64> {
        let n = self.vec.num_envs();
        let obs = self.vec.obs().to_vec();
        let actions = if self.vec.global_step() < self.cfg.train.learning_starts {
            random_actions(&self.probe, n, 1, &mut self.act_rng).remove(0)
        } else {
            self.agent.act(&obs, n, true, &mut self.act_rng)
        };
        let te = Instant::now();
        self.vec.step(&actions, sb)?;
        timers.env += te.elapsed();
        let step = self.vec.global_step();
        let ids = self.buffer.push_step(&obs, &actions, sb, step)?;
        self.sampler.on_insert(&self.buffer, ids.clone())?;
        if let Some(d) = self.deer.as_mut() {
            d.on_insert(&self.buffer, ids);
        }
        self.note_switches(sb, step);
        Ok(step)
    }

    /// Record when each scheduled physics phase first reached a copy and when it reached them all.
    fn note_switches(&mut self, sb: &StepBatch, step: u64) {
        let (lo, hi) = match (sb.phase.iter().min(), sb.phase.iter().max()) {
            (Some(&lo), Some(&hi)) => (lo, hi),
            _ => return,
        };
        for phase in 1..=hi {
            let scheduled = self.schedule.changes[phase as usize - 1].at_step;
            match self.c.switches.iter_mut().find(|s| s.phase == phase) {
                Some(s) => {
                    if s.all.is_none() && lo >= phase {
                        s.all = Some(step);
                    }
                }
                None => self.c.switches.push(PhysicsSwitch {
                    phase,
                    scheduled,
                    first: step,
                    all: (lo >= phase).then_some(step),
                }),
            }
        }
    }

    /// Log the step: the reward stream (rewards.csv, DEER's detector) and finished episodes.
    fn record(&mut self, step: u64, sb: &StepBatch, progress: &mut Progress) -> Result<()> {
        let n = sb.reward.len();
        let mean_reward = sb.reward.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
        if let Some(l) = self.logs.rewards.as_mut() {
            l.put(&RewardRow {
                global_step: step,
                reward: mean_reward,
            })?;
        }
        if self.learning(step)
            && let Some(d) = self.deer.as_mut()
            && let Some(det) = d.on_reward(mean_reward, n, step, &self.agent)
        {
            self.log_detection(step, &det, progress)?;
        }
        for e in &sb.episodes {
            self.logs.episodes.put(&EpisodeRow {
                global_step: step,
                env_id: e.env_id,
                ret: e.ret,
                length: e.len as u64,
                phase: e.phase,
            })?;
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
        Ok(())
    }

    fn log_detection(&mut self, step: u64, det: &Detection, progress: &mut Progress) -> Result<()> {
        let log = self.logs.detector.as_mut().expect("DEER runs log detector.csv");
        log.put(&DetectorRow {
            global_step: step,
            stream_t: det.point.t,
            score: det.point.score,
            weight: det.weight,
            detected: det.change_step.is_some() as u8,
            change_step: det.change_step,
        })?;
        self.logs.tb.scalar("deer/score", det.point.score, step)?;
        if let Some(c) = det.change_step {
            self.logs.tb.scalar("deer/change_point", c as f64, step)?;
            progress.note(&format!("change point at step {c} (declared at {step})"));
        }
        Ok(())
    }

    /// Train: the gradient steps this vector step owes (replay ratio), each sample -> update ->
    /// priorities.
    fn train(&mut self, step: u64, data: &mut Vec<Batch>, timers: &mut Timers) -> Result<()> {
        if !self.learning(step) {
            return Ok(());
        }
        self.c.owed += self.cfg.train.replay_ratio * self.vec.num_envs() as f64;
        let progress = step as f64 / self.cfg.total_steps as f64;
        while self.c.owed >= 1.0 {
            self.c.owed -= 1.0;
            let ts = Instant::now();
            let batches = self.sampler.sample(
                &self.buffer,
                self.cfg.agent.batch_size,
                progress,
                &mut self.sample_rng,
            )?;
            self.note_is_weights(&batches);
            data.resize_with(batches.len(), Batch::default);
            for (b, d) in batches.iter().zip(data.iter_mut()) {
                self.buffer.gather(&b.sample.slots, d);
            }
            timers.sample += ts.elapsed();
            let tu = Instant::now();
            let stats = self
                .agent
                .update(&batches, &data[..batches.len()], &mut self.update_rng)
                .with_context(|| {
                    let ckpt = self.dir.join(CHECKPOINT);
                    match ckpt.is_file() {
                        true => format!(
                            "update at global step {step}; the last checkpoint {} is kept",
                            ckpt.display()
                        ),
                        false => format!(
                            "update at global step {step}, before the first checkpoint (nothing to resume)"
                        ),
                    }
                })?;
            timers.update += tu.elapsed();
            let ts = Instant::now();
            match self.deer.as_mut() {
                Some(d) => d.after_update(&batches, data, &stats, &self.buffer, &mut self.sampler)?,
                None => {
                    for (b, td) in batches.iter().zip(&stats.abs_td) {
                        if b.update_priorities && !td.is_empty() {
                            self.sampler.update(&self.buffer, &b.sample.ids, td)?;
                        }
                    }
                }
            }
            timers.sample += ts.elapsed();
            self.c.grad_steps += 1;
            self.keep_stats(&stats);
        }
        Ok(())
    }

    /// PER and DEER: add the critic batch's importance weights to this row's sums, each draw marked
    /// post-change as the sampler sees it (DEER: after its newest change point; PER: under the
    /// newest physics phase, once a change has reached the copies).
    fn note_is_weights(&mut self, batches: &[crate::replay::TrainBatch]) {
        if !self.cfg.replay.sampler.is_weighted() {
            return;
        }
        let (buffer, phase) = (&self.buffer, self.vec.max_phase());
        let boundary = self.deer.as_ref().map(|d| d.boundary());
        for b in batches.iter().filter(|b| b.update_priorities) {
            let slots = &b.sample.slots;
            let new = |i: usize| match boundary {
                Some(Some(c)) => buffer.step[slots[i]] > c,
                Some(None) => false,
                None => phase > 0 && buffer.phase[slots[i]] == phase,
            };
            self.c.is_weights.add(&b.sample.weights, new);
        }
    }

    /// The latest update's figures (the actor and the temperature train every policy_frequency
    /// updates: their latest losses are kept).
    fn keep_stats(&mut self, s: &UpdateStats) {
        let last = self.c.last.as_ref();
        self.c.last = Some(LastStats {
            qf1_loss: s.qf1_loss,
            qf2_loss: s.qf2_loss,
            qf1_values: s.qf1_values,
            qf2_values: s.qf2_values,
            actor_loss: s.actor_loss.or(last.and_then(|l| l.actor_loss)),
            alpha: s.alpha,
            alpha_loss: s.alpha_loss.or(last.and_then(|l| l.alpha_loss)),
        });
    }

    /// metrics.csv and the TensorBoard scalars, every `train.log_every` steps.
    fn log_metrics(&mut self, step: u64, sps: f64, gps: f64) -> Result<()> {
        if step < self.c.next_log {
            return Ok(());
        }
        self.c.next_log += self.cfg.train.log_every;
        let sac = self.cfg.agent.algo == crate::agent::Algo::Sac;
        let is = self.c.is_weights.take();
        let leaf_ratio = match self.cfg.replay.sampler.is_weighted() {
            true => self.sampler.tree().filter(|t| t.min() > 0.0).map(|t| t.max() / t.min()),
            false => None,
        };
        let last = self.c.last.as_ref();
        self.logs.metrics.put(&MetricsRow {
            global_step: step,
            qf1_loss: last.map(|s| s.qf1_loss),
            qf2_loss: last.map(|s| s.qf2_loss),
            qf_loss: last.map(|s| 0.5 * (s.qf1_loss + s.qf2_loss)),
            qf1_values: last.map(|s| s.qf1_values),
            qf2_values: last.map(|s| s.qf2_values),
            actor_loss: last.and_then(|s| s.actor_loss),
            alpha: last.filter(|_| sac).map(|s| s.alpha),
            alpha_loss: last.and_then(|s| s.alpha_loss),
            env_steps_per_s: (sps * 10.0).round() / 10.0,
            grad_steps_per_s: (gps * 10.0).round() / 10.0,
            is_ess: is.map(|w| w.ess),
            is_weight_mean: is.map(|w| w.mean_weight),
            is_new_draws: is.map(|w| w.new_draws),
            is_new_weight: is.map(|w| w.new_weight),
            leaf_ratio,
        })?;
        let tb = &mut self.logs.tb;
        if let Some(w) = is {
            tb.scalar("replay/is_ess", w.ess, step)?;
            tb.scalar("replay/is_weight_mean", w.mean_weight, step)?;
            tb.scalar("replay/is_new_draws", w.new_draws, step)?;
            tb.scalar("replay/is_new_weight", w.new_weight, step)?;
        }
        if let Some(r) = leaf_ratio {
            tb.scalar("replay/leaf_ratio", r, step)?;
        }
        if let Some(s) = &self.c.last {
            tb.scalar("losses/qf1_loss", s.qf1_loss as f64, step)?;
            tb.scalar("losses/qf2_loss", s.qf2_loss as f64, step)?;
            tb.scalar("losses/qf_loss", 0.5 * (s.qf1_loss + s.qf2_loss) as f64, step)?;
            tb.scalar("losses/qf1_values", s.qf1_values as f64, step)?;
            tb.scalar("losses/qf2_values", s.qf2_values as f64, step)?;
            if let Some(a) = s.actor_loss {
                tb.scalar("losses/actor_loss", a as f64, step)?;
            }
            if sac {
                tb.scalar("losses/alpha", s.alpha as f64, step)?;
            }
            if let Some(a) = s.alpha_loss {
                tb.scalar("losses/alpha_loss", a as f64, step)?;
            }
        }
        tb.scalar("charts/SPS", sps, step)?;
        tb.scalar("charts/grad_steps_per_s", gps, step)?;
        tb.flush()?;
        self.logs.episodes.flush()?;
        self.logs.metrics.flush()
    }

    /// eval.csv: deterministic episodes under the newest physics, every `train.eval_every` steps.
    fn maybe_evaluate(&mut self, step: u64) -> Result<()> {
        let t = &self.cfg.train;
        if t.eval_every == 0 || step < self.c.next_eval {
            return Ok(());
        }
        self.c.next_eval += t.eval_every;
        let phase = self.vec.max_phase() as usize;
        let (episodes, seed) = (t.eval_episodes, self.cfg.seed ^ step);
        let r = evaluate(&self.cfg, &mut self.agent, &self.schedule, phase, episodes, seed)?;
        self.logs.evals.put(&EvalRow {
            global_step: step,
            mean_return: r,
            episodes,
            phase,
        })?;
        self.logs.evals.flush()?;
        if self.c.best_eval.is_none_or(|b| r > f64::from_bits(b)) {
            // as Stable-Baselines3's EvalCallback keeps best_model
            self.c.best_eval = Some(r.to_bits());
            self.agent
                .export_policy(self.cfg.env.task, &self.dir.join(BEST_POLICY))?;
        }
        self.logs.tb.scalar("eval/episodic_return", r, step)
    }

    /// The time split of the whole run so far (earlier segments plus this one).
    fn split(&self, timers: &Timers) -> TimeSplit {
        let e = &self.c.earlier;
        let d = self.deer.as_ref().map(|d| d.times).unwrap_or_default();
        TimeSplit {
            env: e.env + timers.env.as_secs_f64(),
            sample_and_priorities: e.sample_and_priorities + timers.sample.as_secs_f64(),
            update: e.update + timers.update.as_secs_f64(),
            deer_detector: e.deer_detector + d.detector,
            deer_batch_priorities: e.deer_batch_priorities + d.batch_priorities,
            deer_sweeps: e.deer_sweeps + d.refreshes,
            deer_leaves: e.deer_leaves + d.leaves,
        }
    }

    /// Run from the current state to total_steps (or a stop signal). The loop, as CleanRL's:
    /// collect, store, sample and update (with the sampler's priorities), DEER's hooks, log,
    /// evaluate, checkpoint; then the final checkpoint and the summary.
    fn run(&mut self) -> Result<Outcome> {
        self.warn_if_no_learning();
        let total = self.cfg.total_steps;
        let mut progress = Progress::new(total, self.vec.global_step());
        let mut timers = Timers::default();
        let mut sb = StepBatch::default();
        let mut data: Vec<Batch> = Vec::new();
        let seg = Segment::start(self.vec.global_step(), self.c.grad_steps);
        let mut interrupted = false;
        while self.vec.global_step() < total {
            let step = self.collect(&mut sb, &mut timers)?;
            self.record(step, &sb, &mut progress)?;
            self.train(step, &mut data, &mut timers)?;
            self.deer_after_step(step)?;
            let (sps, gps) = seg.rates(step, self.c.grad_steps);
            self.log_metrics(step, sps, gps)?;
            self.maybe_evaluate(step)?;
            progress.update(step, sps, self.mean_return(), self.vec.max_phase());
            self.maybe_checkpoint(step, &seg, &timers)?;
            if crate::signals::stop_requested() {
                interrupted = true;
                break;
            }
        }
        progress.finish();
        self.finish(&seg, &timers, interrupted)
    }

    fn warn_if_no_learning(&self) {
        if self.cfg.train.learning_starts >= self.cfg.total_steps {
            tracing::warn!(
                "train.learning_starts = {} >= total_steps = {}: no gradient step will be taken",
                self.cfg.train.learning_starts,
                self.cfg.total_steps
            );
        }
    }

    /// DEER's hook after a vector step (the detector's scoring, a declaration's snapshot and
    /// refresh, the periodic refresh, priority logs), once learning has started.
    fn deer_after_step(&mut self, step: u64) -> Result<()> {
        if !self.learning(step) {
            return Ok(());
        }
        let Some(d) = self.deer.as_mut() else {
            return Ok(());
        };
        d.after_step(
            step,
            &self.agent,
            self.cfg.agent.gamma,
            &self.buffer,
            &mut self.sampler,
            &self.dir,
        )
    }

    /// A checkpoint every `train.checkpoint_every` env steps (the next one at the first multiple
    /// past this step).
    fn maybe_checkpoint(&mut self, step: u64, seg: &Segment, timers: &Timers) -> Result<()> {
        if step < self.c.next_checkpoint {
            return Ok(());
        }
        let every = self.cfg.train.checkpoint_every.max(1);
        self.c.next_checkpoint += (step - self.c.next_checkpoint) / every * every + every;
        self.checkpoint(self.c.elapsed_s + seg.secs(), self.split(timers))?;
        Ok(())
    }

    /// The final checkpoint and the run's summary.json.
    fn finish(&mut self, seg: &Segment, timers: &Timers, interrupted: bool) -> Result<Outcome> {
        let secs = self.c.elapsed_s + seg.secs();
        let split = self.split(timers);
        let bytes = self.checkpoint(secs, split)?;
        let step = self.vec.global_step();
        if interrupted {
            eprintln!(
                "interrupted at step {step}: checkpoint written; continue with `deer train --resume {}`",
                self.dir.display()
            );
        }
        let (sps, gps) = seg.rates(step, self.c.grad_steps);
        let d = self.deer.as_ref();
        let summary = Summary {
            run_dir: self.dir.display().to_string(),
            task: self.cfg.env.task.name().into(),
            algo: self.cfg.agent.algo.name().into(),
            sampler: self.cfg.replay.sampler.name().into(),
            device: self.device_kind.clone(),
            priority_sweeps: d.map(|d| d.backend()),
            env_steps: step,
            total_steps: self.cfg.total_steps,
            segment_env_steps: step - seg.start_step,
            grad_steps: self.c.grad_steps,
            episodes: self.c.episodes,
            mean_return_last_20: self.mean_return(),
            wall_s: secs,
            env_steps_per_s: sps,
            grad_steps_per_s: gps,
            checkpoint_bytes: bytes,
            interrupted,
            time_s: split,
            change_points: d.map(|d| d.change_points().0.to_vec()),
            declared_at: d.map(|d| d.change_points().1.to_vec()),
            physics_switches: self.c.switches.clone(),
        };
        summary.write(&self.dir)?;
        Ok(Outcome { interrupted, summary })
    }
}

/// This process's part of a run (a resumed run has several): when it started, and the env and
/// gradient steps it started from.
struct Segment {
    t0: Instant,
    start_step: u64,
    start_grad: u64,
}

impl Segment {
    fn start(start_step: u64, start_grad: u64) -> Segment {
        Segment {
            t0: Instant::now(),
            start_step,
            start_grad,
        }
    }

    fn secs(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    /// Env and gradient steps per second in this segment.
    fn rates(&self, step: u64, grad: u64) -> (f64, f64) {
        let t = self.secs().max(1e-9);
        (
            (step - self.start_step) as f64 / t,
            (grad - self.start_grad) as f64 / t,
        )
    }
}

/// Where DEER's refreshes run: a GPU context or the CPU path, and why.
struct RefreshChoice {
    context: Option<GpuContext>,
    reason: String,
}

impl RefreshChoice {
    /// Open a device only for DEER samplers (the others never refresh).
    fn choose(cfg: &Config) -> Result<RefreshChoice> {
        if cfg.replay.sampler.deer_variant().is_none() {
            return Ok(RefreshChoice {
                context: None,
                reason: "no refreshes (not a DEER sampler)".into(),
            });
        }
        let (context, reason) = GpuContext::for_backend(cfg.train.priority_backend)?;
        eprintln!("priority refresh: {reason}");
        Ok(RefreshChoice { context, reason })
    }
}

fn record_device(dir: &Path, chosen: &device::Chosen, reason: &str) -> Result<()> {
    std::fs::write(
        dir.join("device.txt"),
        format!("{}\n{}\npriority refresh: {reason}\n", chosen.kind, chosen.reason),
    )?;
    Ok(())
}

/// Train from a config into a new run directory under `out`.
pub fn train(cfg: &Config, out: &Path) -> Result<Outcome> {
    super::budget::check(cfg)?;
    let dir = crate::collect::make_run_dir(
        out,
        cfg,
        &format!("{}__{}", cfg.agent.algo.name(), cfg.replay.sampler.name()),
    )?;
    train_in(cfg, &dir)
}

/// Train from a config into the given (new or empty) run directory.
pub(crate) fn train_in(cfg: &Config, dir: &Path) -> Result<Outcome> {
    super::budget::check(cfg)?;
    let lock = crate::lock::DirLock::acquire(dir, "run directory")?;
    train_locked(cfg, dir, lock)
}

/// `train_in` with the directory's lock already held.
pub(crate) fn train_locked(cfg: &Config, dir: &Path, lock: crate::lock::DirLock) -> Result<Outcome> {
    super::budget::check(cfg)?;
    let chosen = device::choose(cfg.train.device)?;
    eprintln!("device: {} ({})", chosen.kind, chosen.reason);
    std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
    let refresh = RefreshChoice::choose(cfg)?;
    record_device(dir, &chosen, &refresh.reason)?;
    let logs = Logs::open(dir, cfg, None)?;
    Trainer::build(cfg, dir, &chosen, refresh, logs, lock)?.run()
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
    let lock = crate::lock::DirLock::acquire(dir, "run directory")?;
    let reader = open_checkpoint(dir, "--resume")?;
    let path = dir.join("config.toml");
    let text = crate::csvio::read_text(&path, "config")?;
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
    super::budget::check(&cfg)?;
    let chosen = device::choose(cfg.train.device)?;
    eprintln!("device: {} ({})", chosen.kind, chosen.reason);
    // cut each log back to its length at the checkpoint
    let counters: Counters = reader.json("counters")?;
    let logs = Logs::open(dir, &cfg, Some(counters.log_bytes))?;
    let refresh = RefreshChoice::choose(&cfg)?;
    let reason = refresh.reason.clone();
    let mut t = Trainer::build(&cfg, dir, &chosen, refresh, logs, lock)?;
    t.restore(&reader)?;
    if t.vec.global_step() > cfg.total_steps {
        bail!(
            "--resume {}: the run is at step {} already; total_steps = {} would end it before that",
            dir.display(),
            t.vec.global_step(),
            cfg.total_steps
        );
    }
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
    record_device(dir, &chosen, &reason)?;
    eprintln!("resuming {} at step {}", dir.display(), t.vec.global_step());
    t.run()
}

/// A run directory's checkpoint: `checkpoint.bin`, or, when that one is missing or corrupt, the
/// previous one kept beside it (with a warning naming what was wrong).
pub(crate) fn open_checkpoint(dir: &Path, what: &str) -> Result<checkpoint::Reader> {
    let main = dir.join(CHECKPOINT);
    let prev = checkpoint::previous(&main);
    if !main.is_file() && !prev.is_file() {
        bail!(
            "{what} {}: no {CHECKPOINT} in it (checkpoints are written every train.checkpoint_every steps, \
             on a stop signal and at the end)",
            dir.display()
        );
    }
    let first = match main.is_file() {
        true => checkpoint::Reader::open(&main),
        false => Err(anyhow::anyhow!("{} is missing", main.display())),
    };
    match first {
        Ok(r) => Ok(r),
        Err(e) if prev.is_file() => {
            let r = checkpoint::Reader::open(&prev)
                .with_context(|| format!("{what}: {e:#}; the previous checkpoint is not usable either"))?;
            tracing::warn!("{e:#}; using the previous checkpoint {}", prev.display());
            Ok(r)
        }
        Err(e) => Err(e),
    }
}

/// The config a checkpoint was written under.
fn checkpoint_config(r: &checkpoint::Reader) -> Result<Config> {
    let text = std::str::from_utf8(r.bytes("config.toml")?).context("checkpoint config is not UTF-8")?;
    Config::parse(text, &[]).context("the checkpoint's config")
}

/// What a branch may change against its trunk: the replay sampler and its settings, total_steps,
/// train.*, and physics changes scheduled after the branch point. Everything that made the trunk's
/// history (seed, task, copies, agent, buffer size, earlier changes) must be the trunk's.
fn check_branch(trunk: &Config, branch: &Config, at: u64) -> Result<()> {
    let past = |c: &Config| -> Vec<crate::env::PhysicsChange> {
        c.env
            .changes
            .iter()
            .filter(|ch| ch.at_step < at)
            .cloned()
            .collect()
    };
    let (te, be) = (&trunk.env, &branch.env);
    let differs = [
        ("seed", trunk.seed != branch.seed),
        ("env.task", te.task != be.task),
        ("env.num_envs", te.num_envs != be.num_envs),
        ("env.apply", te.apply != be.apply),
        ("env.changes before the branch point", past(trunk) != past(branch)),
    ];
    if let Some((what, _)) = differs.iter().find(|d| d.1) {
        bail!(
            "--branch: {what} differs from the trunk's; a branch keeps the trunk's history (the seed, \
             env.task, env.num_envs, env.apply and the physics changes before step {at}); changes from \
             step {at} on may differ"
        );
    }
    if trunk.agent != branch.agent || trunk.replay.capacity != branch.replay.capacity {
        bail!(
            "--branch: agent.* and replay.capacity must be the trunk's (the networks and the buffer carry over)"
        );
    }
    if branch.total_steps <= at {
        bail!(
            "--branch: total_steps = {} must be past the branch point (step {at})",
            branch.total_steps
        );
    }
    Ok(())
}

/// Copy a trunk log into the branch's directory, cut to its length at the checkpoint.
fn copy_log(from: &Path, to: &Path, bytes: u64) -> Result<()> {
    if bytes == 0 {
        return Ok(());
    }
    let data = std::fs::read(from).with_context(|| format!("--branch: reading {}", from.display()))?;
    if (data.len() as u64) < bytes {
        bail!(
            "--branch: {} is shorter than its checkpoint recorded",
            from.display()
        );
    }
    std::fs::write(to, &data[..bytes as usize]).with_context(|| format!("writing {}", to.display()))
}

/// `deer train --branch TRUNK`: continue a trunk run from its checkpoint into a new run directory
/// under `out`, with `overrides` applied to the trunk's config (for example another sampler and the
/// physics change right after the branch point). The branch starts with the trunk's logs up to the
/// checkpoint, networks, optimizers, buffer, env copies and random streams, so branches of one trunk
/// differ only by what was changed. DEER branches need the trunk's rewards.csv
/// (`train.log_rewards = true`) to warm their detector.
pub fn branch(trunk: &Path, overrides: &[String], out: &Path) -> Result<Outcome> {
    let reader = open_checkpoint(trunk, "--branch")?;
    let trunk_cfg = checkpoint_config(&reader)?;
    let cfg = Config::parse(&trunk_cfg.to_toml(), overrides).context("--branch: the branch's config")?;
    let counters: Counters = reader.json("counters")?;
    let at = env_step_of(&reader)?;
    check_branch(&trunk_cfg, &cfg, at)?;
    super::budget::check(&cfg)?;
    let rewards = match cfg.replay.sampler.deer_variant() {
        Some(_) => {
            let path = trunk.join("rewards.csv");
            let rows: Vec<RewardRow> = crate::csvio::read_rows(&path, REWARDS_HEADER).with_context(|| {
                "--branch: a DEER branch warms its detector with the trunk's rewards.csv (train.log_rewards = true)"
            })?;
            let learning = |r: &&RewardRow| r.global_step > cfg.train.learning_starts && r.global_step <= at;
            rows.iter().filter(learning).map(|r| r.reward).collect()
        }
        None => Vec::new(),
    };
    let dir = crate::collect::make_run_dir(
        out,
        &cfg,
        &format!("{}__{}__branch", cfg.agent.algo.name(), cfg.replay.sampler.name()),
    )?;
    let lock = crate::lock::DirLock::acquire(&dir, "run directory")?;
    let b = counters.log_bytes;
    for (name, bytes) in [
        ("episodes.csv", b.episodes),
        ("metrics.csv", b.metrics),
        ("eval.csv", b.eval),
        ("rewards.csv", b.rewards),
    ] {
        copy_log(&trunk.join(name), &dir.join(name), bytes)?;
    }
    crate::train::tensorboard::copy_events(trunk, &dir, b.tensorboard)?;
    std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
    std::fs::write(
        dir.join("branch.txt"),
        format!("trunk {}\nstep {at}\n", trunk.display()),
    )?;
    let chosen = device::choose(cfg.train.device)?;
    let refresh = RefreshChoice::choose(&cfg)?;
    record_device(&dir, &chosen, &refresh.reason)?;
    let at_bytes = LogBytes {
        detector: 0,
        rewards: if cfg.train.log_rewards { b.rewards } else { 0 },
        ..b
    };
    let logs = Logs::open(&dir, &cfg, Some(at_bytes))?;
    let mut t = Trainer::build(&cfg, &dir, &chosen, refresh, logs, lock)?;
    t.restore_branch(&reader, &rewards)?;
    t.c.next_checkpoint = match cfg.train.checkpoint_every {
        0 => u64::MAX,
        every => at + every,
    };
    drop(reader);
    eprintln!(
        "branching {} at step {at} into {}",
        trunk.display(),
        dir.display()
    );
    t.run()
}

/// The global env step a checkpoint was written at.
fn env_step_of(r: &checkpoint::Reader) -> Result<u64> {
    let [step] = r.fixed::<u64, 1>("env.global_step")?;
    Ok(step)
}
