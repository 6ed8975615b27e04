//! DEER's mechanism control (`deer-flat`, this project's, for the evidence study): DEER's detector,
//! boundary, snapshot and priorities, and at every draw the same probability mass on the
//! transitions inserted after the newest change point, and on those before it, as DEER's tree gives
//! each part, but uniform inside each part; importance weights from its own probabilities at the
//! same beta. DEER minus this control is what the ranking inside each part (DoE and the hybrid
//! rule of Eqs. 15-16) adds beyond the share of new data in each batch.

use std::ops::Range;

use anyhow::Result;

use super::per::{Per, beta, is_weights};
use super::{Priorities, Sample, Sampler, SamplerKind, TrainBatch, check_batch};
use crate::replay::config::ReplayConfig;
use crate::replay::storage::ReplayBuffer;
use crate::replay::sum_tree::SumTree;
use crate::rng::Rng;

pub(super) struct Flat {
    /// DEER's tree, with the priorities DEER sets (the part masses are read from it).
    per: Per,
    /// The newest change point DEER declared (None before the first), set by DEER at the end of
    /// each vector step, when its tree stands for it.
    boundary: Option<u64>,
}

/// The held transitions split at a boundary: ids `pre` (inserted at or before it) and `post`, and
/// the share `q` of the tree's mass on `post`.
#[derive(Clone, Debug, PartialEq)]
pub struct Parts {
    pub pre: Range<u64>,
    pub post: Range<u64>,
    pub q: f64,
}

impl Parts {
    /// The parts of `buffer` at `boundary` under `tree`'s leaves (no boundary: everything is `pre`).
    pub fn of(buffer: &ReplayBuffer, tree: &SumTree, boundary: Option<u64>) -> Parts {
        let (oldest, end) = (buffer.inserted() - buffer.len() as u64, buffer.inserted());
        let first = match boundary {
            None => end,
            Some(b) => first_after(buffer, oldest..end, b),
        };
        let (pre, post) = (oldest..first, first..end);
        let q = match (pre.is_empty(), post.is_empty()) {
            (_, true) => 0.0,
            (true, false) => 1.0,
            (false, false) => {
                let m = ids_mass(buffer, tree, &post);
                (m / tree.total()).clamp(0.0, 1.0)
            }
        };
        Parts { pre, post, q }
    }

    /// A draw's probability when it falls in `post` (or else in `pre`): the part's share over its
    /// size.
    fn probability(&self, post: bool) -> f64 {
        match post {
            true => self.q / self.post.end.saturating_sub(self.post.start) as f64,
            false => (1.0 - self.q) / self.pre.end.saturating_sub(self.pre.start) as f64,
        }
    }

    /// The smallest probability of a held transition (Eq. 18's buffer-wide normaliser).
    fn min_probability(&self) -> f64 {
        [
            (!self.post.is_empty()).then(|| self.probability(true)),
            (!self.pre.is_empty()).then(|| self.probability(false)),
        ]
        .into_iter()
        .flatten()
        .fold(f64::INFINITY, f64::min)
    }
}

/// The first id in `ids` inserted after step `boundary` (`ids.end` if none): insertion steps grow
/// with the id, so a binary search.
pub(super) fn first_after(buffer: &ReplayBuffer, ids: Range<u64>, boundary: u64) -> u64 {
    let (mut lo, mut hi) = (ids.start, ids.end);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        match buffer.step[buffer.slot_of(mid)] > boundary {
            true => hi = mid,
            false => lo = mid + 1,
        }
    }
    lo
}

/// The tree's mass on the held ids `ids` (consecutive slots, wrapping at the ring's end).
fn ids_mass(buffer: &ReplayBuffer, tree: &SumTree, ids: &Range<u64>) -> f64 {
    let (cap, start) = (buffer.capacity(), buffer.slot_of(ids.start));
    let n = (ids.end - ids.start) as usize;
    match start + n <= cap {
        true => tree.prefix(start + n) - tree.prefix(start),
        false => (tree.prefix(cap) - tree.prefix(start)) + tree.prefix(start + n - cap),
    }
}

impl Flat {
    pub(super) fn new(cfg: &ReplayConfig) -> Result<Flat> {
        Ok(Flat {
            per: Per::new(cfg, SamplerKind::DeerFlat)?,
            boundary: None,
        })
    }
}

impl Sampler for Flat {
    fn kind(&self) -> SamplerKind {
        SamplerKind::DeerFlat
    }

    fn on_insert(&mut self, buffer: &ReplayBuffer, ids: Range<u64>) -> Result<()> {
        self.per.on_insert(buffer, ids)
    }

    /// Stratified over the two parts (draw j at (j + u) / n falls in `post` when below its share q,
    /// as DEER's stratified draws over its tree), then uniform inside the part.
    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        progress: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let parts = Parts::of(buffer, self.per.tree(), self.boundary);
        let mut ids = Vec::with_capacity(batch);
        let mut probs = Vec::with_capacity(batch);
        for j in 0..batch {
            let post = (j as f64 + rng.uniform()) / (batch as f64) < parts.q;
            let part = if post { &parts.post } else { &parts.pre };
            ids.push(part.start + rng.below(part.end - part.start));
            probs.push(parts.probability(post));
        }
        let slots: Vec<usize> = ids.iter().map(|&id| buffer.slot_of(id)).collect();
        let cfg = self.per.config();
        let weights = is_weights(
            &probs,
            parts.min_probability(),
            beta(cfg, progress),
            cfg.is_normalisation,
        );
        Ok(TrainBatch::one(Sample { slots, ids, weights }, true))
    }

    fn update(&mut self, buffer: &ReplayBuffer, ids: &[u64], abs_td: &[f32]) -> Result<usize> {
        self.per.update(buffer, ids, abs_td)
    }

    /// PER's section and the boundary ([0, 0] for none, [1, step]).
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        self.per.save(w, prefix);
        let b = [self.boundary.is_some() as u64, self.boundary.unwrap_or(0)];
        w.array(&format!("{prefix}.boundary"), &b);
    }

    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        self.per.load(r, prefix)?;
        let [has, b] = r.fixed::<u64, 2>(&format!("{prefix}.boundary"))?;
        self.boundary = (has == 1).then_some(b);
        Ok(())
    }

    fn memory_bytes(&self) -> usize {
        self.per.memory_bytes()
    }

    fn priorities(&mut self) -> Option<&mut dyn Priorities> {
        Some(self)
    }

    fn priorities_ref(&self) -> Option<&dyn Priorities> {
        Some(self)
    }
}

impl Priorities for Flat {
    fn tree(&self) -> &SumTree {
        self.per.tree()
    }
    fn alpha(&self) -> f64 {
        self.per.alpha()
    }
    fn set_priorities(&mut self, buffer: &ReplayBuffer, ids: &[u64], p: &[f64]) -> Result<usize> {
        self.per.set_priorities(buffer, ids, p)
    }
    fn rebuild(&mut self, buffer: &ReplayBuffer, leaves: &[f64]) -> Result<()> {
        self.per.rebuild(buffer, leaves)
    }
    fn set_boundary(&mut self, boundary: Option<u64>) {
        self.boundary = boundary;
    }
}
