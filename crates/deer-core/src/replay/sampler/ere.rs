//! ERE, Emphasizing Recent Experience (Wang and Ross 2019, "Boosting Soft Actor-Critic:
//! Emphasizing Recent Experience without Forgetting the Past", arXiv:1906.04009): in the k-th of the
//! K updates that follow an episode, draw uniformly from the newest c_k = max(N eta^(k 1000 / K),
//! c_min) transitions, N the buffer's capacity. Unit weights, no priorities, no detector.
//!
//! **k and K here.** ERE makes its K updates after each episode of length K. Here an update follows
//! every env step, so the update at env step t is the k-th of a cycle of K = `horizon` steps, k =
//! ((t - 1) mod K) + 1 (t the global step of the newest held transition: the step this update
//! follows). With one env copy, one update per step and episodes that run to the task's limit K
//! (HalfCheetah's always do: 1000 steps from step 1), k is the update's index within the running
//! episode, so the window shrinks over each episode from about N eta to N eta^1000 as in ERE. A task
//! whose episodes end early (Hopper) keeps the same cycle of K steps rather than restarting at each
//! episode. The schedule depends on t alone, so a resumed run draws as an uninterrupted one. ERE's
//! paper also anneals eta towards 1 over training; this reading keeps eta fixed, as the code of
//! Korniak et al. (2026) does.

use std::ops::Range;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::{Sample, Sampler, SamplerKind, Section, TrainBatch, check_batch};
use crate::replay::storage::ReplayBuffer;
use crate::rng::Rng;

/// `[replay.ere]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EreConfig {
    /// The decay of the window over an episode's updates (ERE: 0.996).
    pub eta: f64,
    /// The smallest window (ERE: 5000).
    pub c_min: usize,
    /// K: the updates of one cycle of the schedule, in env steps (the task's episode limit at one
    /// update per step: 1000 for the MuJoCo tasks).
    pub horizon: u64,
}

impl Default for EreConfig {
    fn default() -> Self {
        EreConfig {
            eta: 0.996,
            c_min: 5000,
            horizon: 1000,
        }
    }
}

impl Section for EreConfig {
    const NAME: &'static str = "ere";
    const DOCS: &'static [(&'static str, &'static str)] = &[
        (
            "replay.ere.eta",
            "ERE: the window's decay over a cycle of updates (ERE: 0.996)",
        ),
        ("replay.ere.c_min", "ERE: the smallest window c_min (ERE: 5000)"),
        (
            "replay.ere.horizon",
            "ERE: K, the env steps of one cycle (the task's episode limit: 1000)",
        ),
    ];
    const TOKEN: Option<(char, &'static str)> = Some(('e', "eta"));

    fn validate(&self, _: SamplerKind) -> Result<()> {
        if !(self.eta > 0.0 && self.eta <= 1.0) {
            bail!("replay.ere.eta = {} must be in (0, 1] (ERE: 0.996)", self.eta);
        }
        if self.c_min == 0 {
            bail!("replay.ere.c_min must be at least 1 (ERE: 5000)");
        }
        if self.horizon == 0 {
            bail!(
                "replay.ere.horizon must be at least 1 (the task's episode limit, 1000 for the MuJoCo tasks)"
            );
        }
        Ok(())
    }
}

/// ERE's window for the k-th of K updates: c_k = max(N eta^(k 1000 / K), c_min), N the capacity.
pub fn ere_window(k: u64, horizon: u64, capacity: usize, eta: f64, c_min: usize) -> usize {
    let c = capacity as f64 * eta.powf(k as f64 * 1000.0 / horizon as f64);
    (c as usize).max(c_min)
}

/// k for the update at env step t: ((t - 1) mod K) + 1, in [1, K].
pub fn ere_k(t: u64, horizon: u64) -> u64 {
    t.saturating_sub(1) % horizon + 1
}

pub(super) struct Ere {
    cfg: EreConfig,
    capacity: usize,
}

impl Ere {
    pub(super) fn new(cfg: &EreConfig, capacity: usize) -> Result<Ere> {
        cfg.validate(SamplerKind::Ere)?;
        Ok(Ere {
            cfg: cfg.clone(),
            capacity,
        })
    }

    /// The window of the update that follows the newest held transition (at most what is held).
    pub fn window(&self, buffer: &ReplayBuffer) -> usize {
        let newest = buffer.step[buffer.slot_of(buffer.inserted() - 1)];
        let k = ere_k(newest, self.cfg.horizon);
        let c = ere_window(k, self.cfg.horizon, self.capacity, self.cfg.eta, self.cfg.c_min);
        c.min(buffer.len())
    }
}

impl Sampler for Ere {
    fn kind(&self) -> SamplerKind {
        SamplerKind::Ere
    }
    fn on_insert(&mut self, _: &ReplayBuffer, _: Range<u64>) -> Result<()> {
        Ok(())
    }
    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        _: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let c = self.window(buffer) as u64;
        let end = buffer.inserted();
        let ids: Vec<u64> = (0..batch).map(|_| end - 1 - rng.below(c)).collect();
        let slots = ids.iter().map(|&id| buffer.slot_of(id)).collect();
        let s = Sample {
            slots,
            ids,
            weights: vec![1.0; batch],
        };
        Ok(TrainBatch::one(s, false))
    }
    /// Stateless (the window follows from the buffer): the layout every sampler's section has.
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        w.array(&format!("{prefix}.seen_at_last_sample"), &[0u64]);
    }
    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        let [_] = r.fixed::<u64, 1>(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }
}
