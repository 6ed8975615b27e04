//! Experiments end to end: grids of runs (`grid`), the resumable sweep runner with its Slurm
//! array script (`sweep`).

pub mod grid;
pub mod sweep;
