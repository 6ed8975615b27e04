//! DEER (paper section 2): the reward-stream change detector, critic snapshots, DoE and the hybrid
//! priorities, and the full-buffer priority sweep.
//!
//! With N env copies the detector watches one stream: the mean reward of the N copies at each
//! vector step (one value per vector step; with one copy, the raw reward stream). Averaging N
//! independent copies cuts the noise variance by N, so a fixed threshold sees smaller shifts; stream
//! index j is global step origin + j * N. The stream starts when learning does (the random-action
//! warm-up is another policy: its end would be a change point of its own).

pub mod detector;
pub mod priority;
pub mod sweep;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use detector::{Detector, DetectorConfig, ScorePoint};
pub use priority::Variant;

/// `[replay.deer]`: the detector and the priority refresh (Eqs. 17-18 use `replay.per.alpha` and
/// `replay.per.beta_*`, as PER).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeerConfig {
    pub detector: DetectorConfig,
    /// Recompute every transition's priority (a full sweep) every this many env steps once learning
    /// has started, and at once after each change point.
    pub priority_refresh_every: u64,
    /// Transitions per forward pass in the sweep.
    pub sweep_chunk: usize,
    /// Added to every priority so none is 0.
    pub eps: f64,
    /// After each gradient step, compute the sampled transitions' DoE afresh (one snapshot forward
    /// pass on the batch, about 4 % of a training step on CPU); false (default): use each
    /// transition's DoE from the latest sweep (|TD| is fresh either way).
    pub batch_doe: bool,
    /// At the first vector step at or after each of these env steps, sweep and write every
    /// transition's priority (`priorities/step_<N>.csv`, for the paper's Fig. 7 histograms).
    pub priority_log_steps: Vec<u64>,
}

impl Default for DeerConfig {
    fn default() -> Self {
        DeerConfig {
            detector: DetectorConfig::default(),
            priority_refresh_every: 20_000,
            sweep_chunk: 4096,
            eps: 1e-6,
            batch_doe: false,
            priority_log_steps: Vec::new(),
        }
    }
}

impl DeerConfig {
    pub fn validate(&self) -> Result<()> {
        self.detector.validate("replay.deer.detector.")?;
        if self.priority_refresh_every == 0 {
            bail!("replay.deer.priority_refresh_every must be at least 1");
        }
        if self.sweep_chunk == 0 {
            bail!("replay.deer.sweep_chunk must be at least 1");
        }
        if !(self.eps > 0.0 && self.eps.is_finite()) {
            bail!("replay.deer.eps = {} must be > 0", self.eps);
        }
        Ok(())
    }
}

/// What the detector said at one vector step.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub point: ScorePoint,
    /// The change point as a global env step (stream index t - m times the copies).
    pub change_step: Option<u64>,
}

/// DEER's state besides the critic snapshot: the detector, the newest boundary, the refresh clock.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DeerState {
    pub cfg: DeerConfig,
    pub variant: Variant,
    pub detector: Detector,
    /// The newest change point (global env step); transitions inserted at or before it are pre-change.
    pub boundary: Option<u64>,
    /// Every change point declared so far (global env steps).
    pub changes: Vec<u64>,
    pub next_refresh: u64,
    /// The global step just before the stream's first reward.
    pub origin: Option<u64>,
    /// Indices into `cfg.priority_log_steps` already written.
    pub logged: usize,
    /// Each slot's DoE at the latest sweep (for `batch_doe = false`; checkpointed as a binary section).
    #[serde(skip)]
    pub doe_cache: Vec<f32>,
}

impl DeerState {
    pub fn new(cfg: &DeerConfig, variant: Variant, seed: u64) -> Result<DeerState> {
        cfg.validate()?;
        let mut cfg = cfg.clone();
        cfg.priority_log_steps.sort_unstable();
        Ok(DeerState {
            detector: Detector::new(&cfg.detector, seed)?,
            cfg,
            variant,
            boundary: None,
            changes: Vec::new(),
            next_refresh: 0,
            origin: None,
            logged: 0,
            doe_cache: Vec::new(),
        })
    }

