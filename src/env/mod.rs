//! Environments: the four Gymnasium v4 MuJoCo tasks, the non-stationary physics schedule and the
//! parallel vector env.

pub mod ant;
pub mod half_cheetah;
pub mod hopper;
pub mod inverted_double_pendulum;
pub mod physics;
pub mod pool;
pub mod render;
pub mod sim;
pub mod task;
pub mod vec_env;

use anyhow::{Result, bail};

pub use physics::{ApplyMode, PhysicsChange, PhysicsScale, PhysicsSchedule};
use sim::Sim;
pub use task::{MAX_EPISODE_STEPS, Task, TaskSpec};
pub use vec_env::{StepBatch, VecEnv};

use crate::rng::Rng;

/// What one env step reports besides the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub reward: f64,
    pub terminated: bool,
    /// Gymnasium's TimeLimit: true on an episode's 1000th step (even when it also terminated).
    pub truncated: bool,
}

/// One copy of a task, equal to `gymnasium.make("<Task>-v4")` (TimeLimit included).
pub struct Env {
    pub task: Task,
    spec: &'static TaskSpec,
    sim: Sim,
    dt: f64,
    elapsed: u32,
    physics: PhysicsScale,
}

impl Env {
    pub fn new(task: Task) -> Result<Env> {
        let spec = task.spec();
        Ok(Env::from_model(task, sim::load_model(spec)?))
    }

    /// A copy from an already loaded model (the vector env loads the file once and clones it).
    pub(crate) fn from_model(task: Task, model: mujoco_rs::prelude::MjModel) -> Env {
        let spec = task.spec();
        let sim = Sim::new(model);
        let dt = sim.timestep * spec.frame_skip as f64;
        let mut env = Env {
            task,
            spec,
            sim,
            dt,
            elapsed: 0,
            physics: PhysicsScale::DEFAULT,
        };
        let (q, v) = (env.sim.init_qpos.clone(), env.sim.init_qvel.clone());
        env.sim
            .reset_to(&q, &v)
            .expect("the model's own initial state is valid");
        env
    }

