//! One sampler interface for uniform, PER (Schaul et al. 2016), CER (Zhang and Sutton 2017) and LA3P
//! (Saglam et al., following its official code), and the tree DEER prioritises through.
//!
//! A sampler hands the agent a list of [`TrainBatch`]es: which transitions, their importance weights,
//! which critic loss to use on them, whether the actor trains on them and whether their priorities
//! are to be refreshed. Uniform, PER and CER give one batch; LA3P gives its three.

use std::ops::Range;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::storage::ReplayBuffer;
use super::sum_tree::SumTree;
use crate::rng::Rng;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SamplerKind {
    #[default]
    Uniform,
    Per,
    Cer,
    La3p,
    /// DEER (Eq. 16 with the live score) and its section 3.5 ablations.
    Deer,
    DeerNoDw,
    DeerTdOnly,
    DeerDoeOnly,
}

impl SamplerKind {
    /// Every sampler: the baselines, DEER, then its ablations (the report's column order).
    pub const ALL: [SamplerKind; 8] = [
        SamplerKind::Uniform,
        SamplerKind::Per,
        SamplerKind::Cer,
        SamplerKind::La3p,
        SamplerKind::Deer,
        SamplerKind::DeerNoDw,
        SamplerKind::DeerTdOnly,
        SamplerKind::DeerDoeOnly,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SamplerKind::Uniform => "uniform",
            SamplerKind::Per => "per",
            SamplerKind::Cer => "cer",
            SamplerKind::La3p => "la3p",
            SamplerKind::Deer => "deer",
            SamplerKind::DeerNoDw => "deer-no-dw",
            SamplerKind::DeerTdOnly => "deer-td-only",
            SamplerKind::DeerDoeOnly => "deer-doe-only",
        }
    }

    /// The `[replay]` sub-tables whose settings this sampler reads (`deer report` leaves the others
    /// out when it groups runs: a uniform run's `replay.per.alpha` changes nothing).
    pub fn reads(self) -> &'static [&'static str] {
        match self {
            SamplerKind::Uniform | SamplerKind::Cer => &[],
            SamplerKind::Per => &["per"],
            SamplerKind::La3p => &["la3p"],
            SamplerKind::Deer
            | SamplerKind::DeerNoDw
            | SamplerKind::DeerTdOnly
            | SamplerKind::DeerDoeOnly => &["per", "deer"],
        }
    }

    /// Whether the critic's batches carry Eq. 18's importance weights (PER and DEER; LA3P's are 1).
    pub fn is_weighted(self) -> bool {
        self == SamplerKind::Per || self.deer_variant().is_some()
    }

    /// The DEER rule of a DEER sampler (None for the others).
    pub fn deer_variant(self) -> Option<DeerVariant> {
        match self {
            SamplerKind::Deer => Some(DeerVariant::Full),
            SamplerKind::DeerNoDw => Some(DeerVariant::NoDw),
            SamplerKind::DeerTdOnly => Some(DeerVariant::TdOnly),
            SamplerKind::DeerDoeOnly => Some(DeerVariant::DoeOnly),
            _ => None,
        }
    }
}

/// Which post-change rule a DEER sampler uses (paper section 3.5); `adapt::priority` applies it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DeerVariant {
    /// Eq. 16 with the live score S as the weight.
    Full,
    /// "w/o DW": Eq. 16 with fixed weights 0.5 / 0.5.
    NoDw,
    /// "TD-only": 2 sig(|TD|) - 1.
    TdOnly,
    /// "DoE-only": 2 sig(DoE) - 1.
    DoeOnly,
}

/// PER (Schaul et al. 2016) constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerConfig {
    /// Priority exponent: P(k) = p_k^alpha / sum_i p_i^alpha (Eq. 17).
    pub alpha: f64,
    /// IS exponent, annealed linearly from beta_start to beta_end over training (Eq. 18).
    pub beta_start: f64,
    pub beta_end: f64,
    /// Added to |TD| so no transition gets priority 0.
    pub eps: f64,
    /// What "max_i w_i" of Eq. 18 ranges over (see `IsNormalisation`).
    pub is_normalisation: IsNormalisation,
}

