//! The training loop, CleanRL's shape: collect from the vector env, store, sample, update, set
//! priorities, log, evaluate, checkpoint. The replay side (the sampler, and DEER's component with it
//! for DEER samplers) is one piece, `train::replay::Replay`, called through a few hooks.
//! Checkpoints every `train.checkpoint_every` steps, on a stop signal and at the end; a resumed run
//! continues from its checkpoint exactly where it stopped. How a run begins (fresh, resumed,
//! branched) is `train::start`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use super::log::Progress;
use super::logs::{Log, Logs};
use super::replay::Replay;
use super::state::{Counters, Header, LastStats, RngStates, next_due};
use super::summary::{PhysicsSwitch, Summary, TimeSplit};
use crate::adapt::Detection;
use crate::agent::{ActionScale, Agent, UpdateStats, device};
use crate::checkpoint;
use crate::config::Config;
use crate::env::{Env, PhysicsSchedule, StepBatch, VecEnv, random_actions};
use crate::gpu::{GpuContext, GpuRefresh, GpuRefreshOptions};
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::{Rng, streams};
use crate::run_dir::{BEST_POLICY, CHECKPOINT, POLICY};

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

/// What the loop carries between vector steps in one segment.
struct Loop {
    progress: Progress,
    timers: Timers,
    sb: StepBatch,
    data: Vec<Batch>,
    seg: Segment,
}

use super::rows::{DetectorRow, EpisodeRow, EvalRow, MetricsRow, RewardRow};

/// The size of `train.eval_video`'s frames.
pub const EVAL_VIDEO_SIZE: usize = 240;

/// Mean deterministic return over `episodes` episodes of a fresh copy (same physics schedule phase
/// as now, its own seed stream); with a renderer, the first episode as an animated GIF too.
fn evaluate(
    cfg: &Config,
    agent: &mut Agent,
    schedule: &PhysicsSchedule,
    phase: usize,
    episodes: usize,
    seed: u64,
    mut renderer: Option<&mut crate::env::render::Renderer>,
) -> Result<(f64, Option<Vec<u8>>)> {
    let mut env = Env::new(cfg.env.task)?;
    env.set_physics(schedule.scale(phase));
    let mut gif = match renderer {
        Some(_) => Some(crate::video::GifBytes::new(
            EVAL_VIDEO_SIZE,
            EVAL_VIDEO_SIZE,
            env.real_time_fps(),
        )?),
        None => None,
    };
    // deterministic actions draw no noise: this stream is never read
    let mut no_noise = Rng::new(seed, streams::EVAL);
    let act = |obs: &[f32]| Ok(agent.act(obs, 1, false, &mut no_noise));
    // the return summed step by step over all episodes, in the order of the steps
    let mut total = 0.0;
    crate::eval::run_episodes(act, &mut env, seed, episodes, u32::MAX, |env, at| {
        total += at.reward;
        if let (0, Some(r), Some(g)) = (at.episode, renderer.as_deref_mut(), gif.as_mut()) {
            g.push(&r.frame(env)?)?;
        }
        Ok(())
    })?;
    let gif = gif.map(|g| g.finish()).transpose()?;
    Ok((total / episodes as f64, gif))
}

/// Everything a run holds; a checkpoint stores all of it but the logs' open files.
pub(crate) struct Trainer {
    cfg: Config,
    dir: PathBuf,
    device_kind: String,
    schedule: PhysicsSchedule,
    vec: VecEnv,
    probe: Env,
    agent: Agent,
    buffer: ReplayBuffer,
    /// The sampler, and DEER's component with it for DEER samplers.
    replay: Replay,
    act_rng: Rng,
    sample_rng: Rng,
    update_rng: Rng,
    pub(crate) c: Counters,
    logs: Logs,
    /// The run directory's id, recorded in every checkpoint (None: a directory from before ids).
    run_id: String,
    /// `train.eval_video`: the offscreen renderer of the evaluations.
    renderer: Option<crate::env::render::Renderer>,
    /// Wall seconds and the time split of the run's earlier segments (before a resume).
    elapsed_before: f64,
    earlier: TimeSplit,
    /// The run directory's writer lock, held while the trainer lives.
    _lock: crate::lock::DirLock,
}

