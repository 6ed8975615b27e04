//! Ant-v4 (gymnasium/envs/mujoco/ant_v4.py, default arguments: contact forces off).
use super::sim::Sim;
use super::task::{CameraConfig, TaskSpec};

pub const SPEC: TaskSpec = TaskSpec {
    name: "ant-v4",
    gymnasium_id: "Ant-v4",
    xml: "ant.xml",
    frame_skip: 5,
    obs_dim: 27,
    act_dim: 8,
    reset_noise: 0.1,
    normal_qvel_noise: true,
    max_damping_scale: 200.0,
    camera: CameraConfig {
        distance: Some(4.0),
        lookat: None,
        elevation: None,
        trackbodyid: None,
    },
};
const CTRL_COST_WEIGHT: f64 = 0.5;
const HEALTHY_REWARD: f64 = 1.0;
const HEALTHY_Z: (f64, f64) = (0.2, 1.0);

/// `qpos[2:]` then `qvel`.
pub(crate) fn observe(sim: &Sim, out: &mut [f64]) {
    out[..13].copy_from_slice(&sim.qpos()[2..]);
    out[13..].copy_from_slice(sim.qvel());
}

/// The torso's centre of mass (`data.body("torso").xipos[:2]`).
pub(crate) fn pre_step(sim: &Sim) -> [f64; 2] {
    let c = sim.xipos(sim.torso_body);
    [c[0], c[1]]
}

/// Gymnasium's `AntEnv.is_healthy` on a state (qpos, qvel): every value finite and the torso's
/// `z = qpos[2]` inside the closed healthy range.
pub fn is_healthy(qpos: &[f64], qvel: &[f64]) -> bool {
    let finite = qpos.iter().chain(qvel).all(|x| x.is_finite());
    let z = qpos[2];
    finite && HEALTHY_Z.0 <= z && z <= HEALTHY_Z.1
}

/// Reward `x_velocity + healthy - ctrl_cost` and `terminated = !is_healthy`.
pub fn reward(sim: &Sim, before: [f64; 2], action: &[f64], dt: f64) -> (f64, bool) {
    let x_velocity = (sim.xipos(sim.torso_body)[0] - before[0]) / dt;
    let ctrl_cost = CTRL_COST_WEIGHT * action.iter().map(|a| a * a).sum::<f64>();
    let reward = (x_velocity + HEALTHY_REWARD) - ctrl_cost;
    (reward, !is_healthy(sim.qpos(), sim.qvel()))
}
