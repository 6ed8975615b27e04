//! DEER's change detector (paper section 2.3, Eqs. 12-14): density-ratio estimation with a binary
//! classifier on two adjacent windows of the reward stream.
//!
//! Each window of `m` rewards is cut into `segments` equal segments; each segment is one sample (its
//! `quantiles` evenly spaced empirical quantiles, or with `quantiles = 0` its m / segments rewards in
//! time order), labelled 0 (reference window, steps t-2m+1..t-m) or 1 (test
//! window, t-m+1..t). The samples are standard-scaled; an MLP [100, 100] (ReLU, logistic output,
//! Adam, L2 1.0, at most 50 full-batch iterations, as the public `roerich` library's
//! `ChangePointDetectionClassifier`; its learning rate 0.1 is `lr`, default 1e-3 here) is fitted on
//! a stratified half and predicts the other half, then the halves swap, so every sample gets an
//! out-of-sample probability. The Jensen-Shannon score of Eq. 14 follows.
//!
//! Arming (an extension; the paper is silent): Eq. 11 assumes a fixed policy, but early in training
//! the reward stream moves with learning alone. `arm` decides when a score over the threshold may
//! declare a change: always (the paper's rule), after a number of rewards (the default: 3000, again
//! after every declaration, so a recovery is not declared as a change), once the stream's level
//! has flattened, or, `first`, after `arm_after` rewards and then not again until the return has
//! recovered from the declared change (so the first declaration's boundary is kept through the
//! adaptation). On the training streams of docs/deer.md the default removes the declaration that
//! the paper's rule makes right after learning starts, and finds the same changes.

use std::collections::VecDeque;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// The detector's settings (`[replay.deer]` in a config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Window size m (reference and test windows each hold m rewards).
    pub window: usize,
    /// Segments per window (samples per class); m must be a multiple of it.
    pub segments: usize,
    /// Detection threshold mu on the score S (S <= ln 2 = 0.693).
    pub threshold: f64,
    /// Compute the score every this many rewards (the classifier is refitted each time).
    pub score_every: usize,
    /// Classifier hidden layers, learning rate, L2 penalty and iteration cap.
    pub hidden: Vec<usize>,
    pub lr: f64,
    pub l2: f64,
    pub max_iter: usize,
    /// Each sample is `quantiles` evenly spaced empirical quantiles of its segment's rewards (0: the
    /// raw rewards in time order): the classifier then compares reward distributions, not gait
    /// phases, over few features it can learn from a handful of samples.
    pub quantiles: usize,
    /// When a score over the threshold may declare a change (extension, see the module notes).
    pub arm: Arming,
    /// `arm = "after"`: rewards of the stream before the first declaration may happen, and again
    /// after each declaration (a refractory period, so a recovery is not declared as a change).
    /// `arm = "first"`: the same wait before the first declaration.
    pub arm_after: u64,
    /// `arm = "first"`: after a declaration, re-arm after this many rewards even when the return has
    /// not recovered (0: only on recovery).
    pub first_hold: u64,
    /// `arm = "plateau"`: the stream is flat when the means of its last two blocks of this many
    /// rewards differ by less than `plateau_tolerance` times the larger block's mean |reward|...
    pub plateau_window: usize,
    /// ... (relative change of the mean reward between consecutive blocks).
    pub plateau_tolerance: f64,
}

/// When the detector may declare (`[replay.deer.detector] arm`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arming {
    /// From the first score on (the paper's rule).
    Always,
    /// After `arm_after` rewards, at the start and after every declaration (the default).
    #[default]
    After,
    /// Once the stream has flattened (`plateau_window`, `plateau_tolerance`), at the start and after
    /// every declaration.
    Plateau,
    /// After `arm_after` rewards at the start; after a declaration, once the return has recovered
    /// (`recovered`) or `first_hold` rewards have passed, so a declaration's boundary stays through
    /// the adaptation that follows it.
    First,
}

