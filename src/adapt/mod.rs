//! DEER (paper section 2): the reward-stream change detector, critic snapshots, DoE and the hybrid
//! priorities, and the whole-buffer priority refresh, as one component the training loop calls
//! through a few hooks (`on_insert`, `on_reward`, `after_update`, `after_step`).
//!
//! With N env copies the detector watches one stream: the mean reward of the N copies at each
//! vector step (one value per vector step; with one copy, the raw reward stream). Averaging N
//! independent copies cuts the noise variance by N, so a fixed threshold sees smaller shifts; stream
//! index j is global step origin + j * N. The stream starts when learning does (the random-action
//! warm-up is another policy: its end would be a change point of its own).
//!
//! What DEER holds per buffer slot (reset when the slot is overwritten): the latest |TD| (from the
//! slot's last trained batch or refresh), its DoE, and the snapshot's min(Q1s, Q2s)(s, a), which
//! never changes once computed (the snapshot is frozen). A trained batch's DoE is therefore exact at
//! no extra network cost: |min(Q1, Q2)(s, a) of the critic step - the stored snapshot value|.

// the detector, its calibration and classifier and the priority rules live in deer-core
pub use deer_core::adapt::{calibration, classifier, detector, priority};
pub mod refresh;
pub mod snapshots;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use crate::agent::nets::TwinCritic;
use crate::agent::{Agent, UpdateStats};
use crate::checkpoint::{Reader, Writer};
use crate::replay::{Batch, Priorities, ReplayBuffer, TrainBatch};
use detector::{Detector, DetectorConfig, ScorePoint};
pub use priority::Variant;
use refresh::{CpuRefresh, PriorityParams, RefreshBackend, RefreshOutput};
use snapshots::CriticRing;

/// Which critic is Q_{i-1} of Eq. 10 (`[replay.deer] snapshot`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SnapshotAt {
    /// The critic at the declared change point t - m (the paper's "Q-function at time step
    /// T_{i-1}"), kept in a ring of copies on the scoring cadence.
    #[default]
    ChangePoint,
    /// The critic when the change is declared, m rewards later (extension: it has already seen m
    /// rewards of post-change data).
    Declaration,
}

/// What Eqs. 15-16's sigmoids see (`[replay.deer] scale`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SigmoidScale {
    /// The raw DoE and |TD| (the paper's rule).
    #[default]
    None,
    /// Extension: DoE / s and |TD| / s with s the median |TD| of the buffer, measured at every
    /// whole-buffer refresh (so at each declaration, whose refresh runs at once), without knowing
    /// the change.
    MedianTd,
}

/// `[replay.deer]`: the detector and the priority refresh (Eqs. 17-18 use `replay.per.alpha` and
/// `replay.per.beta_*`, as PER).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeerConfig {
    pub detector: DetectorConfig,
    /// Which critic the snapshot Q_{i-1} is (see `SnapshotAt`).
    pub snapshot: SnapshotAt,
    /// What Eqs. 15-16's sigmoids see (see `SigmoidScale`).
    pub scale: SigmoidScale,
    /// Extension: recompute every transition's |TD| and DoE (a full refresh) every this many env
    /// steps once learning has started, and at once after each change point.
    pub priority_refresh_every: u64,
    /// Transitions per forward pass in a refresh.
    pub refresh_chunk: usize,
    /// Added to every priority so none is 0.
    pub eps: f64,
    /// At the first vector step at or after each of these env steps, write every held
    /// transition's leaf, |TD| and DoE as the sampler holds them (`priorities/step_<N>.csv`, the
    /// paper's Fig. 7). Logging never changes the run.
    pub priority_log_steps: Vec<u64>,
    /// The same log at these many env steps after each declared change (0: at the declaration's
    /// step, after its refresh), e.g. `[0, 5000]`.
    pub priority_log_after_change: Vec<u64>,
    /// Add what a fresh refresh would give at those steps (computed and discarded).
    pub priority_log_fresh: bool,
    /// Extension (the evidence study's arm "DEER told the true change point"): the change points
    /// are the schedule's (`env.changes`' at_step), declared at the first vector step that holds a
    /// post-change transition, with the critic of that moment as the snapshot and a refresh at once;
    /// the detector keeps scoring (its declarations are logged, not used) and its score still weighs
    /// Eq. 16. With no change scheduled there is nothing to tell: DEER as it is. Written only when
    /// set.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub oracle: bool,
}

