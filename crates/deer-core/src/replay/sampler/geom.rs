//! Truncated Geometric replay (Korniak et al. 2026, "When Does Non-Uniform Replay Matter in
//! Reinforcement Learning?", arXiv:2605.10236): the held transition at position i, from the oldest
//! (0) to the newest (n - 1), is drawn with probability proportional to 2^(k i), k = alpha /
//! capacity (the authors' code: `ExponentialSampler(alpha, max_steps = max_length)`), with unit
//! weights and no priorities. A recency sampler that needs no detector.
//!
//! The draw inverts the pmf's CDF exactly (`geom_position`). The authors' code inverts it one place
//! off (`floor(log2(1 + r (2^k - 1)) / k) - 1`, clipped), so there the oldest transition gets the
//! mass of two positions and the newest none; at a buffer of thousands the two differ by one
//! position's probability.

use std::ops::Range;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::{Sample, Sampler, SamplerKind, Section, TrainBatch, check_batch};
use crate::replay::storage::ReplayBuffer;
use crate::rng::Rng;

/// `[replay.geom]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeomConfig {
    /// The recency exponent: position i weighs 2^(alpha i / capacity), so the newest transition of
    /// a full buffer is 2^alpha times as likely as the oldest (0: uniform; the authors' default 4).
    pub alpha: f64,
}

impl Default for GeomConfig {
    fn default() -> Self {
        GeomConfig { alpha: 4.0 }
    }
}

/// The largest alpha accepted: 2^1000 is still a finite f64, and at 1000 the last thousandth of a
/// full buffer already holds half the mass.
pub const MAX_GEOM_ALPHA: f64 = 1000.0;

impl Section for GeomConfig {
    const NAME: &'static str = "geom";
    const DOCS: &'static [(&'static str, &'static str)] = &[(
        "replay.geom.alpha",
        "Truncated Geometric: position i of n (oldest 0) weighs 2^(alpha i / capacity); 0 is uniform (its authors: 4)",
    )];
    const TOKEN: Option<(char, &'static str)> = Some(('g', "alpha"));

    fn validate(&self, _: SamplerKind) -> Result<()> {
        if !(self.alpha >= 0.0 && self.alpha <= MAX_GEOM_ALPHA) {
            bail!(
                "replay.geom.alpha = {} must be in [0, {MAX_GEOM_ALPHA}] (0 is uniform, the authors' default 4)",
                self.alpha
            );
        }
        Ok(())
    }
}

impl GeomConfig {
    /// The per-position exponent k = alpha / capacity.
    pub fn k(&self, capacity: usize) -> f64 {
        self.alpha / capacity as f64
    }
}

/// The pmf of the position i in [0, n) of a held transition: 2^(k i) (2^k - 1) / (2^(k n) - 1), or
/// 1 / n at k = 0.
pub fn geom_pmf(i: usize, n: usize, k: f64) -> f64 {
    if k == 0.0 {
        return 1.0 / n as f64;
    }
    let l = k * std::f64::consts::LN_2;
    ((i as f64 * l).exp() * l.exp_m1()) / (n as f64 * l).exp_m1()
}

/// The position whose CDF interval holds u in [0, 1): floor(ln(1 + u (2^(k n) - 1)) / (k ln 2)),
/// the inverse of F(i) = (2^(k (i + 1)) - 1) / (2^(k n) - 1) (ln_1p and exp_m1 keep it exact for
/// small k n).
pub fn geom_position(u: f64, n: usize, k: f64) -> usize {
    if k == 0.0 {
        return ((u * n as f64) as usize).min(n - 1);
    }
    let l = k * std::f64::consts::LN_2;
    let x = (u * (n as f64 * l).exp_m1()).ln_1p() / l;
    (x as usize).min(n - 1)
}

pub(super) struct Geom {
    k: f64,
}

impl Geom {
    pub(super) fn new(cfg: &GeomConfig, capacity: usize) -> Result<Geom> {
        cfg.validate(SamplerKind::Geom)?;
        Ok(Geom { k: cfg.k(capacity) })
    }
}

impl Sampler for Geom {
    fn kind(&self) -> SamplerKind {
        SamplerKind::Geom
    }
    fn on_insert(&mut self, _: &ReplayBuffer, _: Range<u64>) -> Result<()> {
        Ok(())
    }
    fn sample(
        &mut self,
        buffer: &ReplayBuffer,
        batch: usize,
        _: f64,
        rng: &mut Rng,
    ) -> Result<Vec<TrainBatch>> {
        check_batch(buffer, batch)?;
        let n = buffer.len();
        let oldest = buffer.inserted() - n as u64;
        let ids: Vec<u64> = (0..batch)
            .map(|_| oldest + geom_position(rng.uniform(), n, self.k) as u64)
            .collect();
        let slots = ids.iter().map(|&id| buffer.slot_of(id)).collect();
        let s = Sample {
            slots,
            ids,
            weights: vec![1.0; batch],
        };
        Ok(TrainBatch::one(s, false))
    }
    /// Stateless: the layout every sampler's checkpoint section has.
    fn save(&self, w: &mut crate::checkpoint::Writer, prefix: &str) {
        w.array(&format!("{prefix}.seen_at_last_sample"), &[0u64]);
    }
    fn load(&mut self, r: &crate::checkpoint::Reader, prefix: &str) -> Result<()> {
        let [_] = r.fixed::<u64, 1>(&format!("{prefix}.seen_at_last_sample"))?;
        Ok(())
    }
}
