//! The samplers: uniform, PER (Schaul et al. 2016), CER (Zhang and Sutton 2017), LA3P (Saglam et
//! al., following its official code), the recency samplers Truncated Geometric (Korniak et al.
//! 2026) and ERE (Wang and Ross 2019), the tree DEER prioritises through (PER's sampling with
//! DEER's priorities), DEER's mechanism control (DEER's part masses, uniform inside each part) and
//! its timing control (a DEER run's realised post-change share, update by update).
//! One file each, and one line each in the registry (`samplers!` below: the names, properties and
//! factory).
//!
//! A sampler hands the agent a list of [`TrainBatch`]es: which transitions, their importance weights,
//! which critic loss to use on them, whether the actor trains on them and whether their priorities
//! are to be refreshed. Uniform, PER and CER give one batch; LA3P gives its three. As in
//! Stable-Baselines3 (`ReplayBuffer`, `PrioritizedReplayBuffer`), a sampler inserts, samples and
//! takes priority feedback; one that keeps priorities DEER can set exposes them (`Priorities`).

mod cer;
pub mod ere;
mod flat;
pub mod geom;
mod la3p;
mod per;
pub mod section;
pub mod share;
mod uniform;

use std::ops::Range;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::config::ReplayConfig;
use super::storage::ReplayBuffer;
use super::sum_tree::SumTree;
use crate::rng::Rng;
pub use flat::Parts;
pub use la3p::la3p_leaf;
pub use per::{beta, is_weight, is_weights};
pub use section::{Section, SectionInfo, Sections};
pub use share::ShareRow;

/// `SamplerKind` and its per-sampler properties from the registry's lines (below).
macro_rules! samplers {
    ($($(#[$m:meta])* $kind:ident = $name:literal, $family:ident, [$($reads:literal),*], $trees:literal,
       $build:expr $(, section $sec:ty)?;)*) => {
        /// Every sampler by name (`replay.sampler`), from the registry.
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
        pub enum SamplerKind {
            $($(#[$m])* #[serde(rename = $name)] $kind,)*
        }

        impl SamplerKind {
            /// Every sampler in the registry's order: the baselines, DEER, its ablations, the
            /// control (the report's column order).
            pub const ALL: [SamplerKind; [$($name),*].len()] = [$(SamplerKind::$kind),*];

            pub fn name(self) -> &'static str {
                match self { $(SamplerKind::$kind => $name,)* }
            }

            pub fn family(self) -> Family {
                match self { $(SamplerKind::$kind => Family::$family,)* }
            }

            /// The `[replay]` sub-tables whose settings this sampler reads, its own table last
            /// (`deer report` leaves the others out when it groups runs: a uniform run's
            /// `replay.per.alpha` changes nothing).
            pub fn reads(self) -> &'static [&'static str] {
                match self {
                    $(SamplerKind::$kind => {
                        const READS: &[&str] = &[$($reads,)* $(<$sec as Section>::NAME)?];
                        READS
                    })*
                }
            }

            /// Sum trees it keeps over the buffer (the memory plan).
            pub fn trees(self) -> usize {
                match self { $(SamplerKind::$kind => $trees,)* }
            }
        }

        /// The samplers' own tables (`section TYPE` in a registry line), in the registry's order.
        pub const SECTIONS: &[SectionInfo] = &[$($(SectionInfo::of::<$sec>(),)?)*];

        /// The sampler of a `[replay]` config, from the registry.
        pub fn build(cfg: &ReplayConfig) -> Result<Built> {
            cfg.validate()?;
            match cfg.sampler {
                $(SamplerKind::$kind => {
                    let f: fn(&ReplayConfig) -> Result<Built> = $build;
                    f(cfg)
                })*
            }
        }
    };
}

// The registry: one line per sampler, its name (`replay.sampler`), family, the `[replay]`
// sub-tables it reads besides its own, the sum trees it keeps over the buffer (the memory plan),
// how it is built and its own table (`section TYPE`: its settings, defaults, validation,
// documentation and grid token, `sampler::section`). Adding a sampler is its own file plus one line here.
samplers! {
    #[default]
    Uniform = "uniform", Baseline, [], 0, |_| plain(uniform::Uniform);
    Per = "per", Baseline, ["per"], 1,
        |c| plain(per::Per::new(c, SamplerKind::Per)?);
    Cer = "cer", Baseline, [], 0,
        |_| plain(cer::Cer::default());
    La3p = "la3p", Baseline, ["la3p"], 2,
        |c| plain(la3p::La3p::new(c)?);
    /// Truncated Geometric replay: position i of n weighs 2^(alpha i / capacity).
    Geom = "geom", Baseline, [], 0,
        |c| plain(geom::Geom::new(&c.section(), c.capacity)?), section geom::GeomConfig;
    /// ERE: uniform over the newest c_k of the buffer, c_k shrinking over each episode's updates.
    Ere = "ere", Baseline, [], 0,
        |c| plain(ere::Ere::new(&c.section(), c.capacity)?), section ere::EreConfig;
    /// DEER (Eq. 16 with the live score) and its section 3.5 ablations: PER's sampling from
    /// priorities DEER sets.
    Deer = "deer", Deer, ["per", "deer"], 1, |c| deer(per::Per::new(c, SamplerKind::Deer)?);
    DeerNoDw = "deer-no-dw", DeerAblation, ["per", "deer"], 1,
        |c| deer(per::Per::new(c, SamplerKind::DeerNoDw)?);
    DeerTdOnly = "deer-td-only", DeerAblation, ["per", "deer"], 1,
        |c| deer(per::Per::new(c, SamplerKind::DeerTdOnly)?);
    DeerDoeOnly = "deer-doe-only", DeerAblation, ["per", "deer"], 1,
        |c| deer(per::Per::new(c, SamplerKind::DeerDoeOnly)?);
    /// DEER's mechanism control: DEER's mass on each side of the change point, uniform inside.
    DeerFlat = "deer-flat", Control, ["per", "deer"], 1,
        |c| deer(flat::Flat::new(c)?);
    /// DEER's timing control: a DEER run's post-change share of each batch, uniform inside each
    /// part (built with its trace, `share_control`).
    DeerShare = "deer-share", Timing, ["per"], 0, |_| bail!(
        "deer-share replays a DEER run's trace (replay.share.from, read by deer train); build it with \
         sampler::share_control(config, trace)"
    ), section share::ShareConfig;
}

/// DEER's timing control over a DEER run's trace (`share.csv`'s rows, in order).
pub fn share_control(cfg: &ReplayConfig, trace: Vec<ShareRow>) -> Result<Box<dyn Sampler>> {
    cfg.validate()?;
    if cfg.sampler != SamplerKind::DeerShare {
        bail!("share_control builds deer-share, not {}", cfg.sampler.name());
    }
    Ok(Box::new(share::Share::new(cfg, trace)?))
}

fn plain(s: impl Sampler + 'static) -> Result<Built> {
    Ok(Built::Plain(Box::new(s)))
}

fn deer(s: impl DeerSampler + 'static) -> Result<Built> {
    Ok(Built::Deer(Box::new(s)))
}

/// How the report groups samplers: the baselines, DEER and its mechanism control (Fig. 3), DEER's
/// ablations (Fig. 4, with DEER and the control).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    Baseline,
    Deer,
    DeerAblation,
    /// DEER's mechanism control (`deer-flat`).
    Control,
    /// DEER's timing control (`deer-share`): no detector, no priorities, a DEER run's trace.
    Timing,
}

