//! Experience replay: the ring storage, the exact sum tree and the samplers (uniform, PER, CER, LA3P).

pub mod sampler;
pub mod storage;
pub mod sum_tree;

pub use sampler::{
    CriticLoss, DeerVariant, La3pConfig, PerConfig, ReplayConfig, Sample, Sampler, SamplerKind, TrainBatch,
};
pub use storage::{Batch, ReplayBuffer, Transitions};
pub use sum_tree::SumTree;
