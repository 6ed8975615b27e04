//! The post-change share trace: every batch a DEER run (or its timing control) draws once a
//! scheduled change is in force, with the true change step b and the mass on transitions inserted
//! after it (`share.csv`, `replay::ShareRow`), and the identity of the run that wrote it
//! (`share.json`). The timing control (`deer-share`) copies its paired DEER run's trace into its own
//! directory at its start, after checking the two runs continue the same trunk under the same
//! seed, task and schedule, and replays it (`replay::sampler::share`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::env::physics::PhysicsChange;
use crate::replay::{ReplayBuffer, SamplerKind, ShareRow, TrainBatch};
use crate::run_dir::{SHARE_ID, SHARE_TRACE, SHARE_TRACE_ID, SUMMARY};

crate::rows!(ShareRow => []);

/// What makes two runs' batches comparable update by update.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ShareIdentity {
    pub seed: u64,
    pub task: String,
    pub changes: Vec<PhysicsChange>,
    /// The trunk's run id and the branch point (None: a run from step 0).
    pub trunk: Option<(String, u64)>,
}

impl ShareIdentity {
    pub fn of(cfg: &Config, trunk: Option<(&str, u64)>) -> ShareIdentity {
        ShareIdentity {
            seed: cfg.seed,
            task: cfg.env.task.name().to_string(),
            changes: cfg.env.changes.clone(),
            trunk: trunk.map(|(id, at)| (id.to_string(), at)),
        }
    }

    /// The first field in which `other` (the DEER run's) differs, named.
    fn check(&self, other: &ShareIdentity, from: &Path) -> Result<()> {
        let differs = if self.trunk != other.trunk {
            Some(format!(
                "trunk (this run's {:?}, its {:?})",
                self.trunk, other.trunk
            ))
        } else if self.seed != other.seed {
            Some(format!("seed (this run's {}, its {})", self.seed, other.seed))
        } else if self.task != other.task {
            Some(format!("task (this run's {}, its {})", self.task, other.task))
        } else if self.changes != other.changes {
            Some("env.changes (the change it saw is another)".to_string())
        } else {
            None
        };
        match differs {
            Some(what) => bail!(
                "replay.share.from = {}: that run's trace is of another experiment: its {what}",
                from.display()
            ),
            None => Ok(()),
        }
    }
}

/// Whether a run writes `share.csv`: DEER and its variants, and the timing control, with a change
/// scheduled.
pub(crate) fn writes_share(cfg: &Config) -> bool {
    let s = cfg.replay.sampler;
    (s.is_deer() || s == SamplerKind::DeerShare) && !cfg.env.changes.is_empty()
}

/// The true change step in force after env step `t`: the latest scheduled at_step before it
/// (transitions inserted after it are post-change).
pub(crate) fn boundary(changes: &[PhysicsChange], t: u64) -> Option<u64> {
    changes.iter().map(|c| c.at_step).filter(|&a| a < t).max()
}

/// The row of one update's batch: the newest held transition's step, the batch, the boundary,
/// the sampler's mass after it (`tree_mass`, or the batch's realised share for a sampler without a
/// tree) and the draws that fell there.
pub(crate) fn row(buffer: &ReplayBuffer, batch: &TrainBatch, b: u64, tree_mass: Option<f64>) -> ShareRow {
    let t = buffer.step[buffer.slot_of(buffer.inserted() - 1)];
    let slots = &batch.sample.slots;
    let post = slots.iter().filter(|&&s| buffer.step[s] > b).count();
    ShareRow {
        step: t,
        batch: slots.len() as u32,
        boundary: b,
        q: tree_mass.unwrap_or(post as f64 / slots.len().max(1) as f64),
        post: post as u32,
    }
}

/// The DEER run a timing control replays: `replay.share.from` with `{seed}` replaced, a relative
/// path taken from `parent`, the folder holding the control's run directory.
pub(crate) fn source(cfg: &Config, parent: &Path) -> PathBuf {
    let from = PathBuf::from(
        cfg.replay
            .section::<crate::replay::sampler::share::ShareConfig>()
            .from
            .replace("{seed}", &cfg.seed.to_string()),
    );
    match from.is_absolute() {
        true => from,
        false => parent.join(from),
    }
}

/// A timing control's source, checked before its run directory is written: the DEER run has
/// finished at least this run's steps, and its trace is of this run's trunk, seed, task and schedule.
pub(crate) fn check_source(cfg: &Config, parent: &Path, own: &ShareIdentity) -> Result<PathBuf> {
    let from = source(cfg, parent);
    let id_path = from.join(SHARE_ID);
    if !id_path.is_file() {
        bail!(
            "replay.share.from = {}: no {SHARE_ID} there (the paired DEER run must have a change scheduled \
             and be run first by this build)",
            from.display()
        );
    }
    let text = crate::csvio::read_text(&id_path, "share trace identity")?;
    let theirs: ShareIdentity = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a share trace identity", id_path.display()))?;
    own.check(&theirs, &from)?;
    let summary = crate::train::summary::Summary::read(&from)
        .with_context(|| format!("replay.share.from = {}: the paired DEER run", from.display()))?;
    if !summary.finished() || summary.env_steps < cfg.total_steps {
        bail!(
            "replay.share.from = {}: the paired DEER run stands at step {} of {} ({SUMMARY}); it must \
             finish this run's {} steps first",
            from.display(),
            summary.env_steps,
            summary.total_steps,
            cfg.total_steps
        );
    }
    Ok(from)
}

/// Copy the checked source's trace and identity into the control's directory.
pub(crate) fn attach(from: &Path, dir: &Path) -> Result<()> {
    for (src, dst) in [(crate::run_dir::SHARE, SHARE_TRACE), (SHARE_ID, SHARE_TRACE_ID)] {
        let data = crate::files::read(&from.join(src), "share trace", crate::files::Kind::Log)?;
        crate::checkpoint::write_atomic(&dir.join(dst), &data)?;
    }
    Ok(())
}

/// A DEER run's identity, written at its start when it writes a trace.
pub(crate) fn write_identity(dir: &Path, id: &ShareIdentity) -> Result<()> {
    let text = serde_json::to_string_pretty(id)? + "\n";
    crate::checkpoint::write_atomic(&dir.join(SHARE_ID), text.as_bytes())
}

/// The timing control's trace, from its own copy.
pub(crate) fn read_trace(dir: &Path) -> Result<Vec<ShareRow>> {
    crate::csvio::read_rows(&dir.join(SHARE_TRACE)).context("deer-share: its copy of the DEER trace")
}