impl Trainer {
    /// Build a fresh run's state (the logs are the caller's: created or resumed).
    pub(crate) fn build(
        cfg: &Config,
        dir: &Path,
        chosen: &device::Chosen,
        refresh: Option<GpuContext>,
        logs: Logs,
        lock: crate::lock::DirLock,
        run_id: String,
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
        let replay = Replay::new(cfg, dir, || {
            let Some(ctx) = refresh else { return Ok(None) };
            let nets = agent.refresh_nets(None, cfg.agent.gamma);
            let (od, ad, opts) = (spec.obs_dim, spec.act_dim, GpuRefreshOptions::default());
            let g = GpuRefresh::new(ctx, &nets, od, ad, cfg.replay.capacity, opts)?;
            Ok(Some(Box::new(g) as Box<dyn crate::adapt::refresh::RefreshBackend>))
        })?;
        Ok(Trainer {
            cfg: cfg.clone(),
            dir: dir.to_path_buf(),
            device_kind: chosen.kind.to_string(),
            schedule,
            vec,
            probe,
            agent,
            buffer,
            replay,
            act_rng: Rng::new(cfg.seed, streams::ACT),
            sample_rng: Rng::new(cfg.seed, streams::SAMPLE),
            update_rng: Rng::new(cfg.seed, streams::UPDATE),
            c: Counters::new(&cfg.train),
            logs,
            run_id,
            renderer: match cfg.train.eval_video {
                true => Some(
                    crate::env::render::Renderer::new(cfg.env.task, EVAL_VIDEO_SIZE, EVAL_VIDEO_SIZE, false)
                        .context("train.eval_video")?,
                ),
                false => None,
            },
            elapsed_before: 0.0,
            earlier: TimeSplit::default(),
            _lock: lock,
        })
    }

    /// The global env step now.
    pub(crate) fn global_step(&self) -> u64 {
        self.vec.global_step()
    }

    /// Write the checkpoint atomically (logs flushed first, their lengths and checksums recorded).
    fn checkpoint(&mut self, elapsed_s: f64, split: TimeSplit) -> Result<u64> {
        self.logs.flush()?;
        let (log_bytes, log_crcs) = self.logs.marks();
        let header = Header {
            counters: self.c.clone(),
            elapsed_s,
            earlier: split,
            log_bytes,
            log_crcs: Some(log_crcs),
            rngs: RngStates {
                act: self.act_rng.state(),
                sample: self.sample_rng.state(),
                update: self.update_rng.state(),
            },
            run_id: self.run_id.clone(),
        };
        let mut w = checkpoint::Writer::new();
        w.bytes(crate::run_dir::CONFIG, self.cfg.to_toml().into_bytes()); // the config, as config.toml
        w.json("counters", &header)?;
        self.vec.save(&mut w, "env");
        self.buffer.save(&mut w, "buffer");
        self.agent.save(&mut w)?;
        self.replay.save(&mut w)?;
        let bytes = w.save(&self.dir.join(CHECKPOINT))?;
        self.agent
            .export_policy(self.cfg.env.task, &self.dir.join(POLICY))?;
        Ok(bytes)
    }

    /// Restore everything from the run directory's checkpoint (`start` has checked it is the
    /// run's own and opened the logs at the lengths it records).
    pub(crate) fn restore(&mut self, r: &checkpoint::Reader, h: Header) -> Result<()> {
        self.restore_learning(r, h)?;
        self.replay.load(r, &self.agent)
    }

    /// Restore what a branch shares with its trunk: counters, env copies, buffer, networks and
    /// optimizers, random streams. The sampler starts as it defines for data already held (PER and
    /// LA3P: every transition at the initial maximum priority; DEER: a full refresh at the first
    /// learning step), and DEER's detector is warmed with the trunk's reward stream.
    pub(crate) fn restore_branch(
        &mut self,
        r: &checkpoint::Reader,
        h: Header,
        rewards: &[f64],
    ) -> Result<()> {
        self.restore_learning(r, h)?;
        let (n, step) = (self.vec.num_envs(), self.vec.global_step());
        self.replay
            .start_branch(&self.buffer, rewards, n, step, &self.agent)
    }