/// The normaliser of the importance weights, Eq. 18's max_i w_i: both readings exist in public
/// PER implementations (OpenAI baselines, cpprb and TorchRL: the whole buffer; Tianshou and
/// Dopamine: the batch). `mean` divides by the batch's mean weight instead (an option for the
/// study: the weights then average 1 and the loss keeps its scale whatever beta is).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IsNormalisation {
    /// The weight of the buffer's smallest leaf: w_k = (p_k / p_min)^-beta <= 1.
    Buffer,
    /// The batch's largest weight: every batch has a weight of exactly 1.
    #[default]
    Batch,
    /// The batch's mean weight: every batch's weights average exactly 1.
    Mean,
}

impl Default for PerConfig {
    fn default() -> Self {
        PerConfig {
            alpha: 0.6,
            beta_start: 0.4,
            beta_end: 1.0,
            eps: 1e-6,
            is_normalisation: IsNormalisation::default(),
        }
    }
}

/// LA3P (Saglam et al.) constants, as in the official code.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct La3pConfig {
    /// Priority max(|d1|, |d2|).clamp(min = min_priority)^alpha.
    pub alpha: f64,
    pub min_priority: f64,
    /// Share of each update's batch drawn by priority (the rest uniformly); the actor batch drawn
    /// from inverse priorities has the prioritised batch's size.
    pub prioritized_fraction: f64,
    /// Inverse priorities are 1 / (p + inverse_eps).
    pub inverse_eps: f64,
}

impl Default for La3pConfig {
    fn default() -> Self {
        La3pConfig {
            alpha: 0.4,
            min_priority: 1.0,
            prioritized_fraction: 0.5,
            inverse_eps: 1e-6,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    #[serde(default = "default_capacity")]
    pub capacity: usize,
    /// "uniform", "per", "cer" or "la3p".
    #[serde(default)]
    pub sampler: SamplerKind,
    #[serde(default)]
    pub per: PerConfig,
    #[serde(default)]
    pub la3p: La3pConfig,
}

fn default_capacity() -> usize {
    1_000_000
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: default_capacity(),
            sampler: SamplerKind::Uniform,
            per: PerConfig::default(),
            la3p: La3pConfig::default(),
        }
    }
}

impl ReplayConfig {
    pub fn validate(&self) -> Result<()> {
        if self.capacity == 0 {
            bail!("replay.capacity must be at least 1");
        }
        let p = &self.per;
        let unit = |name: &str, v: f64| -> Result<()> {
            if !(v > 0.0 && v <= 1.0) {
                bail!("{name} = {v} must be in (0, 1]");
            }
            Ok(())
        };
        unit("replay.per.alpha", p.alpha)?;
        // beta = 0: no importance-sampling correction (the PER paper's range is [0, 1])
        for (name, v) in [
            ("replay.per.beta_start", p.beta_start),
            ("replay.per.beta_end", p.beta_end),
        ] {
            if !(0.0..=1.0).contains(&v) {
                bail!("{name} = {v} must be in [0, 1]");
            }
        }
        if !(p.eps > 0.0 && p.eps.is_finite()) {
            bail!("replay.per.eps = {} must be > 0", p.eps);
        }
        let l = &self.la3p;
        unit("replay.la3p.alpha", l.alpha)?;
        if !(l.prioritized_fraction > 0.0 && l.prioritized_fraction < 1.0) {
            bail!(
                "replay.la3p.prioritized_fraction = {} must be in (0, 1)",
                l.prioritized_fraction
            );
        }
        if !(l.min_priority > 0.0 && l.min_priority.is_finite()) {
            bail!("replay.la3p.min_priority = {} must be > 0", l.min_priority);
        }
        if !(l.inverse_eps > 0.0 && l.inverse_eps.is_finite()) {
            bail!("replay.la3p.inverse_eps = {} must be > 0", l.inverse_eps);
        }
        Ok(())
    }
}

/// Sampled transitions: buffer slots, their insertion ids (for priority updates) and IS weights.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    pub slots: Vec<usize>,
    pub ids: Vec<u64>,
    pub weights: Vec<f32>,
}

impl Sample {
    pub fn len(&self) -> usize {
        self.slots.len()
    }
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }
}