impl Arming {
    pub fn name(self) -> &'static str {
        match self {
            Arming::Always => "always",
            Arming::After => "after",
            Arming::Plateau => "plateau",
            Arming::First => "first",
        }
    }
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            window: 500,
            segments: 10,
            threshold: 0.25,
            score_every: 50,
            hidden: vec![100, 100],
            lr: 1e-3,
            l2: 1.0,
            max_iter: 50,
            quantiles: 5,
            arm: Arming::default(),
            arm_after: 3000,
            first_hold: 0,
            plateau_window: 2500,
            plateau_tolerance: 0.05,
        }
    }
}

impl DetectorConfig {
    /// Bytes one score allocates at most: `window_score` fits two classifiers at once (its two
    /// folds), each with its weights, Adam's two moments and a gradient, and the activations and
    /// deltas of its half of the `2 * segments` samples; counted in f64, the wider path.
    pub fn score_bytes(&self) -> u64 {
        let features = match self.quantiles {
            0 => self.window / self.segments.max(1),
            q => q,
        };
        let mut dims = vec![features as u64];
        dims.extend(self.hidden.iter().map(|&h| h as u64));
        dims.push(1);
        let weights = dims
            .windows(2)
            .map(|w| w[0].saturating_mul(w[1]).saturating_add(w[1]))
            .fold(0, u64::saturating_add);
        let samples = self.segments as u64;
        let widest = dims.iter().copied().max().unwrap_or(1);
        let widths = dims.iter().copied().fold(0, u64::saturating_add);
        let acts = samples.saturating_mul(widths.saturating_add(widest.saturating_mul(2)));
        16u64.saturating_mul(weights.saturating_mul(4).saturating_add(acts))
    }

    /// Refuse a detector whose scores would not fit in the memory available now (a clear error
    /// naming `{what}hidden`, not an allocator abort at the first score).
    pub fn check_memory(&self, what: &str) -> Result<()> {
        let part = format!("the change detector's classifiers ({what}hidden, {what}segments)");
        crate::mem::check_fits("the change detector", &[(&part, self.score_bytes())])
    }

    /// Check the settings; errors name each field as `{what}<field>` (`what` = "replay.deer.detector."
    /// in a config, "--" on the command line).
    pub fn validate(&self, what: &str) -> Result<()> {
        if self.segments < 2 {
            bail!(
                "{what}segments = {} must be at least 2 (each half needs one sample per window)",
                self.segments
            );
        }
        if self.window < self.segments || !self.window.is_multiple_of(self.segments) {
            bail!(
                "{what}window = {} must be a positive multiple of {what}segments = {}",
                self.window,
                self.segments
            );
        }
        let max = std::f64::consts::LN_2;
        if !(self.threshold > 0.0 && self.threshold < max) {
            bail!(
                "{what}threshold = {} is outside the score's range: choose mu in (0, ln 2 = {max:.4})",
                self.threshold
            );
        }
        if self.score_every == 0 {
            bail!("{what}score_every must be at least 1");
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            bail!(
                "{what}hidden = {:?}: need at least one layer, every width >= 1",
                self.hidden
            );
        }
        if !(self.lr > 0.0 && self.lr.is_finite() && self.l2 >= 0.0 && self.l2.is_finite()) {
            bail!("{what}lr must be > 0 and {what}l2 >= 0");
        }
        if self.max_iter == 0 {
            bail!("{what}max_iter must be at least 1");
        }
        if self.arm == Arming::Plateau
            && (self.plateau_window < 2
                || !(self.plateau_tolerance > 0.0 && self.plateau_tolerance.is_finite()))
        {
            bail!(
                "{what}plateau_window = {} must be at least 2 and {what}plateau_tolerance = {} > 0",
                self.plateau_window,
                self.plateau_tolerance
            );
        }
        if self.quantiles > self.window / self.segments {
            bail!(
                "{what}quantiles = {} is more than a segment's {} rewards",
                self.quantiles,
                self.window / self.segments
            );
        }
        Ok(())
    }
}

use super::classifier::{Mlp, Real};

/// `arm = "first"`: the return has recovered when the stream's level is back within this share of
/// its level before the change point.
pub const RECOVERED: f64 = 0.1;

