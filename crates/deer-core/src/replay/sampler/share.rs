//! DEER's timing control (`deer-share`, this project's, for the evidence study): it replays, update
//! by update, the post-change share of a paired DEER run's batches. DEER's run writes, for every
//! batch it draws once a scheduled change is in force, the true change step b (the schedule's) and
//! its tree's probability mass q on the transitions inserted after b (`share.csv`, one
//! [`ShareRow`] per update); this sampler reads that trace and draws round(n q) of each batch of n
//! uniformly from the transitions inserted after b and the rest uniformly from those before, with
//! importance weights from its own probabilities (Eq. 18, `replay.per`'s beta and normalisation).
//! DEER minus this control is what DEER's ranking inside each part adds, at DEER's own timing of
//! mass onto new data; the mechanism control (`deer-flat`) gets DEER's rule of part masses but its
//! own timing.
//!
//! Update j of this run replays row j of the trace; both continue the same trunk under the same
//! schedule, so the newest held transition's step must be the row's (else the trace is another
//! run's, and sampling stops with an error). Before the trace's first row no change is in force
//! and every draw is uniform.

use std::ops::Range;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::flat::first_after;
use super::per::{beta, is_weights};
use super::{Sample, Sampler, SamplerKind, Section, TrainBatch, check_batch};
use crate::replay::config::{PerConfig, ReplayConfig};
use crate::replay::storage::ReplayBuffer;
use crate::rng::Rng;

/// `[replay.share]`: where the paired DEER run is.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShareConfig {
    /// The DEER run directory whose `share.csv` this control replays; `{seed}` stands for this
    /// run's seed, and a relative path is taken from the folder holding this run's directory (so a
    /// sweep's arm names its sibling, `s4+deer+a0.4+b0.4__s{seed}`).
    pub from: String,
}

impl Section for ShareConfig {
    const NAME: &'static str = "share";
    const DOCS: &'static [(&'static str, &'static str)] = &[(
        "replay.share.from",
        "deer-share: the DEER run directory whose share.csv it replays ({seed}: this run's seed; relative to the folder holding this run)",
    )];

    /// Required by `deer-share`, unused by the others.
    fn validate(&self, sampler: SamplerKind) -> Result<()> {
        if sampler == SamplerKind::DeerShare && self.from.trim().is_empty() {
            bail!(
                "replay.share.from is empty: deer-share replays a DEER run's share.csv; name that run's \
                 directory (e.g. replay.share.from=\"runs/deer_branch\", or in a sweep the sibling \
                 \"PREFIX+deer+...__s{{seed}}\")"
            );
        }
        Ok(())
    }
}

/// One update of a DEER run's trace: the global step it followed (the newest held transition's),
/// the batch size, the true change step b, the tree's mass q on transitions inserted after b, and
/// how many of the batch's draws fell there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShareRow {
    pub step: u64,
    pub batch: u32,
    pub boundary: u64,
    pub q: f64,
    pub post: u32,
}

/// The draws of a batch of `batch` that fall after the boundary: round(batch q), none when nothing
/// is held after it, all when nothing is held before it.
pub fn share_count(batch: usize, q: f64, pre: u64, post: u64) -> usize {
    match (pre, post) {
        (_, 0) => 0,
        (0, _) => batch,
        _ => ((batch as f64 * q).round() as usize).min(batch),
    }
}

pub(super) struct Share {
    per: PerConfig,
    trace: Vec<ShareRow>,
    /// The next row to replay.
    cursor: usize,
}

impl Share {
    pub(super) fn new(cfg: &ReplayConfig, trace: Vec<ShareRow>) -> Result<Share> {
        check_trace(&trace)?;
        Ok(Share {
            per: cfg.per.clone(),
            trace,
            cursor: 0,
        })
    }

