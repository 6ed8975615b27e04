//! DEER: the priority equations against float64 hand computations, DoE right after a snapshot,
//! the priority sweep against a float64 reference, the detector on synthetic streams, `deer detect`
//! and its bad input, and an end-to-end run whose physics change is detected and switches regimes.

use std::path::{Path, PathBuf};
use std::process::Command;

use deer::deer::detector::{DetectorConfig, js_score, scan};
use deer::deer::priority::{
    Variant, deer_priority, doe, post_change_priority, pre_change_priority, score_weight,
};
use deer::rng::Rng;

fn sig(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("deer-deer-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn priority_equations_match_hand_computations() {
    // Eq. 10
    assert_eq!(doe(3.25, 1.0), 2.25);
    assert_eq!(doe(-1.0, 2.0), 3.0);
    // Eq. 15: 2 sig(-|DoE|): DoE 0 -> 1, DoE 2 -> 2 / (1 + e^2)
    assert_eq!(pre_change_priority(0.0), 1.0);
    assert!((pre_change_priority(2.0) - 2.0 / (1.0 + 2f64.exp())).abs() < 1e-15);
    assert!((pre_change_priority(-2.0) - pre_change_priority(2.0)).abs() < 1e-15);
    // Eq. 16 with S = 0.3, DoE 1.5, |TD| 0.7
    let want = 0.3 * (2.0 * sig(1.5) - 1.0) + 0.7 * (2.0 * sig(0.7) - 1.0);
    assert!((post_change_priority(0.3, 1.5, 0.7) - want).abs() < 1e-15);
    // the score's mapping into [0, 1]
    assert_eq!(score_weight(std::f64::consts::LN_2), 1.0);
    assert_eq!(score_weight(-0.2), 0.0);
    assert!((score_weight(0.3465735902799727) - 0.5).abs() < 1e-12);
    // the regimes and the ablations through one function
    let eps = 1e-6;
    let p = |v, b, at, s, d, td| deer_priority(v, b, at, s, d, td, eps);
    assert_eq!(p(Variant::Full, None, 5, 0.9, 3.0, 0.4), 0.4 + eps);
    assert_eq!(
        p(Variant::Full, Some(10), 10, 0.9, 3.0, 0.4),
        pre_change_priority(3.0) + eps
    );
    assert_eq!(
        p(Variant::TdOnly, Some(10), 3, 0.9, 3.0, 0.4),
        pre_change_priority(3.0) + eps
    );
    let post = |v| p(v, Some(10), 11, 0.9, 3.0, 0.4);
    assert!(
        (post(Variant::Full) - (0.9 * (2.0 * sig(3.0) - 1.0) + 0.1 * (2.0 * sig(0.4) - 1.0) + eps)).abs()
            < 1e-15
    );
    assert!(
        (post(Variant::NoDw) - (0.5 * (2.0 * sig(3.0) - 1.0) + 0.5 * (2.0 * sig(0.4) - 1.0) + eps)).abs()
            < 1e-15
    );
    assert!((post(Variant::TdOnly) - (2.0 * sig(0.4) - 1.0 + eps)).abs() < 1e-15);
    assert!((post(Variant::DoeOnly) - (2.0 * sig(3.0) - 1.0 + eps)).abs() < 1e-15);
    // Eq. 14 for given probabilities, in float64 by hand
    let (te, rf) = ([0.9, 0.6, 0.2], [0.3, 0.1]);
    let want = std::f64::consts::LN_2
        + te.iter().map(|p: &f64| (p + 1e-3).ln()).sum::<f64>() / 6.0
        + rf.iter().map(|p: &f64| (1.0 - p + 1e-3).ln()).sum::<f64>() / 4.0;
    assert!((js_score(&te, &rf) - want).abs() < 1e-15);
}

fn agent_and_buffer() -> (deer::agent::Agent, deer::replay::ReplayBuffer) {
    use deer::agent::{ActionScale, Agent, AgentConfig};
    let cfg = AgentConfig {
        hidden: vec![32, 32],
        batch_size: 64,
        ..Default::default()
    };
    let scale = ActionScale::from_bounds(&[[-1.0, 1.0], [-0.5, 2.0]]);
    let agent = Agent::new(&cfg, 5, scale, &burn::prelude::Device::flex(), 7).unwrap();
    let mut buf = deer::replay::ReplayBuffer::new(500, 5, 2).unwrap();
    let mut rng = Rng::new(1, 1);
    let n = 300;
    let f = |rng: &mut Rng, k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
    let (obs, act, next) = (f(&mut rng, n * 5), f(&mut rng, n * 2), f(&mut rng, n * 5));
    let rew = f(&mut rng, n);
    let term: Vec<bool> = (0..n).map(|i| i % 7 == 0).collect();
    buf.push_batch(&obs, &act, &rew, &next, &term, &vec![0; n], 3)
        .unwrap();
    (agent, buf)
}

#[test]
fn sweep_matches_a_float64_reference_and_doe_is_zero_after_a_snapshot() {
    let (mut agent, buf) = agent_and_buffer();
    // train a little so online and target critics differ
    let mut sampler = deer::replay::Sampler::new(&deer::replay::ReplayConfig::default()).unwrap();
    let mut rng = Rng::new(2, 2);
    let mut data = vec![deer::replay::Batch::default()];
    for _ in 0..20 {
        let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
        buf.gather(&b[0].sample.slots, &mut data[0]);
        agent.update(&b, &data, &mut rng).unwrap();
    }
    let snapshot = agent.critic();
    let t = buf.transitions();
    let nets = agent.sweep_nets(Some(&snapshot), 0.99);
    let out = deer::deer::sweep::sweep_cpu(&t, &nets, 128);
    assert_eq!(out.abs_td.len(), 300);
    // DoE is exactly zero right after the snapshot
    assert!(out.doe.iter().all(|&d| d == 0.0), "{:?}", &out.doe[..5]);
    let (td64, _) = deer::deer::sweep::sweep_f64(&t, &nets);
    for (a, b) in out.abs_td.iter().zip(&td64) {
        assert!((*a as f64 - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
    }
    // the per-batch DoE is zero too; after more training it is not, and equals the reference
    let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
    buf.gather(&b[0].sample.slots, &mut data[0]);
    let stats = agent.update(&b, &data, &mut rng).unwrap();
    let d0 = deer::deer::batch_doe(&snapshot, &data[0], &stats.q_min[0]);
    assert!(d0.iter().all(|&d| d == 0.0));
    for _ in 0..20 {
        let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
        buf.gather(&b[0].sample.slots, &mut data[0]);
        agent.update(&b, &data, &mut rng).unwrap();
    }
    let nets = agent.sweep_nets(Some(&snapshot), 0.99);
    let out = deer::deer::sweep::sweep_cpu(&t, &nets, 77);
    let (td64, doe64) = deer::deer::sweep::sweep_f64(&t, &nets);
    assert!(doe64.iter().any(|&d| d > 1e-3));
    for k in 0..300 {
        assert!(
            (out.doe[k] as f64 - doe64[k]).abs() <= 1e-4 * (1.0 + doe64[k]),
            "doe {k}"
        );
        assert!(
            (out.abs_td[k] as f64 - td64[k]).abs() <= 1e-4 * (1.0 + td64[k]),
            "td {k}"
        );
    }
}

fn gaussian(n: usize, seed: u64, f: impl Fn(usize) -> (f64, f64)) -> Vec<f64> {
    let mut rng = Rng::new(seed, 9);
    (0..n)
        .map(|i| {
            let (mean, sd) = f(i);
            mean + sd * rng.normal()
        })
        .collect()
}

#[test]
fn stationary_noise_gives_no_detection_over_100k_steps() {
    let cfg = DetectorConfig::default();
    let points = scan(&gaussian(100_000, 1, |_| (0.0, 1.0)), &cfg, 0).unwrap();
    assert_eq!(points.len(), (100_000 - 2 * cfg.window) / cfg.score_every + 1);
    let max = points.iter().map(|p| p.score).fold(f64::MIN, f64::max);
    assert!(
        points.iter().all(|p| p.change_at.is_none()),
        "false positive; max score {max}"
    );
}

#[test]
fn mean_and_variance_shifts_are_detected_within_a_window() {
    let cfg = DetectorConfig::default();
    let m = cfg.window as u64;
    let t0 = 20_000u64;
    for (what, stream) in [
        (
            "mean +1 sd",
            gaussian(30_000, 2, |i| (if i < t0 as usize { 0.0 } else { 1.0 }, 1.0)),
        ),
        (
            "sd x2",
            gaussian(30_000, 3, |i| (0.0, if i < t0 as usize { 1.0 } else { 2.0 })),
        ),
    ] {
        let points = scan(&stream, &cfg, 0).unwrap();
        let found: Vec<(u64, u64)> = points
            .iter()
            .filter_map(|p| p.change_at.map(|c| (p.t, c)))
            .collect();
        assert_eq!(found.len(), 1, "{what}: one change, one declaration: {found:?}");
        let (declared, at) = found[0];
        assert!(
            declared > t0 && declared - t0 <= m,
            "{what}: declared at {declared}"
        );
        assert!(at.abs_diff(t0) <= m, "{what}: change point {at}");
    }
}

fn deer_cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn detect_cli_reports_change_points_and_refuses_bad_input() {
    let dir = tmp("cli");
    let stream = gaussian(6000, 4, |i| (if i < 3000 { 0.0 } else { 1.0 }, 1.0));
    let rewards = dir.join("r.csv");
    let text: String = std::iter::once("step,reward\n".to_string())
        .chain(stream.iter().enumerate().map(|(i, r)| format!("{i},{r}\n")))
        .collect();
    std::fs::write(&rewards, text).unwrap();
    let trace = dir.join("trace.csv");
    let o = deer_cli(&[
        "detect",
        "--rewards",
        rewards.to_str().unwrap(),
        "--out",
        trace.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let cps = v["change_points"].as_array().unwrap();
    assert_eq!(cps.len(), 1, "{v}");
    assert!(cps[0].as_u64().unwrap().abs_diff(3000) <= 500, "{v}");
    let t = std::fs::read_to_string(&trace).unwrap();
    assert!(t.starts_with("step,score\n1000,"), "{}", &t[..40]);
    assert_eq!(t.lines().count() as u64 - 1, v["scores"].as_u64().unwrap());

    let err = |args: &[&str]| {
        let o = deer_cli(args);
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let r = rewards.to_str().unwrap();
    assert!(err(&["detect", "--rewards", r, "--window", "5000"]).contains("fewer than two windows"));
    assert!(err(&["detect", "--rewards", r, "--segments", "0"]).contains("segments"));
    assert!(err(&["detect", "--rewards", r, "--threshold", "0.9"]).contains("ln 2"));
    assert!(err(&["detect", "--rewards", r, "--window", "505"]).contains("multiple"));
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "1.0\n2.0\nabc\n").unwrap();
    let e = err(&["detect", "--rewards", bad.to_str().unwrap()]);
    assert!(e.contains("line 3") && e.contains("abc"), "{e}");
    let nocol = dir.join("nocol.csv");
    std::fs::write(&nocol, "step,ret\n1,2\n").unwrap();
    assert!(err(&["detect", "--rewards", nocol.to_str().unwrap()]).contains("no 'reward' column"));
}

fn read_csv(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn end_to_end_hopper_physics_change_is_detected_and_switches_regimes() {
    // Hopper learns for 4000 steps; at step 5000 every joint's damping goes up 500-fold (the
    // actuators can hardly move the legs): the reward stream drops and the detector must say so.
    let dir = tmp("e2e");
    let cfg = "seed = 1\ntotal_steps = 8000\n[env]\ntask = \"hopper-v4\"\nnum_envs = 1\napply = \"immediate\"\n\
        [[env.changes]]\nat_step = 5000\ndamping_scale = 500.0\n\
        [agent]\nhidden = [64, 64]\nbatch_size = 64\n\
        [replay]\ncapacity = 8000\nsampler = \"deer\"\n\
        [replay.deer]\npriority_refresh_every = 1000\npriority_log_steps = [4000, 7900]\n\
        [replay.deer.detector]\nwindow = 250\nscore_every = 25\n\
        [train]\nlearning_starts = 1000\ndevice = \"cpu\"\nlog_every = 500\ncheckpoint_every = 0\n";
    let path = dir.join("c.toml");
    std::fs::write(&path, cfg).unwrap();
    let o = deer_cli(&[
        "train",
        "--config",
        path.to_str().unwrap(),
        "--out",
        dir.join("runs").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let run = PathBuf::from(s["run_dir"].as_str().unwrap());
    let changes: Vec<u64> = s["change_points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    let near: Vec<u64> = changes
        .iter()
        .copied()
        .filter(|c| c.abs_diff(5000) <= 500)
        .collect();
    assert_eq!(near.len(), 1, "change points {changes:?}");
    // later declarations (while the agent re-adapts) may move the boundary on; the newest rules
    let boundary = *changes.last().unwrap();
    assert!(boundary >= near[0] && boundary < 7900, "{changes:?}");

    // detector.csv: one detected row per change point, scores every 25 stream steps
    let det = read_csv(&run.join("detector.csv"));
    let detected: Vec<u64> = det
        .iter()
        .filter(|r| r[4] == "1")
        .map(|r| r[5].parse().unwrap())
        .collect();
    assert_eq!(detected, changes);

    // after the change: pre-change transitions follow Eq. 15, post-change ones Eq. 16's range
    let rows = read_csv(&run.join("priorities/step_7900.csv"));
    assert_eq!(rows.len(), 7900);
    let (mut pre, mut post) = (0, 0);
    for r in &rows {
        let (at, is_pre): (u64, bool) = (r[1].parse().unwrap(), r[3] == "1");
        let (doe_k, p): (f64, f64) = (r[5].parse().unwrap(), r[6].parse().unwrap());
        assert_eq!(is_pre, at <= boundary);
        if is_pre {
            pre += 1;
            let want = pre_change_priority(doe_k as f32 as f64) + 1e-6;
            assert!((p - want).abs() < 1e-6, "pre-change {r:?}");
        } else {
            post += 1;
            assert!(p > 0.0 && p < 1.0 + 1e-6, "post-change {r:?}");
        }
    }
    // one copy, no wrap: slot k holds the transition of step k + 1
    assert_eq!(pre as u64, boundary, "{pre} pre, {post} post");
    assert_eq!(post as u64, 7900 - boundary);
    // before the change the log exists too (regimes recorded at both points)
    assert!(run.join("priorities/step_4000.csv").is_file());
}
