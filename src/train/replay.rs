//! A run's replay side as one typed piece: the sampler, and for DEER, its ablations and its
//! mechanism control, DEER's component together with the sampler whose priorities it sets
//! (`replay::sampler::build`). The loop calls each hook once; a baseline never sees DEER's types,
//! and DEER always has priorities to set.

use std::ops::Range;

use anyhow::{Context, Result};

use super::logs::Logs;
use crate::adapt::refresh::RefreshBackend;
use crate::adapt::{Deer, Detection, Variant};
use crate::agent::{Agent, UpdateStats};
use crate::checkpoint::{Reader, Writer};
use crate::config::Config;
use crate::replay::sampler::{self, Built};
use crate::replay::{Batch, DeerSampler, ReplayBuffer, Sampler, TrainBatch};
use crate::rng::Rng;

pub(crate) enum Replay {
    /// Uniform, PER, CER, LA3P: the sampler takes the |TD| feedback itself.
    Plain(Box<dyn Sampler>),
    /// DEER and its variants: the sampler keeps the priorities DEER's component sets.
    Deer {
        sampler: Box<dyn DeerSampler>,
        deer: Box<Deer>,
    },
}

impl Replay {
    /// The config's sampler, with DEER's component for a DEER sampler (`gpu` makes its refresh
    /// backend, asked only then; None: the CPU path).
    /// `dir`: the run directory (the timing control reads its copy of the DEER trace there).
    pub fn new(
        cfg: &Config,
        dir: &std::path::Path,
        gpu: impl FnOnce() -> Result<Option<Box<dyn RefreshBackend>>>,
    ) -> Result<Replay> {
        if cfg.replay.sampler == crate::replay::SamplerKind::DeerShare {
            let trace = super::share::read_trace(dir)?;
            return Ok(Replay::Plain(sampler::share_control(&cfg.replay, trace)?));
        }
        Ok(match sampler::build(&cfg.replay)? {
            Built::Plain(s) => Replay::Plain(s),
            Built::Deer(sampler) => {
                let kind = sampler.kind();
                let variant = Variant::of(kind)
                    .with_context(|| format!("the {} sampler has no DEER variant", kind.name()))?;
                let (c, cap) = (&cfg.replay.deer, cfg.replay.capacity);
                let scheduled: Vec<u64> = cfg.env.changes.iter().map(|c| c.at_step).collect();
                let deer = Deer::with_schedule(c, variant, cfg.seed, cap, gpu()?, &scheduled)?;
                Replay::Deer {
                    sampler,
                    deer: Box::new(deer),
                }
            }
        })
    }

    pub fn sampler(&self) -> &dyn Sampler {
        match self {
            Replay::Plain(s) => s.as_ref(),
            Replay::Deer { sampler, .. } => sampler.as_ref(),
        }
    }

    fn sampler_mut(&mut self) -> &mut dyn Sampler {
        match self {
            Replay::Plain(s) => s.as_mut(),
            Replay::Deer { sampler, .. } => sampler.as_mut(),
        }
    }

    /// DEER's component, for a DEER sampler.
    pub fn deer(&self) -> Option<&Deer> {
        match self {
            Replay::Plain(_) => None,
            Replay::Deer { deer, .. } => Some(deer),
        }
    }

    /// Transitions `ids` were just written.
    pub fn on_insert(&mut self, buffer: &ReplayBuffer, ids: Range<u64>) -> Result<()> {
        self.sampler_mut().on_insert(buffer, ids.clone())?;
        if let Replay::Deer { deer, .. } = self {
            deer.on_insert(buffer, ids);
        }
        Ok(())
    }

    /// A branch's start: the trunk's held transitions registered as new, DEER's detector warmed
    /// with the trunk's reward stream.
    pub fn start_branch(
        &mut self,
        buffer: &ReplayBuffer,
        rewards: &[f64],
        copies: usize,
        global_step: u64,
        agent: &Agent,
    ) -> Result<()> {
        let held = buffer.inserted() - buffer.len() as u64..buffer.inserted();
        self.on_insert(buffer, held)?;
        if let Replay::Deer { deer, .. } = self {
            deer.warm(rewards, copies, global_step, agent.critic());
        }
        Ok(())
    }

    /// One vector step's mean reward over its copies (DEER's detector; None for the baselines).
    pub fn on_reward(&mut self, mean: f64, copies: usize, step: u64, agent: &Agent) -> Option<Detection> {
        match self {
            Replay::Plain(_) => None,
            Replay::Deer { deer, .. } => deer.on_reward(mean, copies, step, agent),
        }
    }

    /// This update's batches.
    pub fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        progress: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        self.sampler_mut().sample(buffer, batch, progress, rng)
    }

    /// After a gradient step: the prioritised batches' |TD| back to the sampler, or DEER's
    /// priorities from |TD| and DoE into its tree.
    pub fn after_update(
        &mut self,
        batches: &[TrainBatch],
        data: &[Batch],
        stats: &UpdateStats,
        buffer: &ReplayBuffer,
    ) -> Result<()> {
        match self {
            Replay::Plain(s) => {
                for (_, b, td) in sampler::with_feedback(batches, &stats.abs_td) {
                    s.update(buffer, &b.sample.ids, td)?;
                }
                Ok(())
            }
            Replay::Deer { sampler, deer } => {
                deer.after_update(batches, data, stats, buffer, sampler.as_mut())
            }
        }
    }

    /// DEER's hook at the end of a vector step once learning has started (scoring, a
    /// declaration's snapshot and refresh, the periodic refresh), and a priority log when due,
    /// written through the run's logs.
    pub fn after_step(
        &mut self,
        step: u64,
        agent: &Agent,
        gamma: f64,
        buffer: &ReplayBuffer,
        logs: &Logs,
    ) -> Result<()> {
        let Replay::Deer { sampler, deer } = self else {
            return Ok(());
        };
        if let Some(log) = deer.after_step(step, agent, gamma, buffer, sampler.as_mut())? {
            logs.priority_log(log.step, deer.priority_rows(&log, buffer, sampler.as_ref()))?;
        }
        Ok(())
    }

    /// Where a batch's draw counts as post-change for the importance-weight log: DEER's newest
    /// change point (`Some(None)` before one), or None for a baseline (which goes by the physics).
    pub fn boundary(&self) -> Option<Option<u64>> {
        self.deer().map(|d| d.boundary())
    }

    /// The leaves' spread max / min for a sampler that keeps priorities (PER and DEER's; None for
    /// the others, or while a leaf is 0).
    pub fn leaf_ratio(&self) -> Option<f64> {
        let t = self.sampler().priorities_ref()?.tree();
        (t.min() > 0.0).then(|| t.max() / t.min())
    }

    /// Store the sampler's and DEER's state (checkpoints).
    pub fn save(&self, w: &mut Writer) -> Result<()> {
        self.sampler().save(w, "sampler");
        if let Replay::Deer { deer, .. } = self {
            deer.save(w)?;
        }
        Ok(())
    }

    /// Restore what `save` stored; `agent` gives the critic's shape and device.
    pub fn load(&mut self, r: &Reader, agent: &Agent) -> Result<()> {
        self.sampler_mut().load(r, "sampler")?;
        if let Replay::Deer { deer, .. } = self {
            deer.load(r, &agent.critic())?;
        }
        Ok(())
    }
}
