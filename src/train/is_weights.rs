//! The importance-sampling weights the prioritised samplers (PER, DEER) hand the critic, measured:
//! per metrics row, over the batches drawn since the previous row, the effective sample size, the
//! mean weight, and the shares of draws and of weight that fall on post-change transitions.
//!
//! "Post-change" is the sampler's own view: for DEER, inserted after its newest declared change
//! point (nothing before a declaration); for the others, collected under the newest physics phase
//! once a change has reached the copies.

use serde::{Deserialize, Serialize};

/// Sums over the batches since the last row (kept in the checkpoint, so a resumed run logs the
/// rows an uninterrupted one does).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub(crate) struct IsWeightSums {
    batches: u64,
    /// Sum over batches of each batch's effective sample size.
    #[serde(with = "crate::checkpoint::bits")]
    ess: f64,
    draws: u64,
    #[serde(with = "crate::checkpoint::bits")]
    weight: f64,
    new_draws: u64,
    #[serde(with = "crate::checkpoint::bits")]
    new_weight: f64,
}

/// One row's figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct IsWeightRow {
    /// Mean over batches of (sum w)^2 / sum w^2 (Kish's effective sample size; the batch size when
    /// every weight is equal).
    pub ess: f64,
    pub mean_weight: f64,
    /// Share of the draws on post-change transitions.
    pub new_draws: f64,
    /// Share of the summed weight on post-change transitions.
    pub new_weight: f64,
}

/// Kish's effective sample size of one batch's weights.
pub(crate) fn effective_sample_size(w: &[f32]) -> f64 {
    let (s, s2) = w.iter().fold((0.0f64, 0.0f64), |(s, s2), &x| {
        (s + x as f64, s2 + (x as f64).powi(2))
    });
    if s2 > 0.0 { s * s / s2 } else { 0.0 }
}

impl IsWeightSums {
    /// Add one batch: its weights and, per draw, whether the transition is post-change.
    pub(crate) fn add(&mut self, weights: &[f32], new: impl Fn(usize) -> bool) {
        self.batches += 1;
        self.ess += effective_sample_size(weights);
        for (i, &w) in weights.iter().enumerate() {
            self.draws += 1;
            self.weight += w as f64;
            if new(i) {
                self.new_draws += 1;
                self.new_weight += w as f64;
            }
        }
    }

    /// The row since the last one (None when no batch was drawn), and start afresh.
    pub(crate) fn take(&mut self) -> Option<IsWeightRow> {
        let s = std::mem::take(self);
        (s.batches > 0 && s.draws > 0).then(|| IsWeightRow {
            ess: s.ess / s.batches as f64,
            mean_weight: s.weight / s.draws as f64,
            new_draws: s.new_draws as f64 / s.draws as f64,
            new_weight: if s.weight > 0.0 {
                s.new_weight / s.weight
            } else {
                0.0
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn effective_sample_size_and_shares_match_their_definitions() {
        // equal weights: the batch size; one weight dominating: about 1
        assert!((effective_sample_size(&[0.5; 8]) - 8.0).abs() < 1e-12);
        let skewed = [1.0, 1e-3, 1e-3, 1e-3];
        let want = (1.003f64).powi(2) / (1.0 + 3e-6);
        assert!((effective_sample_size(&skewed) - want).abs() < 1e-6);
        let mut s = IsWeightSums::default();
        // two batches: [1, 0.25 | new], [0.5 new, 0.5 new]
        s.add(&[1.0, 0.25], |i| i == 1);
        s.add(&[0.5, 0.5], |_| true);
        let r = s.take().unwrap();
        let ess1 = 1.25f64.powi(2) / (1.0 + 0.0625);
        assert!((r.ess - (ess1 + 2.0) / 2.0).abs() < 1e-12, "{r:?}");
        assert!((r.mean_weight - 2.25 / 4.0).abs() < 1e-12);
        assert!((r.new_draws - 0.75).abs() < 1e-12);
        assert!((r.new_weight - 1.25 / 2.25).abs() < 1e-12);
        // taken: the next row starts afresh
        assert_eq!(s.take(), None);
    }
}