/// Eq. 14: `S = ln 2 + 1/(2 n_te) sum_te log f(r) + 1/(2 n_rf) sum_rf log(1 - f(r))`, with f the
/// classifier's out-of-sample probability of "test window" and log(p + 1e-3) for safety (roerich).
pub fn js_score(p_test: &[f64], p_ref: &[f64]) -> f64 {
    let te: f64 = p_test.iter().map(|p| (p + 1e-3).ln()).sum::<f64>() / (2.0 * p_test.len() as f64);
    let rf: f64 = p_ref.iter().map(|p| (1.0 - p + 1e-3).ln()).sum::<f64>() / (2.0 * p_ref.len() as f64);
    std::f64::consts::LN_2 + te + rf
}

/// `q` evenly spaced empirical quantiles (levels (i + 0.5) / q, linear interpolation) of a segment.
pub(crate) fn segment_quantiles(seg: &[f64], q: usize) -> Vec<f64> {
    let mut s = seg.to_vec();
    s.sort_unstable_by(f64::total_cmp);
    let last = (s.len() - 1) as f64;
    (0..q)
        .map(|i| {
            let pos = (i as f64 + 0.5) / q as f64 * last;
            let (lo, frac) = (pos.floor() as usize, pos.fract());
            let hi = (lo + 1).min(s.len() - 1);
            s[lo] + frac * (s[hi] - s[lo])
        })
        .collect()
}

/// The values times the power of two that brings their largest magnitude into [0.5, 1) (an exact
/// rescaling: the same stream at any scale gives the same features up to that power of two).
fn to_unit_scale(mut v: Vec<f64>) -> Vec<f64> {
    let m = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if m > 0.0 && m.is_finite() {
        let e = m.log2().floor() as i32 + 1;
        // two steps, so neither factor overflows for exponents near the ends of the range
        let (a, b) = (-e / 2, -e - (-e / 2));
        for x in v.iter_mut() {
            *x = *x * 2f64.powi(a) * 2f64.powi(b);
        }
    }
    v
}

/// The score S of a reference window and the test window after it (each `m` rewards, in time order),
/// with the classifier in f32 (the fast path).
pub fn window_score(reference: &[f64], test: &[f64], cfg: &DetectorConfig, rng: &mut Rng) -> f64 {
    window_score_in::<f32>(reference, test, cfg, rng, |m, x, y, c| m.fit(x, y, c))
}

/// The same score with the classifier in f64 (the reference the f32 path is tested against).
pub fn window_score_f64(reference: &[f64], test: &[f64], cfg: &DetectorConfig, rng: &mut Rng) -> f64 {
    window_score_in::<f64>(reference, test, cfg, rng, |m, x, y, c| m.fit(x, y, c))
}

