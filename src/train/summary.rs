//! `summary.json`: what a finished (or interrupted) run writes into its directory, read back by
//! `deer sweep` (to skip finished runs) and `deer report` (Tables 1-2) through the same struct.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::run_dir::SUMMARY;

/// Wall seconds spent in each part of the loop, over the whole run (every segment of a resumed
/// run added up).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TimeSplit {
    pub env: f64,
    pub sample_and_priorities: f64,
    pub update: f64,
    pub deer_detector: f64,
    pub deer_batch_priorities: f64,
    pub deer_sweeps: f64,
    /// Post-change leaves recomputed when the score moved (Eq. 16's weight).
    pub deer_leaves: f64,
}

impl TimeSplit {
    /// DEER's own share: detector, batch priorities, refreshes, leaf recomputation.
    pub fn deer(&self) -> f64 {
        self.deer_detector + self.deer_batch_priorities + self.deer_sweeps + self.deer_leaves
    }
}

/// When the physics of a phase reached the copies (`apply = "boundary"` switches each copy at its
/// next episode end): the first and the last copy's env step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PhysicsSwitch {
    pub phase: u32,
    /// The schedule's `at_step`.
    pub scheduled: u64,
    /// The first global step whose transitions include one under this phase.
    pub first: u64,
    /// The first global step at which every copy runs it (None: not yet).
    pub all: Option<u64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub run_dir: String,
    pub task: String,
    pub algo: String,
    pub sampler: String,
    pub device: String,
    /// DEER samplers: where the priority refreshes ran.
    pub priority_sweeps: Option<String>,
    pub env_steps: u64,
    pub total_steps: u64,
    /// Env steps of this segment (since the last resume).
    pub segment_env_steps: u64,
    pub grad_steps: u64,
    pub episodes: u64,
    pub mean_return_last_20: Option<f64>,
    /// Wall seconds over every segment of the run.
    pub wall_s: f64,
    /// This segment's throughput.
    pub env_steps_per_s: f64,
    pub grad_steps_per_s: f64,
    pub checkpoint_bytes: u64,
    pub interrupted: bool,
    /// Over every segment, as `wall_s`.
    pub time_s: TimeSplit,
    /// DEER samplers: the declared change points and the global step of each declaration.
    pub change_points: Option<Vec<u64>>,
    pub declared_at: Option<Vec<u64>>,
    /// When each scheduled physics change reached the copies.
    pub physics_switches: Vec<PhysicsSwitch>,
    /// The seed and result settings (`Config::result_settings`) the run finished under: its own
    /// record of what it is, which `deer report` trusts over an edited config.toml (absent in
    /// summaries written before they were kept).
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub settings: Option<std::collections::BTreeMap<String, serde_json::Value>>,
}

impl Summary {
    /// Whether the run reached its total steps without being interrupted.
    pub fn finished(&self) -> bool {
        !self.interrupted && self.env_steps >= self.total_steps
    }

    /// Write `summary.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<()> {
        crate::checkpoint::write_atomic(&dir.join(SUMMARY), serde_json::to_string_pretty(self)?.as_bytes())
    }

    /// Read a run directory's `summary.json`.
    pub fn read(dir: &Path) -> Result<Summary> {
        let path = dir.join(SUMMARY);
        if !path.exists() {
            anyhow::bail!("{}: missing (the run has not finished)", path.display());
        }
        let text = crate::csvio::read_text(&path, "run summary")?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a run summary", path.display()))
    }
}
