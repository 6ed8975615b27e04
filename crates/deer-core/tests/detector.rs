//! DEER's change detector on synthetic autocorrelated streams, the kind a training reward stream is
//! (docs/deer.md, "On training streams"): AR(1) noise, and episode-structured rewards (each episode
//! its own level) with and without a slow drift. The paper's fixed mu = 0.25 was chosen on i.i.d.
//! noise and fires on such streams without any change; a mu calibrated on the block-bootstrapped
//! null of a stream of the same kind (`deer detect --null-steps`) does not, and still declares a
//! shift of the stated size within 2m.

use deer_core::adapt::calibration::null_scores;
use deer_core::adapt::detector::{Arming, DetectorConfig, scan};
use deer_core::rng::Rng;

const M: usize = 500;

/// AR(1) noise with unit stationary variance, plus `shift` from step `at` on.
fn ar1(n: usize, phi: f64, seed: u64, at: usize, shift: f64) -> Vec<f64> {
    let mut rng = Rng::new(seed, 1);
    let s = (1.0 - phi * phi).sqrt();
    let mut x = 0.0;
    (0..n)
        .map(|i| {
            x = phi * x + s * rng.normal();
            x + if i >= at { shift } else { 0.0 }
        })
        .collect()
}

/// Episodes of `len` rewards, each at its own level (sd 1) with noise (sd 0.5) around it, a linear
/// drift of `drift` over the stream, and `shift` from step `at` on.
fn episodes(n: usize, len: usize, seed: u64, drift: f64, at: usize, shift: f64) -> Vec<f64> {
    let mut rng = Rng::new(seed, 2);
    let mut level = 0.0;
    (0..n)
        .map(|i| {
            if i % len == 0 {
                level = rng.normal();
            }
            let trend = drift * i as f64 / n as f64;
            level + 0.5 * rng.normal() + trend + if i >= at { shift } else { 0.0 }
        })
        .collect()
}

/// Declaration steps (stream index of the declaration, change point + m).
fn declarations(stream: &[f64], cfg: &DetectorConfig) -> Vec<u64> {
    let points = scan(stream, cfg, 7).unwrap();
    points
        .iter()
        .filter_map(|p| p.change_at)
        .map(|c| c + M as u64)
        .collect()
}

/// The default detector with mu calibrated on 100k bootstrapped rewards of `source`.
fn calibrated(source: &[f64]) -> DetectorConfig {
    let base = DetectorConfig::default();
    let null = null_scores(source, &base, M, 100_000, 3).unwrap();
    assert!(null.threshold > null.q99 && null.q99 >= null.median, "{null:?}");
    DetectorConfig {
        threshold: null.threshold,
        ..base
    }
}

/// Every shifted stream declares its change within (T, T + 2m].
fn finds_each_shift(cfg: &DetectorConfig, streams: impl Iterator<Item = Vec<f64>>, at: u64, what: &str) {
    for (k, s) in streams.enumerate() {
        let d = declarations(&s, cfg);
        assert!(
            d.iter().any(|&x| x > at && x <= at + 2 * M as u64),
            "{what} #{k}: no declaration within 2m of {at} at mu = {:.3}: {d:?}",
            cfg.threshold
        );
    }
}

#[test]
fn the_paper_threshold_fires_on_episode_noise_and_a_calibrated_one_does_not() {
    let (source, held_out) = (
        episodes(60_000, 200, 1, 0.0, usize::MAX, 0.0),
        episodes(60_000, 200, 2, 0.0, usize::MAX, 0.0),
    );
    let paper = DetectorConfig {
        arm: Arming::Always,
        ..DetectorConfig::default()
    };
    let fixed = declarations(&held_out, &paper);
    assert!(
        fixed.len() >= 5,
        "mu = 0.25 on episode-structured noise: {fixed:?}"
    );
    let cfg = calibrated(&source);
    assert!(cfg.threshold > paper.threshold, "{}", cfg.threshold);
    let d = declarations(&held_out, &cfg);
    assert!(
        d.len() <= 1,
        "calibrated mu = {:.3} fires on stationary episodes: {d:?}",
        cfg.threshold
    );
}

#[test]
fn a_calibrated_threshold_ignores_ar1_noise_and_finds_a_two_sd_shift() {
    let cfg = calibrated(&ar1(60_000, 0.9, 1, usize::MAX, 0.0));
    let d = declarations(&ar1(60_000, 0.9, 2, usize::MAX, 0.0), &cfg);
    assert!(
        d.len() <= 1,
        "calibrated mu = {:.3} on stationary AR(1): {d:?}",
        cfg.threshold
    );
    finds_each_shift(
        &cfg,
        (3..6).map(|s| ar1(20_000, 0.9, s, 10_000, 2.0)),
        10_000,
        "AR(1) + 2 sd",
    );
}