impl Default for DeerConfig {
    fn default() -> Self {
        DeerConfig {
            detector: DetectorConfig::default(),
            snapshot: SnapshotAt::default(),
            scale: SigmoidScale::default(),
            priority_refresh_every: 20_000,
            refresh_chunk: 4096,
            eps: 1e-6,
            priority_log_steps: Vec::new(),
            priority_log_after_change: Vec::new(),
            priority_log_fresh: false,
            oracle: false,
        }
    }
}

impl DeerConfig {
    pub fn validate(&self) -> Result<()> {
        self.detector.validate("replay.deer.detector.")?;
        if self.priority_refresh_every == 0 {
            bail!("replay.deer.priority_refresh_every must be at least 1");
        }
        if self.refresh_chunk == 0 {
            bail!("replay.deer.refresh_chunk must be at least 1");
        }
        if !(self.eps > 0.0 && self.eps.is_finite()) {
            bail!("replay.deer.eps = {} must be > 0", self.eps);
        }
        Ok(())
    }
}

/// A priority log due at the end of a vector step (`priority_log_steps`,
/// `priority_log_after_change`): its step, and a fresh refresh's figures (`priority_log_fresh`).
pub struct DueLog {
    pub step: u64,
    fresh: Option<RefreshOutput>,
}

/// What the detector said at one vector step.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub point: ScorePoint,
    /// The change point as a global env step (stream index t - m times the copies).
    pub change_step: Option<u64>,
    /// Eq. 16's weight after this score.
    pub weight: f64,
}

/// Where DEER's time went (wall seconds).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct DeerTimes {
    pub detector: f64,
    pub batch_priorities: f64,
    pub refreshes: f64,
    /// Leaves recomputed from the caches when the score changed.
    pub leaves: f64,
}

/// The small part of DEER's state (JSON in checkpoints).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Clock {
    detector: Detector,
    /// The newest change point (global env step); transitions inserted at or before it are pre-change.
    boundary: Option<u64>,
    /// Every change point declared so far, and the global step of each declaration.
    changes: Vec<u64>,
    declared_at: Vec<u64>,
    next_refresh: u64,
    /// The global step just before the stream's first reward.
    origin: Option<u64>,
    /// Indices into `priority_log_steps` already written.
    logged: usize,
    /// Steps of the priority logs due after declarations (`priority_log_after_change`), ascending.
    #[serde(default)]
    pending_logs: Vec<u64>,
    /// A score came in this vector step (Eq. 16's weight changed).
    scored: bool,
    /// `scale = "median-td"`: the buffer's median |TD| at the latest refresh.
    #[serde(default, with = "crate::checkpoint::bits::opt")]
    scale: Option<f64>,
}

/// Per slot: the latest |TD|, DoE and snapshot value (NaN: not known since the slot was written).
#[derive(Clone, Debug, Default)]
struct SlotCache {
    abs_td: Vec<f32>,
    doe: Vec<f32>,
    q_snap: Vec<f32>,
}

impl SlotCache {
    fn new(capacity: usize) -> SlotCache {
        SlotCache {
            abs_td: vec![f32::NAN; capacity],
            doe: vec![f32::NAN; capacity],
            q_snap: vec![f32::NAN; capacity],
        }
    }
}

/// DEER's component: detector, snapshot, per-slot caches and the refresh backend.
pub struct Deer {
    pub cfg: DeerConfig,
    variant: Variant,
    clock: Clock,
    cache: SlotCache,
    snapshot: Option<TwinCritic>,
    ring: CriticRing,
    /// Where refreshes run (the CPU path, or the WGSL one of `gpu`: `train.priority_backend`).
    backend: Box<dyn RefreshBackend>,
    /// `oracle`: the schedule's change steps (transitions inserted after each are post-change).
    scheduled: Vec<u64>,
    pub times: DeerTimes,
}

