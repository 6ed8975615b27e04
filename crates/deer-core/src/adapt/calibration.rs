//! The detection threshold mu calibrated on the null the detector sees (an extension; the paper
//! fixes mu). A training reward stream is autocorrelated (an episode's rewards are alike, the policy
//! drifts), so the score S of Eq. 14 is wider on it than on i.i.d. noise and a mu chosen on i.i.d.
//! streams fires without a change. Here the null is the task's own stream without a change, cut into
//! blocks and put back together in random order (the moving-block bootstrap, Kuensch 1989): the
//! copies keep the stream's dependence within a block and its spread between blocks, but have no
//! change point. mu is then the largest score the detector reaches on `steps` such rewards, so the
//! fixed rule with it declares about once per that many steps of a stream like the source.

use anyhow::{Result, bail};
use serde::Serialize;

use super::detector::{Arming, DetectorConfig, scan};
use crate::rng::{Rng, streams};

/// The score's distribution on the bootstrapped null.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NullScores {
    /// Bootstrapped rewards scored, and the block length.
    pub steps: usize,
    pub block: usize,
    /// Scores computed (one every `score_every` rewards once 2m are in).
    pub scores: usize,
    pub median: f64,
    pub q99: f64,
    pub max: f64,
    /// The calibrated threshold: just above the largest null score, capped below ln 2.
    pub threshold: f64,
}

/// A stream of `steps` rewards made of blocks of `block` consecutive rewards of `source`, each
/// block starting at a uniformly drawn position (the moving-block bootstrap).
pub(crate) fn block_bootstrap(source: &[f64], block: usize, steps: usize, rng: &mut Rng) -> Vec<f64> {
    assert!(
        block >= 1 && source.len() >= block,
        "block of {block} in {} rewards",
        source.len()
    );
    let starts = (source.len() - block + 1) as u64;
    let mut out = Vec::with_capacity(steps + block);
    while out.len() < steps {
        let s = rng.below(starts) as usize;
        out.extend_from_slice(&source[s..s + block]);
    }
    out.truncate(steps);
    out
}

/// The detector's scores (every one, arming off) over `steps` bootstrapped rewards of `source`, and
/// the threshold they calibrate.
pub fn null_scores(
    source: &[f64],
    cfg: &DetectorConfig,
    block: usize,
    steps: usize,
    seed: u64,
) -> Result<NullScores> {
    if steps < 2 * cfg.window {
        bail!(
            "--null-steps = {steps} is fewer than two windows (2m = {}): nothing to score",
            2 * cfg.window
        );
    }
    if block == 0 || source.len() < 2 * block {
        bail!(
            "--block = {block}: need 1 <= block and at least two blocks in the {} source rewards",
            source.len()
        );
    }
    let scores = (steps / cfg.score_every.max(1)) as u64;
    crate::mem::check_fits(
        "the null calibration",
        &[
            (
                "its reward stream (--null-steps)",
                (steps as u64).saturating_mul(8),
            ),
            (
                "its scores",
                scores.saturating_mul(std::mem::size_of::<super::detector::ScorePoint>() as u64 + 8),
            ),
            (
                "the change detector's classifiers (hidden, segments)",
                cfg.score_bytes(),
            ),
        ],
    )?;
    let mut rng = Rng::new(seed, streams::DETECTOR_NULL);
    let null = block_bootstrap(source, block, steps, &mut rng);
    // the threshold must not stop the scan: every score is wanted, not declarations
    let probe = DetectorConfig {
        arm: Arming::Always,
        ..cfg.clone()
    };
    let mut s: Vec<f64> = scan(&null, &probe, seed)?.into_iter().map(|p| p.score).collect();
    s.sort_by(f64::total_cmp);
    let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
    let max = *s.last().expect("scan gives at least one score");
    Ok(NullScores {
        steps,
        block,
        scores: s.len(),
        median: at(0.5),
        q99: at(0.99),
        max,
        threshold: calibrated_threshold(max),
    })
}

/// mu from the largest null score: a hair above it (a score equal to mu declares), below ln 2.
pub(crate) fn calibrated_threshold(max_null_score: f64) -> f64 {
    (max_null_score + 1e-3).min(std::f64::consts::LN_2 - 1e-6)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_is_made_of_source_blocks() {
        let source: Vec<f64> = (0..100).map(f64::from).collect();
        let mut rng = Rng::new(1, 0);
        let b = block_bootstrap(&source, 10, 95, &mut rng);
        assert_eq!(b.len(), 95);
        for chunk in b.chunks(10) {
            // each block is a run of consecutive source values
            assert!(chunk.windows(2).all(|w| w[1] == w[0] + 1.0), "{chunk:?}");
        }
    }
}