    /// Feed one vector step's mean reward over its `copies`; `global_step` counts the env steps
    /// including this vector step's.
    pub fn on_reward(&mut self, mean: f64, copies: usize, global_step: u64) -> Option<Detection> {
        let n = copies.max(1) as u64;
        let origin = *self.origin.get_or_insert(global_step.saturating_sub(n));
        let point = self.detector.push(mean)?;
        let change_step = point.change_at.map(|t| origin + t * n);
        if let Some(c) = change_step {
            self.boundary = Some(c);
            self.changes.push(c);
        }
        Some(Detection { point, change_step })
    }

    /// Replace the settings with the run config's (after loading a checkpoint).
    pub fn set_config(&mut self, cfg: &DeerConfig) {
        self.cfg = cfg.clone();
        self.cfg.priority_log_steps.sort_unstable();
        self.detector.set_config(&cfg.detector);
    }

    /// Whether a priority log (a sweep written to `priorities/step_<N>.csv`) is due at `step`.
    pub fn priority_log_due(&self, step: u64) -> bool {
        self.cfg
            .priority_log_steps
            .get(self.logged)
            .is_some_and(|&s| step >= s)
    }

    /// Eq. 16's weight: the live score mapped into [0, 1].
    pub fn score_weight(&self) -> f64 {
        priority::score_weight(self.detector.last_score())
    }

    /// The plain-data priority rule at this moment (boundary, live score), for sweeps.
    pub fn priority_params(&self, alpha: f64) -> sweep::PriorityParams {
        sweep::PriorityParams {
            variant: self.variant,
            boundary: self.boundary,
            s_weight: self.score_weight(),
            eps: self.cfg.eps,
            alpha,
        }
    }

    /// p_k for transitions with these |TD|, DoE and insertion steps.
    pub fn priorities(&self, abs_td: &[f32], doe: &[f32], inserted_at: &[u64]) -> Vec<f64> {
        let rule = self.priority_params(1.0);
        abs_td
            .iter()
            .zip(doe)
            .zip(inserted_at)
            .map(|((&td, &d), &at)| rule.priority(at, d as f64, td as f64))
            .collect()
    }

    /// p_k for a trained batch: its |TD| from the step, its insertion steps, and its DoE (afresh
    /// against the snapshot with `batch_doe`, else from the latest sweep; 0 before any snapshot).
    pub fn batch_priorities(
        &self,
        snapshot: Option<&crate::agent::nets::TwinCritic>,
        buffer: &crate::replay::ReplayBuffer,
        slots: &[usize],
        batch: &crate::replay::Batch,
        abs_td: &[f32],
        q_min: &[f32],
    ) -> Vec<f64> {
        let doe = match snapshot {
            Some(snap) if self.cfg.batch_doe => batch_doe(snap, batch, q_min),
            Some(_) => slots
                .iter()
                .map(|&s| self.doe_cache.get(s).copied().unwrap_or(0.0))
                .collect(),
            None => vec![0.0; abs_td.len()],
        };
        let at: Vec<u64> = slots.iter().map(|&s| buffer.step[s]).collect();
        self.priorities(abs_td, &doe, &at)
    }
}

/// Eq. 10 for a trained batch: |min(Q1, Q2) - min(Q1s, Q2s)| with the live values from the critic
/// step (`q_min`, before the step, as the batch's |TD|) and the snapshot's on the same rows.
pub fn batch_doe(
    snapshot: &crate::agent::nets::TwinCritic,
    batch: &crate::replay::Batch,
    q_min: &[f32],
) -> Vec<f32> {
    use burn::module::Module;
    let n = batch.reward.len();
    let device = snapshot.devices()[0].clone();
    let (s1, s2) = snapshot.forward(
        crate::agent::matrix(&batch.obs, n, &device),
        crate::agent::matrix(&batch.action, n, &device),
    );
    let snap = crate::agent::to_vec(s1.min_pair(s2));
    q_min
        .iter()
        .zip(&snap)
        .map(|(&q, &s)| priority::doe(q as f64, s as f64) as f32)
        .collect()
}