impl Deer {
    pub fn new(
        cfg: &DeerConfig,
        variant: Variant,
        seed: u64,
        capacity: usize,
        backend: Option<Box<dyn RefreshBackend>>,
    ) -> Result<Deer> {
        Deer::with_schedule(cfg, variant, seed, capacity, backend, &[])
    }

    /// `new`, told the schedule's change steps (what `oracle` declares; unused without it).
    pub fn with_schedule(
        cfg: &DeerConfig,
        variant: Variant,
        seed: u64,
        capacity: usize,
        backend: Option<Box<dyn RefreshBackend>>,
        scheduled: &[u64],
    ) -> Result<Deer> {
        cfg.validate()?;
        let mut cfg = cfg.clone();
        let chunk = cfg.refresh_chunk;
        cfg.priority_log_steps.sort_unstable();
        let d = &cfg.detector;
        Ok(Deer {
            clock: Clock {
                detector: Detector::new(d, seed)?,
                boundary: None,
                changes: Vec::new(),
                declared_at: Vec::new(),
                next_refresh: 0,
                origin: None,
                logged: 0,
                pending_logs: Vec::new(),
                scored: false,
                scale: None,
            },
            ring: CriticRing::new(d.window, d.score_every),
            cfg,
            variant,
            cache: SlotCache::new(capacity),
            snapshot: None,
            backend: backend.unwrap_or_else(|| Box::new(CpuRefresh { chunk })),
            scheduled: scheduled.to_vec(),
            times: DeerTimes::default(),
        })
    }

    pub fn variant(&self) -> Variant {
        self.variant
    }
    /// The newest declared change point (global env step).
    pub fn boundary(&self) -> Option<u64> {
        self.clock.boundary
    }
    /// Every change point declared so far (global env steps) and the step of each declaration.
    pub fn change_points(&self) -> (&[u64], &[u64]) {
        (&self.clock.changes, &self.clock.declared_at)
    }
    pub fn snapshot(&self) -> Option<&TwinCritic> {
        self.snapshot.as_ref()
    }
    pub fn detector(&self) -> &Detector {
        &self.clock.detector
    }
    /// A slot's cached |TD| and DoE (None: not known since the slot was written).
    pub fn cached(&self, slot: usize) -> (Option<f32>, Option<f32>) {
        let known = |x: f32| (!x.is_nan()).then_some(x);
        (known(self.cache.abs_td[slot]), known(self.cache.doe[slot]))
    }

    /// Where refreshes run ("cpu" or the GPU adapter).
    pub fn backend(&self) -> String {
        self.backend.name()
    }

    /// Eq. 16's weight: the live score mapped into [0, 1].
    pub fn score_weight(&self) -> f64 {
        priority::score_weight(self.clock.detector.last_score())
    }

    /// The sigmoids' scale s now (1: the paper's rule, or no refresh has measured it yet).
    pub fn sigmoid_scale(&self) -> f64 {
        match self.cfg.scale {
            SigmoidScale::None => 1.0,
            SigmoidScale::MedianTd => self.clock.scale.unwrap_or(1.0),
        }
    }

    /// The plain-data priority rule at this moment (boundary, live score, scale), shared by the CPU
    /// and the GPU paths.
    pub(crate) fn priority_params(&self, alpha: f64) -> PriorityParams {
        PriorityParams {
            variant: self.variant,
            boundary: self.clock.boundary,
            s_weight: self.score_weight(),
            eps: self.cfg.eps,
            alpha,
            scale: self.sigmoid_scale(),
        }
    }

    /// Hook: transitions `ids` were just written; their slots' cached values are gone.
    pub fn on_insert(&mut self, buffer: &ReplayBuffer, ids: std::ops::Range<u64>) {
        for id in ids.filter(|&id| buffer.holds(id)) {
            let s = buffer.slot_of(id);
            self.cache.abs_td[s] = f32::NAN;
            self.cache.doe[s] = f32::NAN;
            self.cache.q_snap[s] = f32::NAN;
        }
    }

