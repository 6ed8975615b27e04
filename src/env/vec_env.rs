//! N copies of one task stepped in parallel on worker threads, with auto-reset and the physics schedule.
//!
//! Each copy owns its model (so physics can change per copy) and its random stream `(seed, copy)`,
//! so results are identical for a given seed whatever the thread count.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};

use super::pool::Pool;
use super::{Env, PhysicsSchedule, Task, TaskSpec, sim};
use crate::env::physics::ApplyMode;
use crate::rng::Rng;

/// A finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeEnd {
    pub env_id: usize,
    pub ret: f64,
    pub len: u32,
    /// The physics phase the episode ran under (its last step's, under `apply = "immediate"`).
    pub phase: u32,
}

/// The result of one vector step, as contiguous arrays (copy-major).
#[derive(Clone, Debug, Default)]
pub struct StepBatch {
    /// The true next observation of each transition: the final observation where an episode ended
    /// (before the auto-reset), so truncated transitions can bootstrap from it.
    pub next_obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// The physics phase each transition was simulated under (0 before the first change).
    pub phase: Vec<u32>,
    pub episodes: Vec<EpisodeEnd>,
}

struct Slot {
    env: Env,
    rng: Rng,
    phase: usize,
    ep_return: f64,
    ep_len: u32,
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    action: Vec<f64>,
    result: Option<Result<SlotStep>>,
    /// Wall time of this copy's last step (for the claim order).
    cost_ns: u64,
}

struct StepCtx<'a> {
    schedule: &'a PhysicsSchedule,
    /// The phase in force for this step (immediate mode) and after it (for copies that reset).
    now: usize,
    after: usize,
    immediate: bool,
}

fn step_slot(slot: &mut Slot, a: &[f32], id: usize, ctx: &StepCtx) -> Result<SlotStep> {
    if ctx.immediate && slot.phase != ctx.now {
        slot.phase = ctx.now;
        slot.env.set_physics(ctx.schedule.scale(ctx.now));
    }
    for (d, &s) in slot.action.iter_mut().zip(a) {
        *d = s as f64;
    }
    let o = slot.env.step(&slot.action).with_context(|| format!("env {id}"))?;
    let phase = slot.phase;
    slot.ep_return += o.reward;
    slot.ep_len += 1;
    slot.env.observe(&mut slot.next_obs);
    let mut episode = None;
    if o.terminated || o.truncated {
        episode = Some(EpisodeEnd {
            env_id: id,
            ret: slot.ep_return,
            len: slot.ep_len,
            phase: phase as u32,
        });
        slot.ep_return = 0.0;
        slot.ep_len = 0;
        if slot.phase != ctx.after {
            slot.phase = ctx.after;
            slot.env.set_physics(ctx.schedule.scale(ctx.after));
        }
        slot.env.reset(&mut slot.rng);
        slot.env.observe(&mut slot.obs);
    } else {
        slot.obs.copy_from_slice(&slot.next_obs);
    }
    Ok(SlotStep {
        reward: o.reward,
        terminated: o.terminated,
        truncated: o.truncated,
        phase,
        episode,
    })
}

struct SlotStep {
    reward: f64,
    terminated: bool,
    truncated: bool,
    phase: usize,
    episode: Option<EpisodeEnd>,
}

pub struct VecEnv {
    pub task: Task,
    spec: &'static TaskSpec,
    slots: Vec<Slot>,
    pool: Pool,
    schedule: PhysicsSchedule,
    global_step: u64,
    obs: Vec<f32>,
    /// The order copies are claimed in (longest last step first).
    order: Vec<usize>,
}