impl SamplerKind {
    /// The sampler of a name (`name`'s inverse).
    pub fn of_name(name: &str) -> Option<SamplerKind> {
        SamplerKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Every sampler's name, `a | b | ...` (the config's docs and errors).
    pub fn choices() -> String {
        SamplerKind::ALL
            .iter()
            .map(|k| k.name())
            .collect::<Vec<_>>()
            .join(" | ")
    }

    /// DEER or one of its ablations or its mechanism control (DEER's component runs beside the
    /// sampler).
    pub fn is_deer(self) -> bool {
        matches!(
            self.family(),
            Family::Deer | Family::DeerAblation | Family::Control
        )
    }

    /// Whether the critic's batches carry Eq. 18's importance weights (PER, DEER and its controls;
    /// LA3P's are 1).
    pub fn is_weighted(self) -> bool {
        matches!(self, SamplerKind::Per | SamplerKind::DeerShare) || self.is_deer()
    }
}

/// What a `[replay]` config builds: a sampler that takes the |TD| feedback itself, or, for DEER,
/// its ablations and its mechanism control, one whose priorities DEER's component sets (so a DEER
/// run always has priorities to set: the type says so, not a check at run time).
pub enum Built {
    Plain(Box<dyn Sampler>),
    Deer(Box<dyn DeerSampler>),
}

/// A sampler whose priorities DEER sets (PER's tree, the mechanism control's).
pub trait DeerSampler: Sampler + Priorities {}
impl<T: Sampler + Priorities> DeerSampler for T {}

/// The sampler of a `[replay]` config, whatever sets its priorities.
pub fn new(cfg: &ReplayConfig) -> Result<Box<dyn Sampler>> {
    Ok(match build(cfg)? {
        Built::Plain(s) => s,
        Built::Deer(s) => s,
    })
}

