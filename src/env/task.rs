//! The four Gymnasium v4 tasks: names, dimensions and the per-task rules (observation, reward,
//! termination, reset noise), each ported from `gymnasium/envs/mujoco/<task>_v4.py` (Gymnasium 1.4.0).

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::{ant, half_cheetah, hopper, inverted_double_pendulum};

/// Gymnasium's `TimeLimit` for all four v4 tasks.
pub const MAX_EPISODE_STEPS: u32 = 1000;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Task {
    #[serde(rename = "ant-v4")]
    Ant,
    #[serde(rename = "half-cheetah-v4")]
    HalfCheetah,
    #[serde(rename = "hopper-v4")]
    Hopper,
    #[serde(rename = "inverted-double-pendulum-v4")]
    InvertedDoublePendulum,
}

/// Static facts of one task.
#[derive(Clone, Copy, Debug)]
pub struct TaskSpec {
    pub name: &'static str,
    pub gymnasium_id: &'static str,
    pub xml: &'static str,
    pub frame_skip: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Scale of the uniform (qpos) and, where used, normal (qvel) reset noise.
    pub reset_noise: f64,
    /// qvel noise: `true` = `scale * N(0, 1)` (Ant, HalfCheetah, IDP), `false` = `U(-scale, scale)` (Hopper).
    pub normal_qvel_noise: bool,
    /// The largest damping scale the task's simulation stays stable at under random actions
    /// (measured with `deer rollout`: Ant, Euler at 0.01 s, jumps out of its healthy range from x300;
    /// IDP's simulation diverges at x3000; Hopper's body jumps at once at x3000).
    pub max_damping_scale: f64,
    /// Gymnasium's `DEFAULT_CAMERA_CONFIG` of the v4 env (the videos' camera, `env::render`).
    pub camera: CameraConfig,
}

/// A v4 env's `DEFAULT_CAMERA_CONFIG`: the keys it sets on Gymnasium's free camera (the others keep
/// Gymnasium's start: lookat the median geom position, distance the model's extent).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraConfig {
    pub distance: Option<f64>,
    pub lookat: Option<[f64; 3]>,
    pub elevation: Option<f64>,
    /// The body a tracking camera follows (Gymnasium sets it on a free camera, where MuJoCo ignores
    /// it; `--track` uses it).
    pub trackbodyid: Option<i32>,
}

impl Task {
    pub const ALL: [Task; 4] = [
        Task::Ant,
        Task::HalfCheetah,
        Task::Hopper,
        Task::InvertedDoublePendulum,
    ];

    pub fn spec(self) -> &'static TaskSpec {
        match self {
            Task::Ant => &ant::SPEC,
            Task::HalfCheetah => &half_cheetah::SPEC,
            Task::Hopper => &hopper::SPEC,
            Task::InvertedDoublePendulum => &inverted_double_pendulum::SPEC,
        }
    }

    pub fn name(self) -> &'static str {
        self.spec().name
    }

    pub fn names() -> Vec<&'static str> {
        Task::ALL.iter().map(|t| t.name()).collect()
    }

    /// Parse a task name; the error lists the valid ones.
    pub(crate) fn from_name(name: &str) -> Result<Task> {
        match Task::ALL.iter().find(|t| t.name() == name) {
            Some(t) => Ok(*t),
            None => bail!("unknown task '{name}'; valid tasks: {}", Task::names().join(", ")),
        }
    }
}

impl std::str::FromStr for Task {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Task> {
        Task::from_name(s)
    }
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