impl VecEnv {
    /// `num_envs` copies of `task`, seeded from `seed`, stepped on `threads` threads (0 = all cores).
    pub fn new(
        task: Task,
        num_envs: usize,
        seed: u64,
        threads: usize,
        schedule: PhysicsSchedule,
    ) -> Result<VecEnv> {
        if num_envs == 0 {
            bail!("env.num_envs must be at least 1");
        }
        let spec = task.spec();
        let model = sim::load_model(spec)?;
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        let pool = Pool::new(threads.min(num_envs)).context("starting the env worker threads")?;
        let phase = schedule.phase_at(0);
        let slots = (0..num_envs)
            .map(|i| {
                let mut env = Env::from_model(task, model.clone());
                env.set_physics(schedule.scale(phase));
                let mut rng = Rng::new(seed, crate::rng::streams::ENV + i as u64);
                env.reset(&mut rng);
                let obs = env.observation();
                Slot {
                    env,
                    rng,
                    phase,
                    ep_return: 0.0,
                    ep_len: 0,
                    next_obs: obs.clone(),
                    obs,
                    action: vec![0.0; spec.act_dim],
                    result: None,
                    cost_ns: 0,
                }
            })
            .collect::<Vec<_>>();
        let mut v = VecEnv {
            task,
            spec,
            slots,
            pool,
            schedule,
            global_step: 0,
            obs: Vec::new(),
            order: (0..num_envs).collect(),
        };
        v.gather_obs();
        Ok(v)
    }

