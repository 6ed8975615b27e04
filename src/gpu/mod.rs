//! The WGSL priority refresh through `wgpu` directly (its own device, not burn's): adapter choice and
//! limits (`context`), and the GPU-resident buffer mirror with the fused refresh pipeline (`refresh`).

pub mod context;
mod packing;
pub mod refresh;

pub use context::{GpuContext, PriorityBackend};
pub use refresh::{GpuRefresh, GpuRefreshOptions, RefreshTiming};
