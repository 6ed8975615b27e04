//! HalfCheetah-v4 (gymnasium/envs/mujoco/half_cheetah_v4.py, default arguments).
use super::sim::Sim;
use super::task::{CameraConfig, TaskSpec};

pub const SPEC: TaskSpec = TaskSpec {
    name: "half-cheetah-v4",
    gymnasium_id: "HalfCheetah-v4",
    xml: "half_cheetah.xml",
    frame_skip: 5,
    obs_dim: 17,
    act_dim: 6,
    reset_noise: 0.1,
    normal_qvel_noise: true,
    max_damping_scale: 1000.0,
    camera: CameraConfig {
        distance: Some(4.0),
        lookat: None,
        elevation: None,
        trackbodyid: None,
    },
};
const CTRL_COST_WEIGHT: f64 = 0.1;

/// `qpos[1:]` then `qvel`.
pub(crate) fn observe(sim: &Sim, out: &mut [f64]) {
    out[..8].copy_from_slice(&sim.qpos()[1..]);
    out[8..].copy_from_slice(sim.qvel());
}

pub(crate) fn pre_step(sim: &Sim) -> [f64; 2] {
    [sim.qpos()[0], 0.0]
}

/// Reward `forward - ctrl_cost`; never terminates (only truncation).
pub fn reward(sim: &Sim, before: [f64; 2], action: &[f64], dt: f64) -> (f64, bool) {
    let x_velocity = (sim.qpos()[0] - before[0]) / dt;
    let ctrl_cost = CTRL_COST_WEIGHT * action.iter().map(|a| a * a).sum::<f64>();
    (x_velocity - ctrl_cost, false)
}
