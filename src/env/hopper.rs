//! Hopper-v4 (gymnasium/envs/mujoco/hopper_v4.py, default arguments).
use super::sim::Sim;
use super::task::{CameraConfig, TaskSpec};

pub const SPEC: TaskSpec = TaskSpec {
    name: "hopper-v4",
    gymnasium_id: "Hopper-v4",
    xml: "hopper.xml",
    frame_skip: 4,
    obs_dim: 11,
    act_dim: 3,
    reset_noise: 5e-3,
    normal_qvel_noise: false,
    max_damping_scale: 1000.0,
    camera: CameraConfig {
        distance: Some(3.0),
        lookat: Some([0.0, 0.0, 1.15]),
        elevation: Some(-20.0),
        trackbodyid: Some(2),
    },
};
const CTRL_COST_WEIGHT: f64 = 1e-3;
const HEALTHY_REWARD: f64 = 1.0;
const HEALTHY_STATE: (f64, f64) = (-100.0, 100.0);
const HEALTHY_Z_MIN: f64 = 0.7;
const HEALTHY_ANGLE: (f64, f64) = (-0.2, 0.2);

/// `qpos[1:]` then `clip(qvel, -10, 10)`.
pub(crate) fn observe(sim: &Sim, out: &mut [f64]) {
    let (qpos, qvel) = (sim.qpos(), sim.qvel());
    out[..5].copy_from_slice(&qpos[1..]);
    for (o, v) in out[5..].iter_mut().zip(qvel) {
        *o = v.clamp(-10.0, 10.0);
    }
}

pub(crate) fn pre_step(sim: &Sim) -> [f64; 2] {
    [sim.qpos()[0], 0.0]
}

/// Gymnasium's `HopperEnv.is_healthy` on a state (qpos, qvel): `qpos[2:]` and `qvel` inside the
/// open state range, `z = qpos[1]` above the open z bound, `angle = qpos[2]` inside the open range.
pub fn is_healthy(qpos: &[f64], qvel: &[f64]) -> bool {
    let (z, angle) = (qpos[1], qpos[2]);
    let in_range = |x: &f64| HEALTHY_STATE.0 < *x && *x < HEALTHY_STATE.1;
    let healthy_state = qpos[2..].iter().all(in_range) && qvel.iter().all(in_range);
    let healthy_z = HEALTHY_Z_MIN < z && z < f64::INFINITY;
    let healthy_angle = HEALTHY_ANGLE.0 < angle && angle < HEALTHY_ANGLE.1;
    healthy_state && healthy_z && healthy_angle
}

/// Reward `forward + healthy - ctrl_cost` and `terminated = !is_healthy`.
pub fn reward(sim: &Sim, before: [f64; 2], action: &[f64], dt: f64) -> (f64, bool) {
    let x_velocity = (sim.qpos()[0] - before[0]) / dt;
    let ctrl_cost = CTRL_COST_WEIGHT * action.iter().map(|a| a * a).sum::<f64>();
    // `healthy_reward` is paid whatever the state since terminate_when_unhealthy is true.
    let reward = (x_velocity + HEALTHY_REWARD) - ctrl_cost;
    (reward, !is_healthy(sim.qpos(), sim.qvel()))
}