#[test]
fn a_calibrated_threshold_ignores_a_slow_drift_and_finds_a_shift_of_four_episode_sds() {
    let cfg = calibrated(&episodes(60_000, 50, 1, 0.0, usize::MAX, 0.0));
    let d = declarations(&episodes(60_000, 50, 2, 0.5, usize::MAX, 0.0), &cfg);
    assert!(
        d.len() <= 1,
        "calibrated mu = {:.3} on drifting episodes: {d:?}",
        cfg.threshold
    );
    let shifted = (3..6).map(|s| episodes(20_000, 50, s, 0.0, 10_000, 4.0));
    finds_each_shift(&cfg, shifted, 10_000, "episodes + 4 sd");
}

/// Levels of a stream: (rewards, mean) pieces, with i.i.d. noise of sd 0.3.
fn piecewise(pieces: &[(usize, f64)], seed: u64) -> Vec<f64> {
    let mut rng = Rng::new(seed, 3);
    pieces
        .iter()
        .flat_map(|&(n, mean)| (0..n).map(|_| mean).collect::<Vec<_>>())
        .map(|m| m + 0.3 * rng.normal())
        .collect()
}

/// `arm = "first"` keeps the first declaration through the adaptation: a partial recovery (a
/// step up that is not yet back at 90 % of the level before the change) declares nothing, where
/// `arm = "after"` declares it; once the return is back, a new change is declared again; and
/// `first_hold` re-arms after its rewards even without a recovery.
#[test]
fn first_arming_keeps_the_first_declaration_until_the_return_recovers() {
    // 10 -> 7 (the change) -> 8 (learning, not recovered) -> 10 (recovered) -> 7 (a new change)
    let stream = piecewise(
        &[(3000, 10.0), (2000, 7.0), (2000, 8.0), (3000, 10.0), (2000, 7.0)],
        1,
    );
    let m = 100;
    let cfg = |arm, first_hold| DetectorConfig {
        window: m,
        segments: 10,
        score_every: 10,
        arm,
        arm_after: 1000,
        first_hold,
        ..DetectorConfig::default()
    };
    let declared = |c: &DetectorConfig| -> Vec<u64> {
        scan(&stream, c, 7)
            .unwrap()
            .iter()
            .filter_map(|p| p.change_at)
            .collect()
    };
    let near = |d: &[u64], at: u64| d.iter().any(|&c| c.abs_diff(at) <= m as u64);
    let after = declared(&cfg(Arming::After, 0));
    assert!(near(&after, 3000) && near(&after, 5000), "after: {after:?}");
    let first = declared(&cfg(Arming::First, 0));
    assert!(near(&first, 3000), "first: {first:?}");
    assert!(
        !near(&first, 5000),
        "first declared the partial recovery: {first:?}"
    );
    assert!(
        near(&first, 10_000),
        "first did not re-arm after the recovery: {first:?}"
    );
    // holding for 1500 rewards only: the step at 5000 (2000 after the change) is declared again
    let held = declared(&cfg(Arming::First, 1500));
    assert!(near(&held, 5000), "first_hold = 1500: {held:?}");
}

/// A state read from outside is checked as `Detector::new` checks its settings: an invalid or
/// too-large setting, a NaN reward and more rewards than the windows hold are refused, naming why.
#[test]
fn a_loaded_state_is_checked_like_new_settings() {
    use deer_core::adapt::detector::Detector;
    let cfg = DetectorConfig {
        window: 100,
        segments: 10,
        ..DetectorConfig::default()
    };
    let mut d = Detector::new(&cfg, 1).unwrap();
    for i in 0..50 {
        d.push(i as f64);
    }
    let good = serde_json::to_value(&d).unwrap();
    let load = |v: &serde_json::Value| -> String {
        let d: Detector = serde_json::from_value(v.clone()).unwrap();
        d.check_state("")
            .map_or_else(|e| format!("{e:#}"), |_| "ok".into())
    };
    assert_eq!(load(&good), "ok");
    let with = |path: &[&str], x: serde_json::Value| {
        let mut v = good.clone();
        let mut at = &mut v;
        for p in &path[..path.len() - 1] {
            at = &mut at[*p];
        }
        at[path[path.len() - 1]] = x;
        v
    };
    assert!(load(&with(&["cfg", "window"], 0.into())).contains("window"));
    assert!(load(&with(&["cfg", "hidden"], serde_json::json!([100000, 100000]))).contains("detector"));
    let mut v = good.clone();
    v["recent"][3] = f64::NAN.to_bits().into();
    assert!(load(&v).contains("not finite"), "{}", load(&v));
    v = good.clone();
    v["t"] = 3.into();
    assert!(load(&v).contains("recent rewards"), "{}", load(&v));
}
