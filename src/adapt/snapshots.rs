//! Critic snapshots: Q_{i-1} of Eq. 10 is "the Q-function at time step T_{i-1}", the change point,
//! which the detector declares m rewards later (at stream index t, for the change at t - m). A short
//! ring of critic copies taken on the detector's scoring cadence keeps the critic as it was at the
//! change point, so the snapshot is that copy and not the critic of the declaration.

use std::collections::VecDeque;

use anyhow::{Result, bail};

use crate::agent::nets::TwinCritic;
use crate::agent::params::{load_module, save_module};
use crate::checkpoint::{Reader, Writer};

/// Critic copies keyed by the stream index (rewards seen) at which each was taken.
#[derive(Clone, Debug, Default)]
pub struct CriticRing {
    copies: VecDeque<(u64, TwinCritic)>,
    /// How many copies to keep.
    keep: usize,
}

impl CriticRing {
    /// A ring that keeps enough copies, taken every `every` rewards, to reach `back` rewards into
    /// the past (the window m), plus one either side.
    pub fn new(back: usize, every: usize) -> CriticRing {
        CriticRing {
            copies: VecDeque::new(),
            keep: back.div_ceil(every.max(1)) + 2,
        }
    }

    /// Record the critic as it is at stream index `t`.
    pub(crate) fn record(&mut self, t: u64, critic: TwinCritic) {
        self.copies.push_back((t, critic));
        while self.copies.len() > self.keep {
            self.copies.pop_front();
        }
    }

    /// The newest copy taken at or before stream index `t` (the oldest held if all are newer),
    /// with the index it was taken at.
    pub(crate) fn at_or_before(&self, t: u64) -> Option<(u64, &TwinCritic)> {
        let newest_before = self.copies.iter().rev().find(|(k, _)| *k <= t);
        newest_before.or(self.copies.front()).map(|(k, c)| (*k, c))
    }

    pub fn len(&self) -> usize {
        self.copies.len()
    }
    pub fn is_empty(&self) -> bool {
        self.copies.is_empty()
    }

    /// Store every copy under `prefix` (checkpoints).
    pub fn save(&self, w: &mut Writer, prefix: &str) {
        let steps: Vec<u64> = self.copies.iter().map(|(t, _)| *t).collect();
        w.array(&format!("{prefix}.steps"), &steps);
        for (i, (_, c)) in self.copies.iter().enumerate() {
            save_module(c, w, &format!("{prefix}.{i}"));
        }
    }

    /// Restore what `save` stored; `like` gives the critic's shape and device.
    pub fn load(&mut self, r: &Reader, prefix: &str, like: &TwinCritic) -> Result<()> {
        let steps: Vec<u64> = r.array(&format!("{prefix}.steps"))?;
        if steps.len() > self.keep || steps.windows(2).any(|w| w[0] >= w[1]) {
            bail!(
                "checkpoint section {prefix}.steps: {} critic copies (at most {} kept), in increasing order",
                steps.len(),
                self.keep
            );
        }
        self.copies.clear();
        for (i, t) in steps.into_iter().enumerate() {
            let c = load_module(like.clone(), r, &format!("{prefix}.{i}"))?;
            self.copies.push_back((t, c));
        }
        Ok(())
    }
}
