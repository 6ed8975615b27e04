//! PER (Schaul et al. 2016): stratified sampling in proportion to p^alpha (Eq. 17), importance
//! weights (Eq. 18), new transitions at the largest priority, |TD| + eps fed back. DEER samples
//! the same way from the priorities it sets (`Priorities`).

use std::ops::Range;

use anyhow::Result;

use super::{
    Priorities, Sample, Sampler, SamplerKind, TrainBatch, check_batch, check_feedback, held, inserted_slots,
    max_leaf, stratified,
};
use crate::replay::config::{IsNormalisation, PerConfig, ReplayConfig};
use crate::replay::storage::ReplayBuffer;
use crate::replay::sum_tree::SumTree;
use crate::rng::Rng;

pub(super) struct Per {
    /// `per`, or a DEER sampler (whose priorities DEER sets).
    kind: SamplerKind,
    cfg: PerConfig,
    /// Leaves hold p^alpha.
    tree: SumTree,
}

/// Eq. 18: w_k = (N P(k))^-beta / max_i w_i = (p_k / p_min)^-beta, with p_min the smallest leaf over
/// what the max ranges over (`IsNormalisation`: the buffer or the batch).
pub fn is_weight(p: f64, p_min: f64, beta: f64) -> f64 {
    (p / p_min).powf(-beta)
}

/// A batch's importance weights from its leaves (Eq. 18, with `norm` choosing what the weights are
/// divided by; `buffer_min` is the buffer's smallest leaf).
pub fn is_weights(leaves: &[f64], buffer_min: f64, beta: f64, norm: IsNormalisation) -> Vec<f32> {
    let batch_min = leaves.iter().copied().fold(f64::INFINITY, f64::min);
    let p_min = match norm {
        IsNormalisation::Buffer => buffer_min,
        IsNormalisation::Batch | IsNormalisation::Mean => batch_min,
    };
    let w: Vec<f64> = leaves.iter().map(|&p| is_weight(p, p_min, beta)).collect();
    let scale = match norm {
        IsNormalisation::Mean => w.len() as f64 / w.iter().sum::<f64>(),
        IsNormalisation::Buffer | IsNormalisation::Batch => 1.0,
    };
    w.iter().map(|&w| (w * scale) as f32).collect()
}

/// PER's beta at training progress `progress` in [0, 1], annealed linearly (fixed when
/// beta_start = beta_end).
pub fn beta(cfg: &PerConfig, progress: f64) -> f64 {
    cfg.beta_start + (cfg.beta_end - cfg.beta_start) * progress.clamp(0.0, 1.0)
}

impl Per {
    pub(super) fn new(cfg: &ReplayConfig, kind: SamplerKind) -> Result<Per> {
        Ok(Per {
            kind,
            cfg: cfg.per.clone(),
            tree: SumTree::new(cfg.capacity)?,
        })
    }

    /// Eqs. 17-18's constants.
    pub(super) fn config(&self) -> &PerConfig {
        &self.cfg
    }

    fn set_slots(&mut self, slots: &[usize], leaves: &[f64]) -> Result<()> {
        self.tree.set_batch(slots, leaves)
    }
}

impl Sampler for Per {
    fn kind(&self) -> SamplerKind {
        self.kind
    }

    fn on_insert(&mut self, buffer: &ReplayBuffer, ids: Range<u64>) -> Result<()> {
        let leaf = max_leaf(&self.tree);
        let slots = inserted_slots(buffer, ids);
        self.tree.set_used(buffer.len());
        self.tree.set_batch(&slots, &vec![leaf; slots.len()])
    }

    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        progress: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let (slots, ids) = stratified(&self.tree, buffer, batch, rng);
        let leaves: Vec<f64> = slots.iter().map(|&s| self.tree.get(s)).collect();
        let b = beta(&self.cfg, progress);
        let weights = is_weights(&leaves, self.tree.min(), b, self.cfg.is_normalisation);
        Ok(TrainBatch::one(Sample { slots, ids, weights }, true))
    }

    /// The leaf (|td| + eps)^alpha.
    fn update(&mut self, buffer: &ReplayBuffer, ids: &[u64], abs_td: &[f32]) -> Result<usize> {
        check_feedback(ids, abs_td)?;
        let (a, eps) = (self.cfg.alpha, self.cfg.eps);
        let leaves: Vec<f64> = abs_td.iter().map(|&td| (td as f64 + eps).powf(a)).collect();
        let (slots, leaves) = held(buffer, ids, &leaves);
        self.set_slots(&slots, &leaves)?;
        Ok(slots.len())
    }

    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        self.tree.save(w, &format!("{prefix}.tree"));
        w.array(&format!("{prefix}.seen_at_last_sample"), &[0u64]);
    }

    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        self.tree.load(r, &format!("{prefix}.tree"))?;
        let [_] = r.fixed::<u64, 1>(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }

    fn memory_bytes(&self) -> usize {
        self.tree.memory_bytes()
    }

    fn priorities(&mut self) -> Option<&mut dyn Priorities> {
        Some(self)
    }

    fn priorities_ref(&self) -> Option<&dyn Priorities> {
        Some(self)
    }
}

impl Priorities for Per {
    fn tree(&self) -> &SumTree {
        &self.tree
    }

    fn alpha(&self) -> f64 {
        self.cfg.alpha
    }

    fn set_priorities(&mut self, buffer: &ReplayBuffer, ids: &[u64], p: &[f64]) -> Result<usize> {
        let a = self.cfg.alpha;
        let leaves: Vec<f64> = p.iter().map(|p| p.powf(a)).collect();
        let (slots, leaves) = held(buffer, ids, &leaves);
        self.set_slots(&slots, &leaves)?;
        Ok(slots.len())
    }

    fn rebuild(&mut self, buffer: &ReplayBuffer, leaves: &[f64]) -> Result<()> {
        if leaves.len() != buffer.len() {
            anyhow::bail!(
                "rebuild: {} priorities for a buffer holding {}",
                leaves.len(),
                buffer.len()
            );
        }
        self.tree.rebuild(leaves)
    }
}