/// The critic loss a batch asks for (applied to each TD error x, times the IS weight).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CriticLoss {
    /// 0.5 x^2 (or MSE), weighted by the IS weights.
    Mse,
    /// LA3P's prioritised-approximation loss on uniform batches: 0.5 x^2 if |x| < 1 else
    /// |x|^(1+alpha)/(1+alpha), divided by mean(max(|d1|,|d2|).clamp(min=1)^alpha).
    Pal { alpha: f64 },
    /// LAP's Huber loss on prioritised batches: 0.5 x^2 if |x| < 1 else |x|.
    Huber,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrainBatch {
    pub sample: Sample,
    /// `None`: the critic does not train on this batch.
    pub critic_loss: Option<CriticLoss>,
    pub train_actor: bool,
    /// Feed this batch's |TD| back through [`Sampler::update`].
    pub update_priorities: bool,
}

impl TrainBatch {
    /// Slots 0..n with unit weights, MSE loss, the actor training, no priority feedback: a batch
    /// laid out by hand (benchmarks, tests).
    pub fn whole(n: usize) -> TrainBatch {
        TrainBatch {
            sample: Sample {
                slots: (0..n).collect(),
                ids: (0..n as u64).collect(),
                weights: vec![1.0; n],
            },
            critic_loss: Some(CriticLoss::Mse),
            train_actor: true,
            update_priorities: false,
        }
    }
}

#[derive(Clone, Debug)]
pub struct Sampler {
    kind: SamplerKind,
    cfg: ReplayConfig,
    /// PER and LA3P: leaves hold p^alpha.
    tree: Option<SumTree>,
    /// LA3P: leaves hold 1 / (p^alpha + eps) over the filled part.
    inverse: Option<SumTree>,
    /// CER: insertions seen at the previous sample.
    seen_at_last_sample: u64,
}

fn check_batch(buffer: &ReplayBuffer, batch: usize) -> Result<()> {
    if buffer.is_empty() {
        bail!("cannot sample from an empty replay buffer");
    }
    if batch == 0 || batch > buffer.len() {
        bail!(
            "batch of {batch} from a buffer holding {}: need 1 <= batch <= size",
            buffer.len()
        );
    }
    Ok(())
}

fn uniform_sample(buffer: &ReplayBuffer, n: usize, rng: &mut Rng) -> Sample {
    let len = buffer.len() as u64;
    let slots: Vec<usize> = (0..n).map(|_| rng.below(len) as usize).collect();
    let ids = buffer.ids_of(&slots);
    Sample {
        slots,
        ids,
        weights: vec![1.0; n],
    }
}

