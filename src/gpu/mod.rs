//! The WGSL priority sweep through `wgpu` directly (its own device, not burn's): adapter choice and
//! limits (`context`), and the GPU-resident buffer mirror with the fused sweep pipeline (`sweep`).

pub mod context;
pub mod sweep;

pub use context::{GpuContext, PriorityBackend};
pub use sweep::{GpuSweep, GpuSweepOptions, SweepTiming};