fn window_score_in<T: Real>(
    reference: &[f64],
    test: &[f64],
    cfg: &DetectorConfig,
    rng: &mut Rng,
    fit: impl Fn(&mut Mlp<T>, &[T], &[T], &DetectorConfig) + Sync,
) -> f64 {
    let k = cfg.segments;
    let d = reference.len() / k;
    // samples: k reference segments (label 0), then k test segments (label 1), standard-scaled per
    // feature; the rewards are first brought to magnitude ~1 by a power of two (exact), so the score
    // does not depend on the reward's scale and no square overflows or underflows
    let raw: Vec<f64> = reference[..k * d].iter().chain(&test[..k * d]).copied().collect();
    let raw = to_unit_scale(raw);
    let n = 2 * k;
    let (mut x, d) = match cfg.quantiles {
        0 => (raw, d),
        q => {
            let mut x = Vec::with_capacity(n * q);
            for seg in raw.chunks_exact(d) {
                x.extend(segment_quantiles(seg, q));
            }
            (x, q)
        }
    };
    for j in 0..d {
        let mean = (0..n).map(|i| x[i * d + j]).sum::<f64>() / n as f64;
        let var = (0..n).map(|i| (x[i * d + j] - mean).powi(2)).sum::<f64>() / n as f64;
        let sd = if var > 0.0 { var.sqrt() } else { 1.0 };
        for i in 0..n {
            x[i * d + j] = (x[i * d + j] - mean) / sd;
        }
    }
    // a stratified random split of each class into two halves
    let mut halves = [Vec::new(), Vec::new()];
    for class in 0..2 {
        let mut idx: Vec<usize> = (class * k..(class + 1) * k).collect();
        for i in (1..idx.len()).rev() {
            idx.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let (a, b) = idx.split_at(k / 2);
        halves[0].extend_from_slice(a);
        halves[1].extend_from_slice(b);
    }
    let mut dims = vec![d];
    dims.extend_from_slice(&cfg.hidden);
    dims.push(1);
    let gather = |ids: &[usize]| -> Vec<T> {
        ids.iter()
            .flat_map(|&i| x[i * d..(i + 1) * d].iter().map(|&v| T::of(v)))
            .collect()
    };
    // both folds' initialisations drawn in fold order, then the two fits on two threads
    let inits = [Mlp::<T>::new(&dims, rng), Mlp::<T>::new(&dims, rng)];
    let fold = |f: usize, mut mlp: Mlp<T>| -> Vec<(usize, f64)> {
        let (train, eval) = (&halves[f], &halves[1 - f]);
        let labels: Vec<T> = train.iter().map(|&i| T::of((i >= k) as u8 as f64)).collect();
        fit(&mut mlp, &gather(train), &labels, cfg);
        eval.iter()
            .copied()
            .zip(mlp.predict(&gather(eval), eval.len()))
            .collect()
    };
    let [m0, m1] = inits;
    let (a, b) = rayon::join(|| fold(0, m0), || fold(1, m1));
    let (mut p_test, mut p_ref) = (Vec::new(), Vec::new());
    for (i, p) in a.into_iter().chain(b) {
        if i >= k { p_test.push(p) } else { p_ref.push(p) }
    }
    js_score(&p_test, &p_ref)
}

/// One score of the stream, as logged in detector.csv.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScorePoint {
    /// Rewards seen so far (the stream index t).
    pub t: u64,
    pub score: f64,
    /// A change point declared now, at stream index t - m.
    pub change_at: Option<u64>,
}

/// Block means of the stream for `arm = "plateau"`: the current block's sums and the previous
/// block's mean.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Plateau {
    n: u64,
    #[serde(with = "crate::checkpoint::bits")]
    sum: f64,
    #[serde(with = "crate::checkpoint::bits")]
    sum_sq: f64,
    /// The previous full block's (mean, standard deviation).
    #[serde(with = "crate::checkpoint::bits::opt_pair")]
    previous: Option<(f64, f64)>,
}

impl Plateau {
    /// Add a reward; at the end of each block, whether the level is flat against the previous block:
    /// |mean - previous mean| < tolerance * max(|mean|, |previous mean|, pooled sd).
    fn push(&mut self, r: f64, window: usize, tolerance: f64) -> bool {
        self.n += 1;
        self.sum += r;
        self.sum_sq += r * r;
        if self.n < window as u64 {
            return false;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let sd = (self.sum_sq / n - mean * mean).max(0.0).sqrt();
        let flat = self.previous.is_some_and(|(m0, sd0)| {
            let scale = mean.abs().max(m0.abs()).max(0.5 * (sd + sd0));
            (mean - m0).abs() < tolerance * scale
        });
        *self = Plateau {
            previous: Some((mean, sd)),
            ..Plateau::default()
        };
        flat
    }
}

/// The online detector over one reward stream.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Detector {
    cfg: DetectorConfig,
    /// The last 2m rewards.
    #[serde(with = "crate::checkpoint::bits::seq")]
    recent: VecDeque<f64>,
    /// Rewards pushed so far.
    t: u64,
    /// After a declaration at t_d, no new one before t_d + 2m: by then both windows hold only rewards
    /// from after the declaration, so one change gives one declaration.
    armed_at: u64,
    /// The arming rule's state: whether it allows declarations now (see `Arming`), and the stream
    /// index of the latest declaration (0 before any).
    armed: bool,
    #[serde(default)]
    since: u64,
    plateau: Plateau,
    /// `arm = "first"`: the mean reward of the m rewards before the latest declared change point.
    #[serde(default, with = "crate::checkpoint::bits::opt")]
    level_before: Option<f64>,
    /// The latest score (0 before the first).
    #[serde(with = "crate::checkpoint::bits")]
    last_score: f64,
    rng: Rng,
}

