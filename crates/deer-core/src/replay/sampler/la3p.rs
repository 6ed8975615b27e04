//! LA3P (Saglam et al., following its official code): per update, a uniform batch (the critic's
//! prioritised-approximation loss, the actor), a prioritised batch (LAP's Huber loss, the critic
//! only) and a batch drawn from inverse priorities (the actor only); priorities
//! max(|d1|, |d2|).clamp(min_priority)^alpha, kept in a tree and an inverse tree.

use std::ops::Range;

use anyhow::Result;

use super::{
    CriticLoss, Sample, Sampler, SamplerKind, TrainBatch, check_batch, check_feedback, held, inserted_slots,
    max_leaf, stratified, uniform_sample,
};
use crate::replay::config::{La3pConfig, ReplayConfig};
use crate::replay::storage::ReplayBuffer;
use crate::replay::sum_tree::SumTree;
use crate::rng::Rng;

pub(super) struct La3p {
    cfg: La3pConfig,
    /// Leaves hold p^alpha.
    tree: SumTree,
    /// Leaves hold 1 / (p^alpha + eps) over the filled part.
    inverse: SumTree,
}

/// LA3P's leaf for an absolute TD error: max(|td|, min_priority)^alpha.
pub fn la3p_leaf(cfg: &La3pConfig, abs_td: f64) -> f64 {
    abs_td.max(cfg.min_priority).powf(cfg.alpha)
}

impl La3p {
    pub(super) fn new(cfg: &ReplayConfig) -> Result<La3p> {
        Ok(La3p {
            cfg: cfg.la3p.clone(),
            tree: SumTree::new(cfg.capacity)?,
            inverse: SumTree::new(cfg.capacity)?,
        })
    }

    /// Set leaves, keeping the inverse tree in step.
    fn set_leaves(&mut self, slots: &[usize], leaves: &[f64]) -> Result<()> {
        self.tree.set_batch(slots, leaves)?;
        let eps = self.cfg.inverse_eps;
        let w: Vec<f64> = leaves.iter().map(|p| 1.0 / (p + eps)).collect();
        self.inverse.set_batch(slots, &w)
    }
}

impl Sampler for La3p {
    fn kind(&self) -> SamplerKind {
        SamplerKind::La3p
    }

    fn on_insert(&mut self, buffer: &ReplayBuffer, ids: Range<u64>) -> Result<()> {
        let leaf = max_leaf(&self.tree);
        let slots = inserted_slots(buffer, ids);
        self.tree.set_used(buffer.len());
        self.set_leaves(&slots, &vec![leaf; slots.len()])
    }

    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        _: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let n_prio = ((batch as f64 * self.cfg.prioritized_fraction).round() as usize).clamp(1, batch);
        let n_uniform = (batch - n_prio).max(1);
        let uniform = uniform_sample(buffer, n_uniform, rng);
        let unit = |(slots, ids): (Vec<usize>, Vec<u64>)| Sample {
            weights: vec![1.0; slots.len()],
            slots,
            ids,
        };
        let prioritized = unit(stratified(&self.tree, buffer, n_prio, rng));
        let inverse = unit(stratified(&self.inverse, buffer, n_prio, rng));
        Ok(vec![
            TrainBatch {
                sample: uniform,
                critic_loss: Some(CriticLoss::Pal {
                    alpha: self.cfg.alpha,
                }),
                train_actor: true,
                update_priorities: true,
            },
            TrainBatch {
                sample: prioritized,
                critic_loss: Some(CriticLoss::Huber),
                train_actor: false,
                update_priorities: true,
            },
            TrainBatch {
                sample: inverse,
                critic_loss: None,
                train_actor: true,
                update_priorities: false,
            },
        ])
    }

    /// The leaf max(|td|, min_priority)^alpha.
    fn update(&mut self, buffer: &ReplayBuffer, ids: &[u64], abs_td: &[f32]) -> Result<usize> {
        check_feedback(ids, abs_td)?;
        let leaves: Vec<f64> = abs_td.iter().map(|&td| la3p_leaf(&self.cfg, td as f64)).collect();
        let (slots, leaves) = held(buffer, ids, &leaves);
        self.set_leaves(&slots, &leaves)?;
        Ok(slots.len())
    }

    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        self.tree.save(w, &format!("{prefix}.tree"));
        self.inverse.save(w, &format!("{prefix}.inverse"));
        w.array(&format!("{prefix}.seen_at_last_sample"), &[0u64]);
    }

    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        self.tree.load(r, &format!("{prefix}.tree"))?;
        self.inverse.load(r, &format!("{prefix}.inverse"))?;
        let [_] = r.fixed::<u64, 1>(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }

    fn memory_bytes(&self) -> usize {
        self.tree.memory_bytes() + self.inverse.memory_bytes()
    }
}
