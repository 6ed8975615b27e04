//! Experience replay: the ring storage, the exact sum tree and the samplers (uniform, PER, CER,
//! LA3P, and the tree DEER prioritises through), with `[replay]`'s settings.

pub mod config;
pub mod sampler;
pub mod storage;
pub mod sum_tree;

pub use config::{IsNormalisation, La3pConfig, PerConfig, ReplayConfig};
pub use sampler::{
    Built, CriticLoss, DeerSampler, Family, Priorities, Sample, Sampler, SamplerKind, Section, Sections,
    ShareRow, TrainBatch,
};
pub use storage::{Batch, ReplayBuffer, Transitions};
pub use sum_tree::SumTree;
