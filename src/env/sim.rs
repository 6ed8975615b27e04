//! One MuJoCo simulation (its own model and data, so physics can change per copy), with the few
//! views the tasks need and the physics scaling of the non-stationary schedule.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use mujoco_rs::prelude::*;

use super::physics::PhysicsScale;
use super::task::TaskSpec;

/// Where `scripts/setup` puts the MJCF assets; `DEER_ASSETS_DIR` overrides it at run time.
pub(crate) fn assets_dir() -> PathBuf {
    match std::env::var_os("DEER_ASSETS_DIR") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("DEER_DEPS_DIR")).join("assets"),
    }
}

/// Load a task's model, with a message naming the set-up command when the assets are missing.
pub(crate) fn load_model(spec: &TaskSpec) -> Result<MjModel> {
    let path = assets_dir().join(spec.xml);
    if !path.is_file() {
        bail!(
            "MJCF asset {} not found: run `scripts/setup` (it copies the Gymnasium 1.4.0 v4 assets into .deps/)",
            path.display()
        );
    }
    MjModel::from_xml(&path).with_context(|| format!("loading {}", path.display()))
}

/// What the schedule's scales can act on in a task's model: (friction, damping). Friction acts only
/// where two geoms can touch (MuJoCo's filter: one geom's contype against another's conaffinity,
/// or a predefined pair); damping only where some dof has it. Loaded once per task.
pub(crate) fn scales_act(task: super::Task) -> Result<(bool, bool)> {
    static SEEN: std::sync::Mutex<Vec<(super::Task, (bool, bool))>> = std::sync::Mutex::new(Vec::new());
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, a)) = seen.iter().find(|(t, _)| *t == task) {
        return Ok(*a);
    }
    let model = load_model(task.spec())?;
    let (t, a) = (model.geom_contype(), model.geom_conaffinity());
    let touch = model.ffi().npair > 0 || t.iter().any(|&ti| a.iter().any(|&aj| ti & aj != 0));
    let acts = (touch, model.dof_damping().iter().any(|&d| d > 0.0));
    seen.push((task, acts));
    Ok(acts)
}

/// MuJoCo's mjMAXVAL: a state value beyond it counts as diverged.
const MJ_MAX_VAL: f64 = 1e10;

pub struct Sim {
    data: MjData<Box<MjModel>>,
    default_friction: Vec<f64>,
    default_damping: Vec<f64>,
    pub init_qpos: Vec<f64>,
    pub init_qvel: Vec<f64>,
    /// Ant's torso body id (0 elsewhere).
    pub torso_body: usize,
    pub timestep: f64,
    bad_qacc_seen: i32,
}

// SAFETY: a Sim owns its model and data outright; nothing else points into them.
unsafe impl Send for Sim {}

impl Sim {
    pub fn new(model: MjModel) -> Sim {
        let default_friction: Vec<f64> = model.geom_friction().iter().map(|f| f[0]).collect();
        let default_damping = model.dof_damping().to_vec();
        let torso_body = model.name_to_id(MjtObjBase::mjOBJ_BODY, "torso").unwrap_or(0);
        let timestep = model.opt().timestep;
        let data = MjData::new(Box::new(model));
        // Gymnasium's init_qpos / init_qvel are the freshly made data's (qpos0, zeros).
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        Sim {
            data,
            default_friction,
            default_damping,
            init_qpos,
            init_qvel,
            torso_body,
            timestep,
            bad_qacc_seen: 0,
        }
    }