impl Detector {
    pub fn new(cfg: &DetectorConfig, seed: u64) -> Result<Detector> {
        cfg.validate("replay.deer.detector.")?;
        Ok(Detector {
            cfg: cfg.clone(),
            recent: VecDeque::with_capacity(2 * cfg.window + 1),
            t: 0,
            armed_at: 0,
            armed: cfg.arm == Arming::Always,
            since: 0,
            plateau: Plateau::default(),
            level_before: None,
            last_score: 0.0,
            rng: Rng::new(seed, crate::rng::streams::DETECTOR),
        })
    }

    /// Check a state read from outside (a Python `load_state_dict`, a file) as `new` checks its
    /// settings: the settings themselves and their memory, at most the 2m rewards the windows hold,
    /// every reward, score and plateau sum finite, the stream index no less than the rewards held.
    /// Errors name each field as `{what}<field>`.
    pub fn check_state(&self, what: &str) -> Result<()> {
        self.cfg.validate(what)?;
        self.cfg.check_memory(what)?;
        let held = self.recent.len();
        if held > 2 * self.cfg.window || (held as u64) > self.t {
            bail!(
                "the state holds {held} recent rewards after {} pushed: at most min(2 {what}window = {}, pushed)",
                self.t,
                2 * self.cfg.window
            );
        }
        let p = &self.plateau;
        let sums = [p.sum, p.sum_sq, self.last_score];
        let previous = p.previous.map_or([0.0, 0.0], |(m, s)| [m, s]);
        let finite = |x: &f64| x.is_finite();
        if !self.recent.iter().all(finite)
            || !sums.iter().chain(&previous).all(finite)
            || !self.level_before.is_none_or(|x| x.is_finite())
        {
            bail!("the state holds a reward, score or running sum that is not finite");
        }
        Ok(())
    }

    /// Replace the settings (after loading a checkpoint: the config file is the source of truth).
    pub fn set_config(&mut self, cfg: &DetectorConfig) {
        self.cfg = cfg.clone();
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.cfg
    }
    pub fn last_score(&self) -> f64 {
        self.last_score
    }
    pub fn len(&self) -> u64 {
        self.t
    }
    pub fn is_empty(&self) -> bool {
        self.t == 0
    }

    /// Update the arming rule with one more reward.
    fn arm(&mut self, reward: f64) {
        match self.cfg.arm {
            Arming::Always => self.armed = true,
            Arming::After => self.armed = self.t >= self.since + self.cfg.arm_after,
            Arming::Plateau => {
                let flat = self
                    .plateau
                    .push(reward, self.cfg.plateau_window, self.cfg.plateau_tolerance);
                self.armed |= flat;
            }
            Arming::First => match self.level_before {
                // before the first declaration (and once recovered: armed stays set)
                None => self.armed |= self.t >= self.since + self.cfg.arm_after,
                Some(level) => {
                    let hold = self.cfg.first_hold;
                    let held_enough = hold > 0 && self.t >= self.since + hold;
                    if held_enough || self.recovered(level) {
                        self.armed = true;
                        self.level_before = None;
                    }
                }
            },
        }
    }

    /// `arm = "first"`: whether the return has come back to 90 % of its level before the change
    /// point: the latest m rewards, all after the declaration, average at least
    /// `level - RECOVERED |level|` (the study's recovery rule, on the reward stream).
    fn recovered(&self, level: f64) -> bool {
        let m = self.cfg.window;
        if self.t < self.since + m as u64 || self.recent.len() < m {
            return false;
        }
        let last = self.recent.iter().rev().take(m).sum::<f64>() / m as f64;
        last >= level - RECOVERED * level.abs()
    }

    /// Take in a stream's history without scoring it (a branch of a run without a detector): the
    /// windows and the arming rule's state end as if the rewards had been pushed, and no change is
    /// declared in them.
    pub fn warm(&mut self, rewards: &[f64]) {
        for &r in rewards {
            self.recent.push_back(r);
            if self.recent.len() > 2 * self.cfg.window {
                self.recent.pop_front();
            }
            self.t += 1;
            self.arm(r);
        }
    }