    /// Warm the detector with a stream's history (a branch of a run that had no detector): the mean
    /// rewards of the vector steps up to `global_step`, `copies` per vector step. The critic ring
    /// starts with `critic`, the critic as it is now: a change declared at or after this point then
    /// finds its snapshot in the ring (a branch that began empty fell back to a copy taken up to m
    /// rewards after the change point).
    pub fn warm(&mut self, rewards: &[f64], copies: usize, global_step: u64, critic: TwinCritic) {
        let n = copies.max(1) as u64;
        self.clock.origin = Some(global_step.saturating_sub(rewards.len() as u64 * n));
        self.clock.detector.warm(rewards);
        if self.cfg.snapshot == SnapshotAt::ChangePoint {
            self.ring.record(self.clock.detector.len(), critic);
        }
    }

    /// Hook: one vector step's mean reward over its `copies` (`global_step` counts the env steps
    /// including this vector step's). Keeps the critic ring, scores, and on a declaration takes the
    /// snapshot Q_{i-1} and asks for a refresh at once.
    pub fn on_reward(
        &mut self,
        mean: f64,
        copies: usize,
        global_step: u64,
        agent: &Agent,
    ) -> Option<Detection> {
        let t0 = std::time::Instant::now();
        let n = copies.max(1) as u64;
        let c = &mut self.clock;
        let origin = *c.origin.get_or_insert(global_step.saturating_sub(n));
        let point = c.detector.push(mean);
        // the critic as it is after `t` rewards, on the scoring cadence (before this step's update)
        let t = c.detector.len();
        if self.cfg.snapshot == SnapshotAt::ChangePoint
            && t.is_multiple_of(self.cfg.detector.score_every as u64)
        {
            self.ring.record(t, agent.critic());
        }
        c.scored = point.is_some();
        let out = point.map(|point| {
            let change_step = point.change_at.map(|t| origin + t * n);
            if let (Some(cs), Some(at), false) = (change_step, point.change_at, self.told()) {
                let snapshot = self.change_point_critic(at, agent);
                self.declare(cs, global_step, snapshot);
            }
            Detection {
                point,
                change_step,
                weight: priority::score_weight(self.clock.detector.last_score()),
            }
        });
        if let Some(cs) = self.oracle_change(global_step) {
            // the critic now has trained on nothing collected after the change step
            self.declare(cs, global_step, agent.critic());
        }
        self.times.detector += t0.elapsed().as_secs_f64();
        out
    }

    /// Whether the change points are the schedule's (`oracle` with a change scheduled; without one
    /// there is nothing to tell, and the detector finds them as in DEER).
    fn told(&self) -> bool {
        self.cfg.oracle && !self.scheduled.is_empty()
    }

    /// `oracle`: the scheduled change step reached by this vector step (a post-change transition is
    /// now held) and not declared yet.
    fn oracle_change(&self, global_step: u64) -> Option<u64> {
        let declared = |at: &u64| self.clock.changes.contains(at);
        self.told().then(|| {
            self.scheduled
                .iter()
                .copied()
                .filter(|&at| at < global_step && !declared(&at))
                .max()
        })?
    }

    /// A change point at global step `change_step`, declared at `global_step` with `snapshot` as
    /// Q_{i-1}: the boundary moves there, a refresh is due at once, the old snapshot's cached values
    /// are dropped.
    fn declare(&mut self, change_step: u64, global_step: u64, snapshot: TwinCritic) {
        let c = &mut self.clock;
        c.boundary = Some(change_step);
        c.changes.push(change_step);
        c.declared_at.push(global_step);
        c.next_refresh = global_step;
        c.pending_logs
            .extend(self.cfg.priority_log_after_change.iter().map(|o| global_step + o));
        c.pending_logs.sort_unstable();
        self.snapshot = Some(snapshot);
        // the old snapshot's values mean nothing under the new one
        self.cache.q_snap.fill(f32::NAN);
    }

