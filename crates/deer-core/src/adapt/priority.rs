//! DEER's priorities (paper section 2.4, Eqs. 10, 15-16, and the section 3.5 ablations).
//!
//! Twin critics: Q is min(Q1, Q2), the clipped double-Q value both SAC and TD3 act on, for the live
//! critic and the snapshot alike; |TD| is max(|y - Q1|, |y - Q2|) as for PER/LAP.

use super::classifier::sigmoid;

use crate::replay::SamplerKind;

/// Which post-change rule a DEER sampler uses (paper section 3.5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Variant {
    /// Eq. 16 with the live score S as the weight.
    Full,
    /// "w/o DW": Eq. 16 with fixed weights 0.5 / 0.5.
    NoDw,
    /// "TD-only": 2 sig(|TD|) - 1.
    TdOnly,
    /// "DoE-only": 2 sig(DoE) - 1.
    DoeOnly,
}

impl Variant {
    /// The rule of a DEER sampler (None for the others).
    pub fn of(kind: SamplerKind) -> Option<Variant> {
        match kind {
            // the mechanism control keeps DEER's priorities and samples its part masses
            SamplerKind::Deer | SamplerKind::DeerFlat => Some(Variant::Full),
            SamplerKind::DeerNoDw => Some(Variant::NoDw),
            SamplerKind::DeerTdOnly => Some(Variant::TdOnly),
            SamplerKind::DeerDoeOnly => Some(Variant::DoeOnly),
            // the baselines and the timing control keep no DEER priorities
            _ => None,
        }
    }
}

/// Eq. 10: DoE(s, a) = |Q_i(s, a) - Q_{i-1}(s, a)|, live critic against the snapshot.
pub fn doe(q_live: f64, q_snapshot: f64) -> f64 {
    (q_live - q_snapshot).abs()
}

/// Eq. 15: a pre-change transition's priority 2 sig(-|DoE|), in (0, 1]: low DoE, high priority.
pub fn pre_change_priority(doe: f64) -> f64 {
    2.0 * sigmoid(-doe.abs())
}

/// Eq. 16: a post-change transition's priority S (2 sig(DoE) - 1) + (1 - S) (2 sig(|TD|) - 1), with
/// S the detector's score mapped into [0, 1] (see `score_weight`).
pub fn post_change_priority(s: f64, doe: f64, abs_td: f64) -> f64 {
    s * (2.0 * sigmoid(doe) - 1.0) + (1.0 - s) * (2.0 * sigmoid(abs_td.abs()) - 1.0)
}

/// The live score S of Eq. 14 (at most ln 2, possibly slightly negative) as Eq. 16's weight:
/// S / ln 2 clamped into [0, 1], so a perfect separation weighs DoE fully and chance weighs TD.
pub fn score_weight(score: f64) -> f64 {
    (score / std::f64::consts::LN_2).clamp(0.0, 1.0)
}

/// Extension (this project's, off by default): Eqs. 15-16's sigmoids read DoE / s and |TD| / s
/// instead of the raw values, s a scale of the buffer's |TD| (`replay.deer.scale`), so the rule's
/// shape does not depend on the task's reward scale; s = 1 is the paper's rule.
pub fn scaled(doe: f64, abs_td: f64, s: f64) -> (f64, f64) {
    (doe / s, abs_td / s)
}

/// The scale of the scale-free reading: the median of the finite |TD| values (None when there are
/// none, or the median is 0).
pub fn median_scale(abs_td: &[f32]) -> Option<f64> {
    let mut v: Vec<f32> = abs_td.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let m = *m as f64;
    (m > 0.0).then_some(m)
}

/// A transition's DEER priority p_k (before the alpha of Eq. 17): |TD| before any change point;
/// Eq. 15 for transitions inserted at or before the boundary; the variant's rule after it.
/// `eps` keeps every priority positive (Eq. 16 can be 0).
pub fn deer_priority(
    variant: Variant,
    boundary: Option<u64>,
    inserted_at: u64,
    s_weight: f64,
    doe: f64,
    abs_td: f64,
    eps: f64,
) -> f64 {
    let p = match boundary {
        None => abs_td.abs(),
        Some(b) if inserted_at <= b => pre_change_priority(doe),
        Some(_) => match variant {
            Variant::Full => post_change_priority(s_weight, doe, abs_td),
            Variant::NoDw => post_change_priority(0.5, doe, abs_td),
            Variant::TdOnly => 2.0 * sigmoid(abs_td.abs()) - 1.0,
            Variant::DoeOnly => 2.0 * sigmoid(doe) - 1.0,
        },
    };
    p + eps
}

/// What turns a transition's |TD| and DoE into its sum-tree leaf (Eqs. 15-17), as plain data shared by
/// the CPU path and the WGSL refresh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorityParams {
    pub variant: Variant,
    /// The newest change point: transitions inserted at or before it are pre-change.
    pub boundary: Option<u64>,
    /// Eq. 16's weight, the live score mapped into [0, 1].
    pub s_weight: f64,
    pub eps: f64,
    /// Eq. 17's exponent.
    pub alpha: f64,
    /// What Eqs. 15-16's sigmoids divide DoE and |TD| by: 1 for the paper's rule, the buffer's
    /// median |TD| for the scale-free reading (`replay.deer.scale`, an extension).
    pub scale: f64,
}

impl PriorityParams {
    /// p_k before the exponent (`deer_priority`; after a change point on DoE / scale and
    /// |TD| / scale, `scaled`).
    pub fn priority(&self, inserted_at: u64, doe: f64, abs_td: f64) -> f64 {
        let (doe, abs_td) = match self.boundary {
            Some(_) => scaled(doe, abs_td, self.scale),
            None => (doe, abs_td),
        };
        deer_priority(
            self.variant,
            self.boundary,
            inserted_at,
            self.s_weight,
            doe,
            abs_td,
            self.eps,
        )
    }

    /// The sum-tree leaf p_k^alpha (Eq. 17's numerator).
    pub fn leaf(&self, inserted_at: u64, doe: f64, abs_td: f64) -> f64 {
        self.priority(inserted_at, doe, abs_td).powf(self.alpha)
    }

    /// Every transition's leaf from a refresh's |TD| and DoE (the CPU path).
    pub fn leaves(&self, out: &RefreshOutput, inserted_at: &[u64]) -> Vec<f64> {
        out.abs_td
            .iter()
            .zip(&out.doe)
            .zip(inserted_at)
            .map(|((&td, &d), &at)| self.leaf(at, d as f64, td as f64))
            .collect()
    }
}

/// A refresh's figures per transition; `q_snap` (the snapshot's min(Q1s, Q2s)(s, a)) is empty
/// without a snapshot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RefreshOutput {
    pub abs_td: Vec<f32>,
    pub doe: Vec<f32>,
    pub q_snap: Vec<f32>,
}
