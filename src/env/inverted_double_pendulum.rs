//! InvertedDoublePendulum-v4 (gymnasium/envs/mujoco/inverted_double_pendulum_v4.py).
use super::sim::Sim;
use super::task::{CameraConfig, TaskSpec};

pub const SPEC: TaskSpec = TaskSpec {
    name: "inverted-double-pendulum-v4",
    gymnasium_id: "InvertedDoublePendulum-v4",
    xml: "inverted_double_pendulum.xml",
    frame_skip: 5,
    obs_dim: 11,
    act_dim: 1,
    reset_noise: 0.1,
    normal_qvel_noise: true,
    max_damping_scale: 1000.0,
    camera: CameraConfig {
        distance: Some(4.1225),
        lookat: Some([0.0, 0.0, 0.12250000000000005]),
        elevation: None,
        trackbodyid: Some(0),
    },
};

/// `qpos[:1], sin(qpos[1:]), cos(qpos[1:]), clip(qvel, -10, 10), clip(qfrc_constraint, -10, 10)`.
pub(crate) fn observe(sim: &Sim, out: &mut [f64]) {
    let (qpos, qvel, qfrc) = (sim.qpos(), sim.qvel(), sim.qfrc_constraint());
    out[0] = qpos[0];
    out[1] = qpos[1].sin();
    out[2] = qpos[2].sin();
    out[3] = qpos[1].cos();
    out[4] = qpos[2].cos();
    for i in 0..3 {
        out[5 + i] = qvel[i].clamp(-10.0, 10.0);
        out[8 + i] = qfrc[i].clamp(-10.0, 10.0);
    }
}

pub(crate) fn pre_step(_sim: &Sim) -> [f64; 2] {
    [0.0, 0.0]
}

/// Reward `10 - dist_penalty - vel_penalty` from the tip site; `terminated = y <= 1`.
pub fn reward(sim: &Sim, _before: [f64; 2], _action: &[f64], _dt: f64) -> (f64, bool) {
    let tip = sim.site_xpos(0);
    let (x, y) = (tip[0], tip[2]);
    let dist_penalty = 0.01 * x * x + (y - 2.0) * (y - 2.0);
    let (v1, v2) = (sim.qvel()[1], sim.qvel()[2]);
    let vel_penalty = 1e-3 * v1 * v1 + 5e-3 * v2 * v2;
    let alive_bonus = 10.0;
    (alive_bonus - dist_penalty - vel_penalty, y <= 1.0)
}