    /// The row of the update that follows env step `t`: None before the trace begins.
    fn row_for(&mut self, t: u64, batch: usize) -> Result<Option<ShareRow>> {
        let Some(&row) = self.trace.get(self.cursor) else {
            return match self.trace.last() {
                Some(last) => bail!(
                    "deer-share: the DEER trace ends at step {} (its {} updates are replayed) and this run \
                     is at step {t}: the paired DEER run stopped earlier",
                    last.step,
                    self.trace.len()
                ),
                None => Ok(None),
            };
        };
        if row.step > t && self.cursor == 0 {
            return Ok(None);
        }
        if row.step != t {
            bail!(
                "deer-share: update {} of the DEER trace follows step {}, this run's follows step {t}: the \
                 trace is another run's (its trunk, seed or schedule differ)",
                self.cursor,
                row.step
            );
        }
        if row.batch as usize != batch {
            bail!(
                "deer-share: the DEER trace drew batches of {}, this run draws {batch} (agent.batch_size must be DEER's)",
                row.batch
            );
        }
        self.cursor += 1;
        Ok(Some(row))
    }
}

/// A trace's rows follow each other in step order, with finite shares in [0, 1].
fn check_trace(trace: &[ShareRow]) -> Result<()> {
    for (j, w) in trace.windows(2).enumerate() {
        if w[1].step < w[0].step {
            bail!(
                "deer-share: trace row {} (step {}) comes before row {j} (step {})",
                j + 1,
                w[1].step,
                w[0].step
            );
        }
    }
    if let Some((j, r)) = trace
        .iter()
        .enumerate()
        .find(|(_, r)| !(0.0..=1.0).contains(&r.q))
    {
        bail!("deer-share: trace row {j} has q = {}, not a share in [0, 1]", r.q);
    }
    Ok(())
}

impl Sampler for Share {
    fn kind(&self) -> SamplerKind {
        SamplerKind::DeerShare
    }
    fn on_insert(&mut self, _: &ReplayBuffer, _: Range<u64>) -> Result<()> {
        Ok(())
    }
    /// The first round(n q) draws uniformly after the boundary, the rest uniformly before it.
    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        progress: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let (oldest, end) = (buffer.inserted() - buffer.len() as u64, buffer.inserted());
        let t = buffer.step[buffer.slot_of(end - 1)];
        let row = self.row_for(t, batch)?;
        let first = row.map_or(end, |r| first_after(buffer, oldest..end, r.boundary));
        let (pre, post) = (first - oldest, end - first);
        let m = share_count(batch, row.map_or(0.0, |r| r.q), pre, post);
        let share = m as f64 / batch as f64;
        let p_post = share / post.max(1) as f64;
        let p_pre = (1.0 - share) / pre.max(1) as f64;
        let mut ids = Vec::with_capacity(batch);
        let mut probs = Vec::with_capacity(batch);
        for j in 0..batch {
            match j < m {
                true => (ids.push(first + rng.below(post)), probs.push(p_post)),
                false => (ids.push(oldest + rng.below(pre)), probs.push(p_pre)),
            };
        }
        let min_p = [(m > 0).then_some(p_post), (m < batch).then_some(p_pre)]
            .into_iter()
            .flatten()
            .fold(f64::INFINITY, f64::min);
        let weights = is_weights(
            &probs,
            min_p,
            beta(&self.per, progress),
            self.per.is_normalisation,
        );
        let slots = ids.iter().map(|&id| buffer.slot_of(id)).collect();
        Ok(TrainBatch::one(Sample { slots, ids, weights }, true))
    }
    /// The trace's cursor (the trace itself is read again from the run directory at every start).
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        w.array(&format!("{prefix}.share_cursor"), &[self.cursor as u64]);
    }
    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        let [c] = r.fixed::<u64, 1>(&format!("{prefix}.share_cursor"))?;
        if c as usize > self.trace.len() {
            bail!(
                "deer-share: the checkpoint replayed {c} updates of a trace that holds {}",
                self.trace.len()
            );
        }
        self.cursor = c as usize;
        Ok(())
    }
    fn memory_bytes(&self) -> usize {
        self.trace.len() * std::mem::size_of::<ShareRow>()
    }
}