    /// The counters (and the wall time of the earlier segments), env copies, buffer, networks and
    /// random streams.
    fn restore_learning(&mut self, r: &checkpoint::Reader, h: Header) -> Result<()> {
        // the counters were checked before the run directory changed (train::start)
        self.c = h.counters;
        let past = self.c.ratio_bound.map_or(0.0, f64::from_bits);
        self.c.ratio_bound = Some(past.max(self.cfg.train.replay_ratio).to_bits());
        (self.earlier, self.elapsed_before) = (h.earlier, h.elapsed_s);
        self.vec.load(r, "env")?;
        self.buffer.load(r, "buffer")?;
        self.agent.load(r)?;
        let g = &h.rngs;
        (self.act_rng, self.sample_rng, self.update_rng) = (
            Rng::from_state(g.act),
            Rng::from_state(g.sample),
            Rng::from_state(g.update),
        );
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
        let ids = self.buffer.push_batch(
            &obs,
            &actions,
            &sb.reward,
            &sb.next_obs,
            &sb.terminated,
            &sb.phase,
            step,
        )?;
        self.replay.on_insert(&self.buffer, ids)?;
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
        if self.cfg.train.log_rewards {
            let row = RewardRow {
                global_step: step,
                reward: mean_reward,
            };
            self.logs.put(Log::Rewards, &row, step)?;
        }
        if self.learning(step)
            && let Some(det) = self.replay.on_reward(mean_reward, n, step, &self.agent)
        {
            self.log_detection(step, &det, progress)?;
        }
        for e in &sb.episodes {
            let row = EpisodeRow {
                global_step: step,
                env_id: e.env_id,
                ret: e.ret,
                length: e.len as u64,
                phase: e.phase,
            };
            self.logs.put(Log::Episodes, &row, step)?;
            self.c.recent.push_back(e.ret);
            if self.c.recent.len() > 20 {
                self.c.recent.pop_front();
            }
            self.c.episodes += 1;
        }
        Ok(())
    }

    fn log_detection(&mut self, step: u64, det: &Detection, progress: &mut Progress) -> Result<()> {
        let row = DetectorRow {
            global_step: step,
            stream_t: det.point.t,
            score: det.point.score,
            weight: det.weight,
            detected: det.change_step.is_some() as u8,
            change_step: det.change_step,
        };
        self.logs.put(Log::Detector, &row, step)?;
        if let Some(c) = det.change_step {
            progress.note(&format!("change point at step {c} (declared at {step})"));
        }
        Ok(())
    }

    /// The gradient steps vector step `step` owes: the replay ratio per env step, once learning has
    /// started (fractional ratios accumulate in `owed`).
    fn owed_per_step(&self, step: u64) -> f64 {
        match self.learning(step) {
            true => self.cfg.train.replay_ratio * self.vec.num_envs() as f64,
            false => 0.0,
        }
    }

    /// The gradient steps owed at vector step `step`, each sample -> update -> priorities. A stop
    /// request is heard between two of them: the rest stays owed (in the checkpoint), and a resume
    /// pays it before its first env step, as the uninterrupted run did. Returns false when stopped.
    fn pay(&mut self, step: u64, data: &mut Vec<Batch>, timers: &mut Timers) -> Result<bool> {
        while self.c.owed >= 1.0 {
            if crate::signals::stop_requested() {
                return Ok(false);
            }
            self.c.owed -= 1.0;
            self.update_once(step, data, timers)?;
        }
        Ok(true)
    }