/// Stratified sampling (one draw in each of n equal slices of the total).
fn stratified(tree: &SumTree, buffer: &ReplayBuffer, n: usize, rng: &mut Rng) -> (Vec<usize>, Vec<u64>) {
    let seg = tree.total() / n as f64;
    let us: Vec<f64> = (0..n).map(|j| (j as f64 + rng.uniform()) * seg).collect();
    let mut slots = vec![0; n];
    tree.find_batch(&us, &mut slots);
    let ids = buffer.ids_of(&slots);
    (slots, ids)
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

impl Sampler {
    pub fn new(cfg: &ReplayConfig) -> Result<Sampler> {
        cfg.validate()?;
        let tree = match cfg.sampler {
            SamplerKind::Uniform | SamplerKind::Cer => None,
            _ => Some(SumTree::new(cfg.capacity)?),
        };
        let inverse = match cfg.sampler {
            SamplerKind::La3p => Some(SumTree::new(cfg.capacity)?),
            _ => None,
        };
        Ok(Sampler {
            kind: cfg.sampler,
            cfg: cfg.clone(),
            tree,
            inverse,
            seen_at_last_sample: 0,
        })
    }

    /// Store the priority trees and counters under `prefix` (checkpoints).
    pub fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        if let Some(t) = &self.tree {
            t.save(w, &format!("{prefix}.tree"));
        }
        if let Some(t) = &self.inverse {
            t.save(w, &format!("{prefix}.inverse"));
        }
        w.array(
            &format!("{prefix}.seen_at_last_sample"),
            &[self.seen_at_last_sample],
        );
    }

    pub fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        if let Some(t) = self.tree.as_mut() {
            t.load(r, &format!("{prefix}.tree"))?;
        }
        if let Some(t) = self.inverse.as_mut() {
            t.load(r, &format!("{prefix}.inverse"))?;
        }
        [self.seen_at_last_sample] = r.fixed(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }

    pub fn kind(&self) -> SamplerKind {
        self.kind
    }
    /// Eq. 17's exponent (PER's and DEER's).
    pub fn alpha(&self) -> f64 {
        self.cfg.per.alpha
    }
    pub fn tree(&self) -> Option<&SumTree> {
        self.tree.as_ref()
    }

    /// The leaf a new transition gets: the largest priority in the buffer now (1 when none yet).
    fn max_leaf(tree: &SumTree) -> f64 {
        if tree.max() > 0.0 { tree.max() } else { 1.0 }
    }

    /// Register freshly inserted transitions (`ids` from `ReplayBuffer::push_*`): they get the
    /// largest current priority, so each is likely to be replayed once before its TD error is known.
    pub fn on_insert(&mut self, buffer: &ReplayBuffer, ids: Range<u64>) -> Result<()> {
        let Some(tree) = self.tree.as_mut() else {
            return Ok(());
        };
        let leaf = Sampler::max_leaf(tree);
        // only the ids still held (a batch larger than the ring overwrote its own first ones)
        let slots: Vec<usize> = ids
            .filter(|&id| buffer.holds(id))
            .map(|id| buffer.slot_of(id))
            .collect();
        tree.set_used(buffer.len());
        tree.set_batch(&slots, &vec![leaf; slots.len()])?;
        if let Some(inv) = self.inverse.as_mut() {
            let w = 1.0 / (leaf + self.cfg.la3p.inverse_eps);
            inv.set_batch(&slots, &vec![w; slots.len()])?;
        }
        Ok(())
    }

    /// PER's beta at training progress `progress` in [0, 1].
    pub fn beta(&self, progress: f64) -> f64 {
        let p = &self.cfg.per;
        p.beta_start + (p.beta_end - p.beta_start) * progress.clamp(0.0, 1.0)
    }

    /// Draw this update's batches.
    pub fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        progress: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let one = |sample, update_priorities| {
            vec![TrainBatch {
                sample,
                critic_loss: Some(CriticLoss::Mse),
                train_actor: true,
                update_priorities,
            }]
        };
        Ok(match self.kind {
            SamplerKind::Uniform => one(uniform_sample(buffer, batch, rng), false),
            SamplerKind::Cer => {
                let newest = (buffer.inserted() - self.seen_at_last_sample).min(batch as u64) as usize;
                let mut s = uniform_sample(buffer, batch - newest, rng);
                for id in buffer.inserted() - newest as u64..buffer.inserted() {
                    s.slots.push(buffer.slot_of(id));
                    s.ids.push(id);
                    s.weights.push(1.0);
                }
                self.seen_at_last_sample = buffer.inserted();
                one(s, false)
            }
            SamplerKind::Per
            | SamplerKind::Deer
            | SamplerKind::DeerNoDw
            | SamplerKind::DeerTdOnly
            | SamplerKind::DeerDoeOnly => {
                let tree = self.tree.as_ref().expect("PER and DEER have a tree");
                let (slots, ids) = stratified(tree, buffer, batch, rng);
                let leaves: Vec<f64> = slots.iter().map(|&s| tree.get(s)).collect();
                let weights = is_weights(
                    &leaves,
                    tree.min(),
                    self.beta(progress),
                    self.cfg.per.is_normalisation,
                );
                one(Sample { slots, ids, weights }, true)
            }
            SamplerKind::La3p => {
                let tree = self.tree.as_ref().expect("LA3P has a tree");
                let inv = self.inverse.as_ref().expect("LA3P has an inverse tree");
                let n_prio =
                    ((batch as f64 * self.cfg.la3p.prioritized_fraction).round() as usize).clamp(1, batch);
                let n_uniform = (batch - n_prio).max(1);
                let uniform = uniform_sample(buffer, n_uniform, rng);
                let (slots, ids) = stratified(tree, buffer, n_prio, rng);
                let prioritized = Sample {
                    weights: vec![1.0; slots.len()],
                    slots,
                    ids,
                };
                let (slots, ids) = stratified(inv, buffer, n_prio, rng);
                let inverse = Sample {
                    weights: vec![1.0; slots.len()],
                    slots,
                    ids,
                };
                vec![
                    TrainBatch {
                        sample: uniform,
                        critic_loss: Some(CriticLoss::Pal {
                            alpha: self.cfg.la3p.alpha,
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
                ]
            }
        })
    }

    /// The tree leaf for an absolute TD error: PER (|td| + eps)^alpha, LA3P max(|td|, min)^alpha.
    pub fn leaf_for(&self, abs_td: f64) -> f64 {
        match self.kind {
            SamplerKind::La3p => abs_td.max(self.cfg.la3p.min_priority).powf(self.cfg.la3p.alpha),
            _ => (abs_td + self.cfg.per.eps).powf(self.cfg.per.alpha),
        }
    }

    /// Feed back |TD| (LA3P: max over the twin critics) for sampled ids. Ids overwritten since they
    /// were sampled are dropped; returns how many were applied. A NaN, infinite or negative value is
    /// an error and nothing is changed.
    pub fn update(&mut self, buffer: &ReplayBuffer, ids: &[u64], abs_td: &[f32]) -> Result<usize> {
        if ids.len() != abs_td.len() {
            bail!("priority update: {} ids but {} values", ids.len(), abs_td.len());
        }
        if let Some(i) = abs_td.iter().position(|x| !x.is_finite() || *x < 0.0) {
            bail!(
                "priority update: value {i} is {}; |TD| must be finite and >= 0",
                abs_td[i]
            );
        }
        if self.tree.is_none() {
            return Ok(0);
        }
        let leaves: Vec<f64> = abs_td.iter().map(|&td| self.leaf_for(td as f64)).collect();
        self.set_leaves_of_ids(buffer, ids, &leaves)
    }

    /// Set already computed priorities p_k (DEER's) for sampled ids: leaves p^alpha (Eq. 17).
    /// Ids overwritten since they were sampled are dropped; returns how many were applied.
    pub(crate) fn set_priorities(&mut self, buffer: &ReplayBuffer, ids: &[u64], p: &[f64]) -> Result<usize> {
        let alpha = self.cfg.per.alpha;
        let leaves: Vec<f64> = p.iter().map(|p| p.powf(alpha)).collect();
        self.set_leaves_of_ids(buffer, ids, &leaves)
    }

    /// Set leaves for the ids still held (the others were overwritten since they were sampled).
    fn set_leaves_of_ids(&mut self, buffer: &ReplayBuffer, ids: &[u64], leaves: &[f64]) -> Result<usize> {
        if ids.len() != leaves.len() {
            bail!("priority update: {} ids but {} values", ids.len(), leaves.len());
        }
        let (slots, leaves): (Vec<usize>, Vec<f64>) = ids
            .iter()
            .zip(leaves)
            .filter(|(id, _)| buffer.holds(**id))
            .map(|(&id, &leaf)| (buffer.slot_of(id), leaf))
            .unzip();
        self.set_leaves(&slots, &leaves)?;
        Ok(slots.len())
    }

    /// Set tree leaves directly (already exponentiated), keeping LA3P's inverse tree in step.
    pub(crate) fn set_leaves(&mut self, slots: &[usize], leaves: &[f64]) -> Result<()> {
        let Some(tree) = self.tree.as_mut() else {
            bail!("the {} sampler keeps no priorities", self.kind.name())
        };
        tree.set_batch(slots, leaves)?;
        if let Some(inv) = self.inverse.as_mut() {
            let eps = self.cfg.la3p.inverse_eps;
            let w: Vec<f64> = leaves.iter().map(|p| 1.0 / (p + eps)).collect();
            inv.set_batch(slots, &w)?;
        }
        Ok(())
    }

    /// Replace every priority at once from leaves for slots [0, buffer.len()) (whole-buffer refresh).
    pub fn rebuild(&mut self, buffer: &ReplayBuffer, leaves: &[f64]) -> Result<()> {
        if leaves.len() != buffer.len() {
            bail!(
                "rebuild: {} priorities for a buffer holding {}",
                leaves.len(),
                buffer.len()
            );
        }
        let Some(tree) = self.tree.as_mut() else {
            bail!("the {} sampler keeps no priorities", self.kind.name())
        };
        tree.rebuild(leaves)?;
        if let Some(inv) = self.inverse.as_mut() {
            let eps = self.cfg.la3p.inverse_eps;
            let w: Vec<f64> = leaves.iter().map(|p| 1.0 / (p + eps)).collect();
            inv.rebuild(&w)?;
        }
        Ok(())
    }
}