    /// Q_{i-1} for a change point the detector found at stream index `at` (`snapshot`): the ring's
    /// copy at or before it, or the critic now.
    fn change_point_critic(&self, at: u64, agent: &Agent) -> TwinCritic {
        match self.cfg.snapshot {
            SnapshotAt::ChangePoint => match self.ring.at_or_before(at) {
                Some((k, critic)) => {
                    if k > at {
                        tracing::warn!(
                            "DEER: no critic copy at or before the change point (stream index {at}); \
                             the snapshot is the oldest held, taken {} rewards after it",
                            k - at
                        );
                    }
                    critic.clone()
                }
                None => {
                    tracing::warn!(
                        "DEER: no critic copy held; the snapshot is the critic at the declaration, \
                         {} rewards after the change point",
                        self.clock.detector.len() - at
                    );
                    agent.critic()
                }
            },
            SnapshotAt::Declaration => agent.critic(),
        }
    }

    /// Hook: after a gradient step, each prioritised batch's priorities from its |TD| and DoE
    /// (the critic step's min(Q1, Q2) against the cached snapshot value), into the tree and the
    /// caches.
    pub fn after_update(
        &mut self,
        batches: &[TrainBatch],
        data: &[Batch],
        stats: &UpdateStats,
        buffer: &ReplayBuffer,
        sampler: &mut dyn Priorities,
    ) -> Result<()> {
        let t0 = std::time::Instant::now();
        let rule = self.priority_params(1.0);
        for (k, b, td) in crate::replay::sampler::with_feedback(batches, &stats.abs_td) {
            let slots = &b.sample.slots;
            self.fill_snapshot_values(slots, &data[k]);
            let mut p = Vec::with_capacity(slots.len());
            for (i, &s) in slots.iter().enumerate() {
                let doe = match self.snapshot {
                    Some(_) => priority::doe(stats.q_min[k][i] as f64, self.cache.q_snap[s] as f64),
                    None => 0.0,
                };
                self.cache.abs_td[s] = td[i];
                self.cache.doe[s] = doe as f32;
                p.push(rule.priority(buffer.step[s], doe, td[i] as f64));
            }
            sampler.set_priorities(buffer, &b.sample.ids, &p)?;
        }
        self.times.batch_priorities += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// The snapshot's min(Q1s, Q2s)(s, a) for the batch rows whose slot has none yet (one forward
    /// pass over just those rows).
    fn fill_snapshot_values(&mut self, slots: &[usize], batch: &Batch) {
        let Some(snap) = &self.snapshot else { return };
        let missing: Vec<usize> = (0..slots.len())
            .filter(|&i| self.cache.q_snap[slots[i]].is_nan())
            .collect();
        if missing.is_empty() {
            return;
        }
        let (od, ad) = (batch.obs.len() / slots.len(), batch.action.len() / slots.len());
        let obs: Vec<f32> = missing
            .iter()
            .flat_map(|&i| batch.obs[i * od..(i + 1) * od].iter().copied())
            .collect();
        let act: Vec<f32> = missing
            .iter()
            .flat_map(|&i| batch.action[i * ad..(i + 1) * ad].iter().copied())
            .collect();
        let q = snapshot_values(snap, &obs, &act, missing.len());
        for (&i, v) in missing.iter().zip(q) {
            self.cache.q_snap[slots[i]] = v;
        }
    }

    /// Hook: at the end of a vector step (after its updates): recompute post-change leaves when
    /// the score moved, refresh the whole buffer when one is due, tell the sampler the boundary
    /// the tree now stands for (the mechanism control samples by it), write a priority log when due.
    pub fn after_step(
        &mut self,
        step: u64,
        agent: &Agent,
        gamma: f64,
        buffer: &ReplayBuffer,
        sampler: &mut dyn Priorities,
    ) -> Result<Option<DueLog>> {
        let alpha = sampler.alpha();
        if step >= self.clock.next_refresh {
            let t0 = std::time::Instant::now();
            let (out, mut leaves) = self.compute_refresh(agent, gamma, buffer, alpha)?;
            if self.cfg.scale == SigmoidScale::MedianTd {
                // the scale of this refresh's |TD|, then the leaves under it
                self.clock.scale = priority::median_scale(&out.abs_td).or(self.clock.scale);
                leaves = self
                    .priority_params(alpha)
                    .leaves(&out, &buffer.step[..buffer.len()]);
            }
            sampler.rebuild(buffer, &leaves)?;
            self.cache.abs_td[..out.abs_td.len()].copy_from_slice(&out.abs_td);
            self.cache.doe[..out.doe.len()].copy_from_slice(&out.doe);
            if self.snapshot.is_some() {
                self.cache.q_snap[..out.q_snap.len()].copy_from_slice(&out.q_snap);
            }
            self.clock.next_refresh = step + self.cfg.priority_refresh_every;
            self.times.refreshes += t0.elapsed().as_secs_f64();
        } else if self.clock.scored && self.clock.boundary.is_some() && self.variant == Variant::Full {
            let t0 = std::time::Instant::now();
            self.recompute_post_change_leaves(buffer, sampler)?;
            self.times.leaves += t0.elapsed().as_secs_f64();
        }
        self.clock.scored = false;
        sampler.set_boundary(self.clock.boundary);
        if !self.priority_log_due(step) {
            return Ok(None);
        }
        let steps = &self.cfg.priority_log_steps;
        while self.clock.logged < steps.len() && step >= steps[self.clock.logged] {
            self.clock.logged += 1;
        }
        self.clock.pending_logs.retain(|&s| s > step);
        let fresh = match self.cfg.priority_log_fresh {
            true => Some(self.compute_refresh(agent, gamma, buffer, alpha)?.0),
            false => None,
        };
        Ok(Some(DueLog { step, fresh }))
    }

    /// Eq. 16 weighs DoE and |TD| by the live score: when it moves, every post-change leaf with
    /// known |TD| and DoE is recomputed from the caches (arithmetic only) and the tree rebuilt.
    fn recompute_post_change_leaves(
        &self,
        buffer: &ReplayBuffer,
        sampler: &mut dyn Priorities,
    ) -> Result<()> {
        let rule = self.priority_params(sampler.alpha());
        let tree = sampler.tree();
        let boundary = self.clock.boundary.expect("called after a change point");
        let leaves: Vec<f64> = (0..buffer.len())
            .map(|s| {
                let (td, doe) = (self.cache.abs_td[s], self.cache.doe[s]);
                if buffer.step[s] > boundary && !td.is_nan() && !doe.is_nan() {
                    rule.leaf(buffer.step[s], doe as f64, td as f64)
                } else {
                    tree.get(s)
                }
            })
            .collect();
        sampler.rebuild(buffer, &leaves)
    }

    /// |TD|, DoE and the snapshot values of every held transition, and their leaves, with the
    /// networks as they are now (CPU or GPU); changes nothing.
    fn compute_refresh(
        &mut self,
        agent: &Agent,
        gamma: f64,
        buffer: &ReplayBuffer,
        alpha: f64,
    ) -> Result<(RefreshOutput, Vec<f64>)> {
        let nets = agent.refresh_nets(self.snapshot.as_ref(), gamma);
        let rule = self.priority_params(alpha);
        let t = buffer.transitions();
        self.backend
            .refresh(&t, buffer.inserted(), &nets, &rule, buffer.len())
    }

    fn priority_log_due(&self, step: u64) -> bool {
        let fixed = self.cfg.priority_log_steps.get(self.clock.logged);
        let after = self.clock.pending_logs.first();
        fixed.into_iter().chain(after).any(|&s| step >= s)
    }

    /// A due priority log's rows (`priorities/step_<step>.csv`, which the trainer writes through
    /// its logs): every held transition's leaf as the sampler holds it, its cached |TD| and DoE
    /// (empty when not known), and optionally a fresh refresh's figures.
    pub fn priority_rows<'a>(
        &'a self,
        log: &'a DueLog,
        buffer: &'a ReplayBuffer,
        sampler: &'a dyn Priorities,
    ) -> impl Iterator<Item = PriorityRow> + 'a {
        let (tree, alpha) = (sampler.tree(), sampler.alpha());
        let rule = self.priority_params(alpha);
        let known = |x: f32| (!x.is_nan()).then_some(x);
        (0..buffer.len()).map(move |s| {
            let pre = self.clock.boundary.is_some_and(|b| buffer.step[s] <= b);
            let leaf = tree.get(s);
            let fresh = log.fresh.as_ref().map(|f| (f.abs_td[s], f.doe[s]));
            PriorityRow {
                slot: s,
                inserted_step: buffer.step[s],
                phase: buffer.phase[s],
                pre_change: pre as u8,
                abs_td: known(self.cache.abs_td[s]),
                doe: known(self.cache.doe[s]),
                priority: leaf.powf(1.0 / alpha),
                leaf,
                fresh_abs_td: fresh.map(|f| f.0),
                fresh_doe: fresh.map(|f| f.1),
                fresh_priority: fresh.map(|(td, doe)| rule.priority(buffer.step[s], doe as f64, td as f64)),
            }
        })
    }

    /// Store everything but the settings (checkpoints).
    pub fn save(&self, w: &mut Writer) -> Result<()> {
        w.json("deer", &self.clock)?;
        w.array("deer.abs_td", &self.cache.abs_td);
        w.array("deer.doe", &self.cache.doe);
        w.array("deer.q_snap", &self.cache.q_snap);
        if let Some(s) = &self.snapshot {
            crate::agent::params::save_module(s, w, "deer.snapshot");
        }
        self.ring.save(w, "deer.ring");
        Ok(())
    }

    /// Restore what `save` stored (the settings stay this run's config); `like` gives the
    /// critic's shape and device.
    pub fn load(&mut self, r: &Reader, like: &TwinCritic) -> Result<()> {
        let mut clock: Clock = r.json("deer")?;
        clock.detector.set_config(&self.cfg.detector);
        r.array_into("deer.abs_td", &mut self.cache.abs_td)?;
        r.array_into("deer.doe", &mut self.cache.doe)?;
        r.array_into("deer.q_snap", &mut self.cache.q_snap)?;
        self.snapshot = match clock.boundary {
            Some(_) => Some(crate::agent::params::load_module(
                like.clone(),
                r,
                "deer.snapshot",
            )?),
            None => None,
        };
        self.ring.load(r, "deer.ring", like)?;
        self.clock = clock;
        Ok(())
    }
}