    /// Push one reward; on the scoring cadence (with 2m rewards seen) returns the new score and,
    /// when S >= mu and the detector is armed, the change point t - m.
    pub fn push(&mut self, reward: f64) -> Option<ScorePoint> {
        let m = self.cfg.window;
        self.recent.push_back(reward);
        if self.recent.len() > 2 * m {
            self.recent.pop_front();
        }
        self.t += 1;
        self.arm(reward);
        if self.recent.len() < 2 * m || !self.t.is_multiple_of(self.cfg.score_every as u64) {
            return None;
        }
        let (a, b) = self.recent.as_slices();
        let all: Vec<f64> = a.iter().chain(b).copied().collect();
        let score = window_score(&all[..m], &all[m..], &self.cfg, &mut self.rng);
        self.last_score = score;
        let fire = score >= self.cfg.threshold && self.t >= self.armed_at && self.armed;
        let change_at = fire.then(|| {
            self.armed_at = self.t + 2 * m as u64;
            self.since = self.t;
            if self.cfg.arm == Arming::First {
                self.level_before = Some(all[..m].iter().sum::<f64>() / m as f64);
            }
            if self.cfg.arm != Arming::Always {
                // wait (for the post-change level to settle, or arm_after rewards) before the next
                self.armed = false;
                self.plateau = Plateau::default();
            }
            self.t - m as u64
        });
        Some(ScorePoint {
            t: self.t,
            score,
            change_at,
        })
    }
}

/// Run a detector over a whole stream: every score computed (for `deer detect` and the tests).
pub fn scan(rewards: &[f64], cfg: &DetectorConfig, seed: u64) -> Result<Vec<ScorePoint>> {
    if rewards.len() < 2 * cfg.window {
        bail!(
            "{} rewards are fewer than two windows of {} (2m = {}): nothing to score",
            rewards.len(),
            cfg.window,
            2 * cfg.window
        );
    }
    let mut d = Detector::new(cfg, seed)?;
    Ok(rewards.iter().filter_map(|&r| d.push(r)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn js_score_of_perfect_and_useless_classifiers() {
        // perfect: f = 1 on test, 0 on reference -> ln 2 + ln(1.001) (the 1e-3 guard)
        let s = js_score(&[1.0; 5], &[0.0; 5]);
        assert!((s - (std::f64::consts::LN_2 + 1.001f64.ln())).abs() < 1e-12);
        // chance: f = 1/2 everywhere -> ln 2 + ln(0.501) ~ 0.002
        let s = js_score(&[0.5; 5], &[0.5; 5]);
        assert!((s - (std::f64::consts::LN_2 + 0.501f64.ln())).abs() < 1e-12);
    }

    #[test]
    fn classifier_learns_a_separable_problem() {
        let cfg = DetectorConfig::default();
        let mut rng = Rng::new(1, 2);
        let x: Vec<f64> = (0..20)
            .flat_map(|i| vec![if i < 10 { -1.0 } else { 1.0 }; 4])
            .collect();
        let y: Vec<f64> = (0..20).map(|i| (i >= 10) as u8 as f64).collect();
        let mut m = Mlp::<f64>::new(&[4, 100, 100, 1], &mut rng);
        m.fit(&x, &y, &cfg);
        let p = m.predict(&x, 20);
        assert!(
            p[..10].iter().all(|&p| p < 0.5) && p[10..].iter().all(|&p| p > 0.5),
            "{p:?}"
        );
    }

    #[test]
    fn bad_settings_are_named() {
        let e = |c: DetectorConfig| format!("{:#}", c.validate("replay.deer.detector.").unwrap_err());
        let base = DetectorConfig::default();
        assert!(
            e(DetectorConfig {
                segments: 0,
                ..base.clone()
            })
            .contains("segments")
        );
        assert!(
            e(DetectorConfig {
                window: 505,
                ..base.clone()
            })
            .contains("multiple")
        );
        assert!(
            e(DetectorConfig {
                threshold: 0.9,
                ..base.clone()
            })
            .contains("ln 2")
        );
    }
}
