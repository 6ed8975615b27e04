//! `[replay]`'s settings: the buffer, which sampler, and PER's and LA3P's constants.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::sampler::SamplerKind;
use super::sampler::section::{Section, Sections};

/// PER (Schaul et al. 2016) constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerConfig {
    /// Priority exponent: P(k) = p_k^alpha / sum_i p_i^alpha (Eq. 17).
    pub alpha: f64,
    /// IS exponent, annealed linearly from beta_start to beta_end over training (Eq. 18).
    pub beta_start: f64,
    pub beta_end: f64,
    /// Added to |TD| so no transition gets priority 0.
    pub eps: f64,
    /// What "max_i w_i" of Eq. 18 ranges over (see `IsNormalisation`).
    pub is_normalisation: IsNormalisation,
}

/// The normaliser of the importance weights, Eq. 18's max_i w_i: both readings exist in public
/// PER implementations (OpenAI baselines, cpprb and TorchRL: the whole buffer; Tianshou and
/// Dopamine: the batch). `mean` divides by the batch's mean weight instead (an option for the
/// study: the weights then average 1 and the loss keeps its scale whatever beta is).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IsNormalisation {
    /// The weight of the buffer's smallest leaf: w_k = (p_k / p_min)^-beta <= 1.
    Buffer,
    /// The batch's largest weight: every batch has a weight of exactly 1.
    #[default]
    Batch,
    /// The batch's mean weight: every batch's weights average exactly 1.
    Mean,
}

impl Default for PerConfig {
    fn default() -> Self {
        PerConfig {
            alpha: 0.6,
            beta_start: 0.4,
            beta_end: 1.0,
            eps: 1e-6,
            is_normalisation: IsNormalisation::default(),
        }
    }
}

/// LA3P (Saglam et al.) constants, as in the official code.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct La3pConfig {
    /// Priority max(|d1|, |d2|).clamp(min = min_priority)^alpha.
    pub alpha: f64,
    pub min_priority: f64,
    /// Share of each update's batch drawn by priority (the rest uniformly); the actor batch drawn
    /// from inverse priorities has the prioritised batch's size.
    pub prioritized_fraction: f64,
    /// Inverse priorities are 1 / (p + inverse_eps).
    pub inverse_eps: f64,
}

impl Default for La3pConfig {
    fn default() -> Self {
        La3pConfig {
            alpha: 0.4,
            min_priority: 1.0,
            prioritized_fraction: 0.5,
            inverse_eps: 1e-6,
        }
    }
}

/// Unknown keys are refused by the samplers' tables (`Sections`), which take every key that is not
/// a field here and name the valid ones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayConfig {
    #[serde(default = "default_capacity")]
    pub capacity: usize,
    /// Which sampler (`SamplerKind`).
    #[serde(default)]
    pub sampler: SamplerKind,
    #[serde(default)]
    pub per: PerConfig,
    #[serde(default)]
    pub la3p: La3pConfig,
    /// The tables of the samplers added after the study's first records (`[replay.geom]`, ...),
    /// each defined in its sampler's file and registered by its line (`sampler::section`): present
    /// when the sampler reads them (`with_read_sections`) or when set. Read through `section`.
    #[serde(flatten)]
    pub sections: Sections,
}

fn default_capacity() -> usize {
    1_000_000
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: default_capacity(),
            sampler: SamplerKind::Uniform,
            per: PerConfig::default(),
            la3p: La3pConfig::default(),
            sections: Sections::default(),
        }
    }
}

impl ReplayConfig {
    /// The keys of `[replay]` that are fields here (the samplers' tables aside).
    pub const KEYS: &[&str] = &["capacity", "sampler", "per", "la3p"];

    pub fn validate(&self) -> Result<()> {
        if self.capacity == 0 {
            bail!("replay.capacity must be at least 1");
        }
        let p = &self.per;
        let unit = |name: &str, v: f64| -> Result<()> {
            if !(v > 0.0 && v <= 1.0) {
                bail!("{name} = {v} must be in (0, 1]");
            }
            Ok(())
        };
        unit("replay.per.alpha", p.alpha)?;
        // beta = 0: no importance-sampling correction (the PER paper's range is [0, 1])
        for (name, v) in [
            ("replay.per.beta_start", p.beta_start),
            ("replay.per.beta_end", p.beta_end),
        ] {
            if !(0.0..=1.0).contains(&v) {
                bail!("{name} = {v} must be in [0, 1]");
            }
        }
        if !(p.eps > 0.0 && p.eps.is_finite()) {
            bail!("replay.per.eps = {} must be > 0", p.eps);
        }
        let l = &self.la3p;
        unit("replay.la3p.alpha", l.alpha)?;
        if !(l.prioritized_fraction > 0.0 && l.prioritized_fraction < 1.0) {
            bail!(
                "replay.la3p.prioritized_fraction = {} must be in (0, 1)",
                l.prioritized_fraction
            );
        }
        if !(l.min_priority > 0.0 && l.min_priority.is_finite()) {
            bail!("replay.la3p.min_priority = {} must be > 0", l.min_priority);
        }
        if !(l.inverse_eps > 0.0 && l.inverse_eps.is_finite()) {
            bail!("replay.la3p.inverse_eps = {} must be > 0", l.inverse_eps);
        }
        self.sections.validate(self.sampler)
    }

    /// A sampler's table `[replay.NAME]` (its defaults when absent).
    pub fn section<T: Section>(&self) -> T {
        self.sections.get()
    }

    /// The config with the tables its sampler reads filled in with their defaults, so a run's
    /// config.toml shows every setting it ran under.
    pub fn with_read_sections(mut self) -> ReplayConfig {
        for name in self.sampler.reads() {
            self.sections.or_defaults(name);
        }
        self
    }
}