/// `priorities/step_<N>.csv`, one row per held transition: the leaf the sampler holds (`leaf` =
/// `priority`^alpha), the cached |TD| and DoE behind it, and (`priority_log_fresh`) a fresh
/// refresh's |TD|, DoE and priority.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PriorityRow {
    pub slot: usize,
    pub inserted_step: u64,
    pub phase: u32,
    /// 1 when inserted at or before the newest change point.
    pub pre_change: u8,
    pub abs_td: Option<f32>,
    pub doe: Option<f32>,
    pub priority: f64,
    pub leaf: f64,
    pub fresh_abs_td: Option<f32>,
    pub fresh_doe: Option<f32>,
    pub fresh_priority: Option<f64>,
}

crate::rows!(PriorityRow => []);

/// min(Q1s, Q2s)(s, a) of a critic for `n` rows, on its (inner) device.
pub fn snapshot_values(snapshot: &TwinCritic, obs: &[f32], act: &[f32], n: usize) -> Vec<f32> {
    use burn::module::Module;
    let device = snapshot.devices()[0].clone();
    let (s1, s2) = snapshot.forward(
        crate::agent::matrix(obs, n, &device),
        crate::agent::matrix(act, n, &device),
    );
    crate::agent::to_vec(s1.min_pair(s2))
}
