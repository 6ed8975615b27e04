//! `deer train`: the off-policy loop over the vector env, with run directories and logs.

pub mod budget;
pub(crate) mod is_weights;
pub mod log;
pub(crate) mod logs;
pub(crate) mod replay;
pub mod rows;
pub mod run;
pub(crate) mod share;
pub mod start;
pub(crate) mod state;
pub mod summary;
pub mod tensorboard;