    pub fn num_envs(&self) -> usize {
        self.slots.len()
    }
    pub fn spec(&self) -> &'static TaskSpec {
        self.spec
    }
    pub fn threads(&self) -> usize {
        self.pool.threads()
    }
    /// Env steps taken so far, summed over copies.
    pub fn global_step(&self) -> u64 {
        self.global_step
    }
    /// The current observations (after any auto-reset), `num_envs * obs_dim`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    /// The physics phase each copy is running now.
    pub fn phases(&self) -> Vec<u32> {
        self.slots.iter().map(|s| s.phase as u32).collect()
    }
    /// The newest physics phase any copy runs now.
    pub(crate) fn max_phase(&self) -> u32 {
        self.slots.iter().map(|s| s.phase as u32).max().unwrap_or(0)
    }
    /// The physics scale copy `i` runs under now.
    pub fn physics(&self, i: usize) -> super::PhysicsScale {
        self.slots[i].env.physics()
    }
    /// The model values copy `i` simulates with now: (each geom's sliding friction, each dof's damping).
    pub fn model_friction_damping(&self, i: usize) -> (Vec<f64>, Vec<f64>) {
        self.slots[i].env.model_friction_damping()
    }
    pub fn schedule(&self) -> &PhysicsSchedule {
        &self.schedule
    }

    /// Store every copy's simulator, episode counters, phase, random stream and observation, and
    /// the global step (checkpoints). Physics scaling is restored from the phase.
    pub fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        w.array(&format!("{prefix}.global_step"), &[self.global_step]);
        for (i, s) in self.slots.iter().enumerate() {
            let (sim, elapsed) = s.env.snapshot();
            w.array(&format!("{prefix}.{i}.sim"), &sim);
            w.array(&format!("{prefix}.{i}.obs"), &s.obs);
            w.array(&format!("{prefix}.{i}.rng"), &s.rng.state());
            w.array(&format!("{prefix}.{i}.ep_return"), &[s.ep_return]);
            w.array(
                &format!("{prefix}.{i}.counters"),
                &[elapsed as u64, s.ep_len as u64, s.phase as u64],
            );
        }
    }

    /// Restore what `save` stored into a vector env of the same task, copies and schedule.
    pub fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        [self.global_step] = r.fixed(&format!("{prefix}.global_step"))?;
        let phases = self.schedule.changes.len() + 1;
        for (i, s) in self.slots.iter_mut().enumerate() {
            let [elapsed, ep_len, phase]: [u64; 3] = r.fixed(&format!("{prefix}.{i}.counters"))?;
            if phase as usize >= phases {
                bail!("env {i}: stored physics phase {phase}, but the schedule has {phases} phases");
            }
            s.phase = phase as usize;
            s.env.set_physics(self.schedule.scale(s.phase));
            s.env
                .restore(&r.array::<f64>(&format!("{prefix}.{i}.sim"))?, elapsed as u32)
                .with_context(|| format!("env {i}"))?;
            r.array_into(&format!("{prefix}.{i}.obs"), &mut s.obs)?;
            s.rng = Rng::from_state(r.fixed(&format!("{prefix}.{i}.rng"))?);
            [s.ep_return] = r.fixed(&format!("{prefix}.{i}.ep_return"))?;
            s.ep_len = ep_len as u32;
        }
        self.gather_obs();
        Ok(())
    }

    fn gather_obs(&mut self) {
        self.obs.clear();
        for s in &self.slots {
            self.obs.extend(s.obs.iter().map(|&x| x as f32));
        }
    }

    /// Step every copy with `actions` (`num_envs * act_dim`, copy-major). Bad actions are an error
    /// before any copy moves.
    pub fn step(&mut self, actions: &[f32], out: &mut StepBatch) -> Result<()> {
        let (n, act_dim, obs_dim) = (self.slots.len(), self.spec.act_dim, self.spec.obs_dim);
        if actions.len() != n * act_dim {
            bail!(
                "{}: got {} action values for {n} envs x {act_dim} action dims = {}",
                self.spec.name,
                actions.len(),
                n * act_dim
            );
        }
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            bail!(
                "{}: action of env {} (dim {}) is {}, not finite",
                self.spec.name,
                i / act_dim,
                i % act_dim,
                actions[i]
            );
        }
        let ctx = StepCtx {
            schedule: &self.schedule,
            now: self.schedule.phase_at(self.global_step),
            after: self.schedule.phase_at(self.global_step + n as u64),
            immediate: self.schedule.apply == ApplyMode::Immediate,
        };
        // Every part claims copies one at a time from a shared counter, so a part that drew cheap
        // copies (few contacts) takes more of them; each copy is claimed exactly once. Claims go
        // longest-first by each copy's last step time (costs change slowly), which keeps the last
        // claim short. The order changes nothing in the results: copies are independent.
        if self.pool.threads() > 1 {
            let slots = &self.slots;
            self.order
                .sort_by(|&a, &b| slots[b].cost_ns.cmp(&slots[a].cost_ns));
        }
        let next = AtomicUsize::new(0);
        // each slot behind its own lock: a part claims copy `order[k]` and locks only it, so the
        // locks are never contended while `order` is a permutation (and stay sound if it were not)
        let slots: Vec<Mutex<&mut Slot>> = self.slots.iter_mut().map(Mutex::new).collect();
        let order = &self.order;
        self.pool.run(&|_part| {
            loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= n {
                    break;
                }
                let i = order[k];
                let mut guard = slots[i].lock().unwrap_or_else(|p| p.into_inner());
                let slot = &mut **guard;
                let t = std::time::Instant::now();
                slot.result = Some(step_slot(slot, &actions[i * act_dim..(i + 1) * act_dim], i, &ctx));
                slot.cost_ns = t.elapsed().as_nanos() as u64;
            }
        });
        self.global_step += n as u64;
        out.next_obs.clear();
        out.reward.clear();
        out.terminated.clear();
        out.truncated.clear();
        out.phase.clear();
        out.episodes.clear();
        out.next_obs.reserve(n * obs_dim);
        for slot in self.slots.iter_mut() {
            let r = slot.result.take().expect("every slot was stepped")?;
            out.next_obs.extend(slot.next_obs.iter().map(|&x| x as f32));
            out.reward.push(r.reward as f32);
            out.terminated.push(r.terminated);
            out.truncated.push(r.truncated);
            out.phase.push(r.phase as u32);
            out.episodes.extend(r.episode);
        }
        self.gather_obs();
        Ok(())
    }
}