/// What the training loop does with a sampler.
pub trait Sampler: Send {
    fn kind(&self) -> SamplerKind;
    /// Register freshly inserted transitions (`ids` from `ReplayBuffer::push_*`).
    fn on_insert(&mut self, buffer: &ReplayBuffer, ids: Range<u64>) -> Result<()>;
    /// Draw this update's batches (`progress` in [0, 1]: the share of training done).
    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        progress: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>>;
    /// Feed back |TD| (LA3P: max over the twin critics) for sampled ids. Ids overwritten since they
    /// were sampled are dropped; returns how many were applied. A NaN, infinite or negative value is
    /// an error and nothing is changed.
    fn update(&mut self, buffer: &ReplayBuffer, ids: &[u64], abs_td: &[f32]) -> Result<usize> {
        check_feedback(ids, abs_td)?;
        let _ = buffer;
        Ok(0)
    }
    /// Store its state under `prefix` (checkpoints), and restore it.
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str);
    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()>;
    /// Bytes it holds beside the buffer.
    fn memory_bytes(&self) -> usize {
        0
    }
    /// The priorities another component (DEER) sets, for a sampler that keeps them as PER does.
    fn priorities(&mut self) -> Option<&mut dyn Priorities> {
        None
    }
    /// The same, to read.
    fn priorities_ref(&self) -> Option<&dyn Priorities> {
        None
    }
}

/// PER's priorities, as DEER reads and sets them: a sum tree of leaves p^alpha (Eq. 17).
pub trait Priorities {
    fn tree(&self) -> &SumTree;
    /// Eq. 17's exponent.
    fn alpha(&self) -> f64;
    /// Set already computed priorities p_k for sampled ids: leaves p^alpha. Ids overwritten since
    /// they were sampled are dropped; returns how many were applied.
    fn set_priorities(&mut self, buffer: &ReplayBuffer, ids: &[u64], p: &[f64]) -> Result<usize>;
    /// Replace every leaf at once for slots [0, buffer.len()) (a whole-buffer refresh).
    fn rebuild(&mut self, buffer: &ReplayBuffer, leaves: &[f64]) -> Result<()>;
    /// DEER's newest change point, at the end of every vector step (only the mechanism control
    /// samples by it).
    fn set_boundary(&mut self, boundary: Option<u64>) {
        let _ = boundary;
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

/// The batches whose priorities a gradient step sets, each with its index and |TD|
/// (`abs_td[k]` is batch k's; empty where the update computed none): those marked
/// `update_priorities` that the critic trained on.
pub fn with_feedback<'a>(
    batches: &'a [TrainBatch],
    abs_td: &'a [Vec<f32>],
) -> impl Iterator<Item = (usize, &'a TrainBatch, &'a [f32])> {
    let fed = |(_, (b, td)): &(usize, (&TrainBatch, &Vec<f32>))| b.update_priorities && !td.is_empty();
    batches
        .iter()
        .zip(abs_td)
        .enumerate()
        .filter(fed)
        .map(|(k, (b, td))| (k, b, td.as_slice()))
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

    /// One MSE batch the actor trains on too.
    fn one(sample: Sample, update_priorities: bool) -> Vec<TrainBatch> {
        vec![TrainBatch {
            sample,
            critic_loss: Some(CriticLoss::Mse),
            train_actor: true,
            update_priorities,
        }]
    }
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

/// Priority feedback must be one finite, non-negative value per id.
fn check_feedback(ids: &[u64], abs_td: &[f32]) -> Result<()> {
    if ids.len() != abs_td.len() {
        bail!("priority update: {} ids but {} values", ids.len(), abs_td.len());
    }
    if let Some(i) = abs_td.iter().position(|x| !x.is_finite() || *x < 0.0) {
        bail!(
            "priority update: value {i} is {}; |TD| must be finite and >= 0",
            abs_td[i]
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

/// The slots of the ids still held (a batch larger than the ring overwrote its own first ones),
/// paired with their values.
fn held<T: Copy>(buffer: &ReplayBuffer, ids: &[u64], values: &[T]) -> (Vec<usize>, Vec<T>) {
    ids.iter()
        .zip(values)
        .filter(|(id, _)| buffer.holds(**id))
        .map(|(&id, &v)| (buffer.slot_of(id), v))
        .unzip()
}

/// The leaf a new transition gets: the largest priority in the buffer now (1 when none yet), so
/// each is likely to be replayed once before its TD error is known.
fn max_leaf(tree: &SumTree) -> f64 {
    if tree.max() > 0.0 { tree.max() } else { 1.0 }
}

/// The slots of freshly inserted ids still held.
fn inserted_slots(buffer: &ReplayBuffer, ids: Range<u64>) -> Vec<usize> {
    ids.filter(|&id| buffer.holds(id))
        .map(|id| buffer.slot_of(id))
        .collect()
}