    /// One gradient step at vector step `step`: sample, update, set the priorities it found.
    fn update_once(&mut self, step: u64, data: &mut Vec<Batch>, timers: &mut Timers) -> Result<()> {
        let progress = step as f64 / self.cfg.total_steps as f64;
        let ts = Instant::now();
        let batches = self.replay.sample(
            &self.buffer,
            self.cfg.agent.batch_size,
            progress,
            &mut self.sample_rng,
        )?;
        self.note_is_weights(&batches);
        self.note_share(&batches)?;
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
        self.replay.after_update(&batches, data, &stats, &self.buffer)?;
        timers.sample += ts.elapsed();
        self.c.grad_steps += 1;
        self.keep_stats(&stats);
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
        let boundary = self.replay.boundary();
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

    /// DEER and its timing control, once a scheduled change is in force: the critic batch's
    /// post-change share (`share.csv`), the mass of DEER's tree after the true change step or the
    /// control's realised share.
    fn note_share(&mut self, batches: &[crate::replay::TrainBatch]) -> Result<()> {
        let newest = self.buffer.step[self.buffer.slot_of(self.buffer.inserted() - 1)];
        let (Some(b), Some(batch)) = (
            super::share::boundary(&self.cfg.env.changes, newest).filter(|_| self.logs.share.is_some()),
            batches.iter().find(|b| b.update_priorities),
        ) else {
            return Ok(());
        };
        let mass = (self.replay.sampler().priorities_ref())
            .map(|p| crate::replay::sampler::Parts::of(&self.buffer, p.tree(), Some(b)).q);
        let row = super::share::row(&self.buffer, batch, b, mass);
        self.logs.put(Log::Share, &row, newest)
    }

    /// The latest update's figures (the actor and the temperature train every policy_frequency
    /// updates: their latest losses are kept).
    fn keep_stats(&mut self, s: &UpdateStats) {
        self.c.last = Some(LastStats::of(s, self.c.last.as_ref()));
    }

    /// metrics.csv and its TensorBoard scalars (`MetricsRow`'s tags), every `train.log_every` steps.
    fn log_metrics(&mut self, step: u64, sps: f64, gps: f64) -> Result<()> {
        if step < self.c.next_log {
            return Ok(());
        }
        self.c.next_log = next_due(self.c.next_log, step, self.cfg.train.log_every);
        let row = self.metrics_row(step, sps, gps);
        self.logs.put(Log::Metrics, &row, step)?;
        self.logs.tb.flush()?;
        self.logs.episodes.flush()?;
        self.logs.metrics.flush()
    }

    /// The metrics row now: the latest losses, the throughput, and for PER and DEER the importance
    /// weights since the last row and the leaves' spread.
    fn metrics_row(&mut self, step: u64, sps: f64, gps: f64) -> MetricsRow {
        let sac = self.cfg.agent.algo == crate::agent::Algo::Sac;
        let is = self.c.is_weights.take();
        let leaf_ratio = self.replay.leaf_ratio();
        let last = self.c.last.as_ref();
        MetricsRow {
            global_step: step,
            qf1_loss: last.map(|s| s.qf1_loss),
            qf2_loss: last.map(|s| s.qf2_loss),
            qf_loss: last.map(LastStats::qf_loss),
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
        }
    }

    /// eval.csv: deterministic episodes under the newest physics, every `train.eval_every` steps.
    fn maybe_evaluate(&mut self, step: u64) -> Result<()> {
        let t = &self.cfg.train;
        if t.eval_every == 0 || step < self.c.next_eval {
            return Ok(());
        }
        self.c.next_eval = next_due(self.c.next_eval, step, t.eval_every);
        let phase = self.vec.max_phase() as usize;
        let (episodes, seed) = (t.eval_episodes, self.cfg.seed ^ step);
        let renderer = self.renderer.as_mut();
        let (r, gif) = evaluate(
            &self.cfg,
            &mut self.agent,
            &self.schedule,
            phase,
            episodes,
            seed,
            renderer,
        )?;
        if let Some(g) = gif {
            // CleanRL's W&B key for its videos
            let n = EVAL_VIDEO_SIZE;
            self.logs.tb.image("videos", n, n, &g, step)?;
        }
        let row = EvalRow {
            global_step: step,
            mean_return: r,
            episodes,
            phase,
        };
        self.logs.put(Log::Eval, &row, step)?;
        self.logs.evals.flush()?;
        if self.c.best_eval.is_none_or(|b| r > f64::from_bits(b)) {
            // as Stable-Baselines3's EvalCallback keeps best_model
            self.c.best_eval = Some(r.to_bits());
            self.agent
                .export_policy(self.cfg.env.task, &self.dir.join(BEST_POLICY))?;
        }
        Ok(())
    }

    /// The time split of the whole run so far (earlier segments plus this one).
    fn split(&self, timers: &Timers) -> TimeSplit {
        let e = &self.earlier;
        let d = self.replay.deer().map(|d| d.times).unwrap_or_default();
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
    pub(crate) fn run(&mut self) -> Result<Outcome> {
        self.warn_if_no_learning();
        let total = self.cfg.total_steps;
        let mut l = Loop {
            progress: Progress::new(total, self.vec.global_step()),
            timers: Timers::default(),
            sb: StepBatch::default(),
            data: Vec::new(),
            seg: Segment::start(self.vec.global_step(), self.c.grad_steps),
        };
        // a run stopped inside an update phase ends that vector step first, as it would have
        let mut stopped = self.c.owed >= 1.0 && !self.end_step(self.vec.global_step(), &mut l)?;
        while !stopped && self.vec.global_step() < total {
            let step = self.collect(&mut l.sb, &mut l.timers)?;
            self.record(step, &l.sb, &mut l.progress)?;
            self.c.owed += self.owed_per_step(step);
            stopped = !self.end_step(step, &mut l)?;
        }
        l.progress.finish();
        self.finish(&l.seg, &l.timers, stopped)
    }

    /// The rest of vector step `step` once its transitions are stored: the gradient steps it owes,
    /// DEER's hook, the logs, an evaluation, a checkpoint. Returns false on a stop request (heard
    /// between gradient steps, and after the step).
    fn end_step(&mut self, step: u64, l: &mut Loop) -> Result<bool> {
        if !self.pay(step, &mut l.data, &mut l.timers)? {
            return Ok(false);
        }
        self.deer_after_step(step)?;
        let (sps, gps) = l.seg.rates(step, self.c.grad_steps);
        self.log_metrics(step, sps, gps)?;
        self.maybe_evaluate(step)?;
        l.progress
            .update(step, sps, self.mean_return(), self.vec.max_phase());
        self.maybe_checkpoint(step, &l.seg, &l.timers)?;
        Ok(!crate::signals::stop_requested())
    }

    fn warn_if_no_learning(&self) {
        let (total, n) = (self.cfg.total_steps, self.cfg.env.num_envs as u64);
        if !total.is_multiple_of(n) {
            tracing::warn!(
                "total_steps = {total} is not a multiple of env.num_envs = {n}: the copies step together, \
                 so the run ends at step {}",
                total.div_ceil(n) * n
            );
        }
        self.warn_if_the_detector_cannot_act();
        if self.cfg.train.learning_starts >= self.cfg.total_steps {
            tracing::warn!(
                "train.learning_starts = {} >= total_steps = {}: no gradient step will be taken",
                self.cfg.train.learning_starts,
                self.cfg.total_steps
            );
        }
    }

    /// A DEER run too short for its settings: a detector that never holds the two windows its
    /// first score needs (one reward per vector step after learning starts), priority logs past the
    /// run's end.
    fn warn_if_the_detector_cannot_act(&self) {
        if !self.cfg.replay.sampler.is_deer() {
            return;
        }
        let (total, n) = (self.cfg.total_steps, self.cfg.env.num_envs as u64);
        let stream = total.saturating_sub(self.cfg.train.learning_starts) / n;
        let window = self.cfg.replay.deer.detector.window as u64;
        if stream < 2 * window {
            tracing::warn!(
                "replay.deer.detector.window = {window}: the detector's first score needs two windows ({} \
                 rewards, one per vector step after learning starts), but this run gives it {stream}: it \
                 will never declare a change",
                2 * window
            );
        }
        for s in self
            .cfg
            .replay
            .deer
            .priority_log_steps
            .iter()
            .filter(|&&s| s > total)
        {
            tracing::warn!(
                "replay.deer.priority_log_steps: step {s} is past total_steps = {total}: it will not be written"
            );
        }
    }

    /// DEER's hook after a vector step (the detector's scoring, a declaration's snapshot and
    /// refresh, the periodic refresh, priority logs), once learning has started.
    fn deer_after_step(&mut self, step: u64) -> Result<()> {
        if !self.learning(step) {
            return Ok(());
        }
        let gamma = self.cfg.agent.gamma;
        self.replay
            .after_step(step, &self.agent, gamma, &self.buffer, &self.logs)
    }

    /// A checkpoint every `train.checkpoint_every` env steps (the next one at the first multiple
    /// past this step).
    fn maybe_checkpoint(&mut self, step: u64, seg: &Segment, timers: &Timers) -> Result<()> {
        if step < self.c.next_checkpoint {
            return Ok(());
        }
        self.c.next_checkpoint = next_due(self.c.next_checkpoint, step, self.cfg.train.checkpoint_every);
        self.checkpoint(self.elapsed_before + seg.secs(), self.split(timers))?;
        Ok(())
    }

    /// The final checkpoint and the run's summary.json.
    fn finish(&mut self, seg: &Segment, timers: &Timers, interrupted: bool) -> Result<Outcome> {
        let secs = self.elapsed_before + seg.secs();
        let split = self.split(timers);
        let bytes = self.checkpoint(secs, split)?;
        let step = self.vec.global_step();
        if interrupted {
            crate::train::log::progress_line(&format!(
                "interrupted at step {step}: checkpoint written; continue with `deer train --resume {}`",
                self.dir.display()
            ));
        }
        let (sps, gps) = seg.rates(step, self.c.grad_steps);
        let d = self.replay.deer();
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
            seed: Some(self.cfg.seed),
            settings: Some(self.cfg.result_settings()),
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