    pub fn spec(&self) -> &'static TaskSpec {
        self.spec
    }
    /// Frames per second at the env's real-time rate: 1 / (frame_skip * timestep), Gymnasium's
    /// `render_fps`.
    pub fn real_time_fps(&self) -> f64 {
        1.0 / self.dt
    }
    pub(crate) fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }
    pub fn nq(&self) -> usize {
        self.sim.nq()
    }
    pub(crate) fn nv(&self) -> usize {
        self.sim.nv()
    }
    /// The action space bounds, one `[low, high]` per action dim.
    pub fn action_bounds(&self) -> Vec<[f64; 2]> {
        self.sim.ctrl_range()
    }
    pub fn physics(&self) -> PhysicsScale {
        self.physics
    }
    pub fn qpos(&self) -> &[f64] {
        self.sim.qpos()
    }
    pub fn qvel(&self) -> &[f64] {
        self.sim.qvel()
    }
    /// A site's world position (InvertedDoublePendulum's tip is site 0).
    pub fn site_xpos(&self, site: usize) -> [f64; 3] {
        self.sim.site_xpos(site)
    }

    /// The values in the model now: each geom's sliding friction, each dof's damping.
    pub fn model_friction_damping(&self) -> (Vec<f64>, Vec<f64>) {
        self.sim.friction_damping()
    }

    pub fn set_physics(&mut self, scale: PhysicsScale) {
        self.physics = scale;
        self.sim.set_physics(scale);
    }

    /// The simulator state and the episode's step count (for checkpoints; see `Sim::snapshot`).
    pub fn snapshot(&self) -> (Vec<f64>, u32) {
        (self.sim.snapshot(), self.elapsed)
    }
    pub(crate) fn restore(&mut self, snap: &[f64], elapsed: u32) -> Result<()> {
        self.sim.restore(snap)?;
        self.elapsed = elapsed;
        Ok(())
    }

    /// Start an episode from an exact state (`reset` then `set_state(qpos, qvel)` in Gymnasium).
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<()> {
        self.sim.reset_to(qpos, qvel)?;
        self.elapsed = 0;
        Ok(())
    }

    /// Gymnasium's `reset_model`: `init_qpos + U(-s, s)`, and `init_qvel + s N(0, 1)` or `+ U(-s, s)`.
    pub fn reset(&mut self, rng: &mut Rng) {
        let s = self.spec.reset_noise;
        let qpos: Vec<f64> = self
            .sim
            .init_qpos
            .iter()
            .map(|q| q + rng.uniform_range(-s, s))
            .collect();
        let qvel: Vec<f64> = if self.spec.normal_qvel_noise {
            self.sim.init_qvel.iter().map(|v| v + s * rng.normal()).collect()
        } else {
            self.sim
                .init_qvel
                .iter()
                .map(|v| v + rng.uniform_range(-s, s))
                .collect()
        };
        self.reset_to(&qpos, &qvel).expect("reset noise is finite");
    }

    /// Write the current observation (`obs_dim` values, float64 as in Gymnasium).
    pub(crate) fn observe(&self, out: &mut [f64]) {
        debug_assert_eq!(out.len(), self.spec.obs_dim);
        match self.task {
            Task::Ant => ant::observe(&self.sim, out),
            Task::HalfCheetah => half_cheetah::observe(&self.sim, out),
            Task::Hopper => hopper::observe(&self.sim, out),
            Task::InvertedDoublePendulum => inverted_double_pendulum::observe(&self.sim, out),
        }
    }

    pub fn observation(&self) -> Vec<f64> {
        let mut o = vec![0.0; self.spec.obs_dim];
        self.observe(&mut o);
        o
    }

    /// Check an action: the task's width, every value finite.
    pub(crate) fn check_action(&self, action: &[f64]) -> Result<()> {
        if action.len() != self.spec.act_dim {
            bail!(
                "{}: action has {} values, expected {}",
                self.spec.name,
                action.len(),
                self.spec.act_dim
            );
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            bail!("{}: action[{i}] = {} is not finite", self.spec.name, action[i]);
        }
        Ok(())
    }

    /// One Gymnasium `step(action)`: frame_skip MuJoCo steps, then reward, termination, truncation.
    pub fn step(&mut self, action: &[f64]) -> Result<StepOutcome> {
        self.check_action(action)?;
        let before = match self.task {
            Task::Ant => ant::pre_step(&self.sim),
            Task::HalfCheetah => half_cheetah::pre_step(&self.sim),
            Task::Hopper => hopper::pre_step(&self.sim),
            Task::InvertedDoublePendulum => inverted_double_pendulum::pre_step(&self.sim),
        };
        self.sim.step(action, self.spec.frame_skip)?;
        let (reward, terminated) = match self.task {
            Task::Ant => ant::reward(&self.sim, before, action, self.dt),
            Task::HalfCheetah => half_cheetah::reward(&self.sim, before, action, self.dt),
            Task::Hopper => hopper::reward(&self.sim, before, action, self.dt),
            Task::InvertedDoublePendulum => {
                inverted_double_pendulum::reward(&self.sim, before, action, self.dt)
            }
        };
        if !reward.is_finite() {
            bail!(
                "{}: the reward is {reward} (the action {action:?} is too large for the control cost)",
                self.spec.name
            );
        }
        self.elapsed += 1;
        let truncated = self.elapsed >= MAX_EPISODE_STEPS;
        Ok(StepOutcome {
            reward,
            terminated,
            truncated,
        })
    }

    /// Whether the current state ends the episode (the task's termination rule, without stepping).
    pub(crate) fn terminated_now(&self) -> bool {
        let z = [0.0; 2];
        match self.task {
            Task::Ant => ant::reward(&self.sim, z, &[], self.dt).1,
            Task::HalfCheetah => false,
            Task::Hopper => hopper::reward(&self.sim, z, &[], self.dt).1,
            Task::InvertedDoublePendulum => inverted_double_pendulum::reward(&self.sim, z, &[], self.dt).1,
        }
    }

    /// Plain `mj_step`s with the given control (for the raw-speed benchmark).
    pub(crate) fn raw_steps(&mut self, ctrl: &[f64], n: usize) {
        self.sim.ctrl_mut().copy_from_slice(ctrl);
        for _ in 0..n {
            self.sim.raw_step();
        }
    }
}

/// Uniform random actions within the task's bounds: `rows` vector steps of `envs * act_dim`.
pub fn random_actions(env: &Env, envs: usize, rows: usize, rng: &mut Rng) -> Vec<Vec<f32>> {
    let b = env.action_bounds();
    (0..rows)
        .map(|_| {
            (0..envs)
                .flat_map(|_| {
                    b.iter()
                        .map(|[l, h]| rng.uniform_range(*l, *h) as f32)
                        .collect::<Vec<_>>()
                })
                .collect()
        })
        .collect()
}