    pub fn nq(&self) -> usize {
        self.init_qpos.len()
    }
    /// The MuJoCo data (the renderer draws from it).
    pub(crate) fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }
    pub(crate) fn nv(&self) -> usize {
        self.init_qvel.len()
    }
    /// Each actuator's `[low, high]` control range (Gymnasium's action space bounds).
    pub(crate) fn ctrl_range(&self) -> Vec<[f64; 2]> {
        self.data.model().actuator_ctrlrange().to_vec()
    }
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }
    pub(crate) fn qfrc_constraint(&self) -> &[f64] {
        self.data.qfrc_constraint()
    }
    pub(crate) fn xipos(&self, body: usize) -> [f64; 3] {
        self.data.xipos()[body]
    }
    pub fn site_xpos(&self, site: usize) -> [f64; 3] {
        self.data.site_xpos()[site]
    }

    /// Gymnasium's `mj_resetData` + `set_state(qpos, qvel)` (which ends with `mj_forward`).
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<()> {
        if qpos.len() != self.nq() || qvel.len() != self.nv() {
            bail!(
                "initial state has {} + {} values; this task needs qpos ({}) then qvel ({})",
                qpos.len(),
                qvel.len(),
                self.nq(),
                self.nv()
            );
        }
        if let Some(i) = qpos.iter().chain(qvel).position(|x| !x.is_finite()) {
            bail!("initial state value {i} is not finite");
        }
        // MuJoCo resets a state beyond its mjMAXVAL (1e10) to the model's default on the next step
        if let Some(i) = qpos.iter().chain(qvel).position(|x| x.abs() > MJ_MAX_VAL) {
            let v = qpos.iter().chain(qvel).nth(i).copied().unwrap_or_default();
            bail!(
                "initial state value {i} = {v:e} is beyond MuJoCo's limit of 1e10 (it would reset the state)"
            );
        }
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.bad_qacc_seen = self.bad_qacc_count();
        Ok(())
    }

    /// How many times MuJoCo has found a bad position, velocity or acceleration (and reset the
    /// state) in this data.
    fn bad_qacc_count(&self) -> i32 {
        let w = self.data.warning();
        [
            MjtWarning::mjWARN_BADQACC,
            MjtWarning::mjWARN_BADQPOS,
            MjtWarning::mjWARN_BADQVEL,
        ]
        .iter()
        .map(|k| w[*k as usize].number)
        .sum()
    }

    /// `data.ctrl[:] = ctrl; mj_step(model, data, nstep=frame_skip)`. An unstable simulation (which
    /// MuJoCo would silently reset) is an error instead.
    pub fn step(&mut self, ctrl: &[f64], frame_skip: usize) -> Result<()> {
        self.data.ctrl_mut().copy_from_slice(ctrl);
        for _ in 0..frame_skip {
            self.data.step();
        }
        let bad = self.bad_qacc_count();
        if bad != self.bad_qacc_seen {
            self.bad_qacc_seen = bad;
            bail!("the simulation became unstable (NaN, Inf or huge acceleration); MuJoCo reset its state");
        }
        Ok(())
    }

    /// Plain `mj_step` (for the raw-speed benchmark).
    pub(crate) fn raw_step(&mut self) {
        self.data.step();
    }
    pub(crate) fn ctrl_mut(&mut self) -> &mut [f64] {
        self.data.ctrl_mut()
    }

    pub(crate) fn friction_damping(&self) -> (Vec<f64>, Vec<f64>) {
        let m = self.data.model();
        (
            m.geom_friction().iter().map(|f| f[0]).collect(),
            m.dof_damping().to_vec(),
        )
    }

    /// Everything the next step depends on, for checkpoints: MuJoCo's full integration state
    /// (`mj_getState(mjSTATE_INTEGRATION)`: time, qpos, qvel, act, warm start, controls, ...) and
    /// the derived positions a reward reads before the next forward pass (body COMs, sites).
    pub fn snapshot(&self) -> Vec<f64> {
        let mut v = self.data.state(MjtState::mjSTATE_INTEGRATION as u32).into_vec();
        v.extend(self.data.xipos().iter().flatten());
        v.extend(self.data.site_xpos().iter().flatten());
        v
    }

    /// Restore a `snapshot` of a copy of the same model (physics scaling is the caller's).
    pub(crate) fn restore(&mut self, snap: &[f64]) -> Result<()> {
        let spec = MjtState::mjSTATE_INTEGRATION as u32;
        let n = self.data.model().state_size(spec);
        let (nb, ns) = (self.data.xipos().len(), self.data.site_xpos().len());
        if snap.len() != n + 3 * (nb + ns) {
            bail!(
                "stored simulator state has {} values, this model needs {}",
                snap.len(),
                n + 3 * (nb + ns)
            );
        }
        self.data
            .set_state(&snap[..n], spec)
            .map_err(|e| anyhow::anyhow!("restoring the simulator state: {e:?}"))?;
        for (d, s) in self.data.xipos_mut().iter_mut().zip(snap[n..].chunks_exact(3)) {
            d.copy_from_slice(s);
        }
        for (d, s) in self
            .data
            .site_xpos_mut()
            .iter_mut()
            .zip(snap[n + 3 * nb..].chunks_exact(3))
        {
            d.copy_from_slice(s);
        }
        self.bad_qacc_seen = self.bad_qacc_count();
        Ok(())
    }

    /// Scale every geom's sliding friction and every dof's damping relative to the model's defaults.
    pub(crate) fn set_physics(&mut self, scale: PhysicsScale) {
        // SAFETY: friction and damping are real-valued model fields MuJoCo allows to change between steps.
        let model = unsafe { self.data.model_mut() };
        for (f, d) in model.geom_friction_mut().iter_mut().zip(&self.default_friction) {
            f[0] = d * scale.friction;
        }
        for (v, d) in model.dof_damping_mut().iter_mut().zip(&self.default_damping) {
            *v = d * scale.damping;
        }
    }
}
