//! `deer-core`: the layer of `deer` that needs neither burn, wgpu nor MuJoCo. The ring replay
//! storage, the exact sum tree and the samplers (uniform, PER, CER, LA3P, DEER's tree and its
//! mechanism control), DEER's priority rules (Eqs. 15-16 of "Sample Efficient Experience Replay in
//! Non-stationary Environments") and its reward-stream change detector, with the counter-based
//! random numbers and the checksummed checkpoint format they save through. The trainer (`deer`)
//! and the Python package stand on it.

pub mod adapt;
pub mod checkpoint;
pub mod crc;
pub mod files;
pub mod mem;
pub mod replay;
pub mod rng;
