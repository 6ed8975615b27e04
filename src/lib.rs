//! `deer`: a vectorised off-policy trainer implementing "Sample Efficient Experience Replay in
//! Non-stationary Environments" (DEER), with the four Gymnasium v4 MuJoCo tasks ported to Rust.
//!
//! Data flow: env -> collector -> buffer -> sampler/priorities -> agent -> logs/report.

pub mod adapt;
// the burn-free core (crates/deer-core), under the names the rest of the crate uses
pub use deer_core::{checkpoint, crc, files, mem, replay, rng};
pub mod agent;
pub mod bench;
pub mod collect;
pub mod config;
pub mod config_docs;
pub mod csvio;
pub mod env;
pub mod eval;
pub mod experiments;
pub mod gpu;
pub mod lock;
pub mod provenance;
pub mod report;
pub mod rollout;
pub mod roofline;
pub mod run_dir;
pub mod signals;
pub mod train;
pub mod video;
