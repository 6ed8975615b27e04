//! DEER: the priority equations against float64 hand computations, DoE right after a snapshot,
//! the priority refresh against a float64 reference, the detector on synthetic streams, `deer detect`
//! and its bad input, and an end-to-end run whose physics change is detected and switches regimes.

use std::path::{Path, PathBuf};

mod common;
use common::{run as deer_cli, tmp};

use deer::adapt::detector::{DetectorConfig, js_score, scan};
use deer::adapt::priority::{
    Variant, deer_priority, doe, post_change_priority, pre_change_priority, score_weight,
};
use deer::rng::Rng;

fn sig(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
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

/// burn's device random stream (the agents' initialisation and their updates' noise) is one per
/// process: a test that builds an agent holds this, so that tests running beside it in other
/// threads do not draw from its stream (two runs of one test then give the same numbers).
fn device_stream() -> std::sync::MutexGuard<'static, ()> {
    static STREAM: std::sync::Mutex<()> = std::sync::Mutex::new(());
    STREAM.lock().unwrap_or_else(|e| e.into_inner())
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
fn refresh_matches_a_float64_reference_and_doe_is_zero_after_a_snapshot() {
    let _stream = device_stream();
    let (mut agent, buf) = agent_and_buffer();
    // train a little so online and target critics differ
    let mut sampler = deer::replay::sampler::new(&deer::replay::ReplayConfig::default()).unwrap();
    let mut rng = Rng::new(2, 2);
    let mut data = vec![deer::replay::Batch::default()];
    for _ in 0..20 {
        let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
        buf.gather(&b[0].sample.slots, &mut data[0]);
        agent.update(&b, &data, &mut rng).unwrap();
    }
    let snapshot = agent.critic();
    let t = buf.transitions();
    let nets = agent.refresh_nets(Some(&snapshot), 0.99);
    let out = deer::adapt::refresh::refresh_cpu(&t, &nets, 128);
    assert_eq!(out.abs_td.len(), 300);
    // DoE is exactly zero right after the snapshot
    assert!(out.doe.iter().all(|&d| d == 0.0), "{:?}", &out.doe[..5]);
    let (td64, _) = deer::adapt::refresh::refresh_f64(&t, &nets);
    for (a, b) in out.abs_td.iter().zip(&td64) {
        assert!((*a as f64 - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
    }
    // the snapshot's values are the live critic's min(Q1, Q2) at the snapshot; after more training
    // DoE is not zero, and equals the reference
    let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
    buf.gather(&b[0].sample.slots, &mut data[0]);
    let n = b[0].sample.len();
    let snap = deer::adapt::snapshot_values(&snapshot, &data[0].obs, &data[0].action, n);
    let stats = agent.update(&b, &data, &mut rng).unwrap();
    for (q, s) in stats.q_min[0].iter().zip(&snap) {
        assert!((q - s).abs() <= 1e-5 * (1.0 + s.abs()), "{q} vs {s}");
    }
    for _ in 0..20 {
        let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
        buf.gather(&b[0].sample.slots, &mut data[0]);
        agent.update(&b, &data, &mut rng).unwrap();
    }
    let nets = agent.refresh_nets(Some(&snapshot), 0.99);
    let out = deer::adapt::refresh::refresh_cpu(&t, &nets, 77);
    let (td64, doe64) = deer::adapt::refresh::refresh_f64(&t, &nets);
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
        [replay.deer.detector]\nwindow = 250\nscore_every = 25\narm = \"after\"\narm_after = 2000\n\
        [train]\nlearning_starts = 1000\ndevice = \"cpu\"\nlog_every = 500\ncheckpoint_every = 0\n";
    let path = dir.join("c.toml");
    std::fs::write(&path, cfg).unwrap();
    let s = common::train(&path, &dir.join("runs"), &[]);
    let run = PathBuf::from(s["run_dir"].as_str().unwrap());
    let changes: Vec<u64> = s["change_points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    // the change point is declared m rewards after the score first clears the threshold; early in
    // learning the damped hopper's rewards look like its falls for a while: within 4m either way
    let near: Vec<u64> = changes
        .iter()
        .copied()
        .filter(|c| c.abs_diff(5000) <= 1000)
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
        let p: f64 = r[6].parse().unwrap();
        assert_eq!(is_pre, at <= boundary);
        if is_pre {
            pre += 1;
            // every pre-change slot was refreshed at the declaration: its DoE is known
            let doe_k: f64 = r[5].parse().unwrap();
            let want = pre_change_priority(doe_k as f32 as f64) + 1e-6;
            assert!((p - want).abs() < 1e-6, "pre-change {r:?}");
        } else {
            post += 1;
            assert!(p > 0.0 && p <= 1.0 + 2e-6, "post-change {r:?}");
        }
    }
    // one copy, no wrap: slot k holds the transition of step k + 1
    assert_eq!(pre as u64, boundary, "{pre} pre, {post} post");
    assert_eq!(post as u64, 7900 - boundary);
    // before the change the log exists too (regimes recorded at both points)
    assert!(run.join("priorities/step_4000.csv").is_file());
}

/// A DEER run driven by hand: a small SAC agent, a buffer of 300 random transitions inserted at
/// global steps 1..=300, a DEER sampler and component, and a reward stream (one value per step)
/// that shifts from N(0, 0.3) to N(3, 0.3) after `shift` rewards, so the detector declares a change.
struct Harness {
    agent: deer::agent::Agent,
    buffer: deer::replay::ReplayBuffer,
    sampler: Box<dyn deer::replay::Sampler>,
    deer: deer::adapt::Deer,
    data: Vec<deer::replay::Batch>,
    rng: Rng,
    stream: Rng,
    step: u64,
    shift: u64,
    /// Held while the harness lives (`device_stream`).
    _stream: std::sync::MutexGuard<'static, ()>,
}

/// The detector's window, segments and cadence in the harness.
const H_WINDOW: usize = 50;
const H_EVERY: usize = 10;

impl Harness {
    fn new(variant: deer::adapt::Variant, snapshot: deer::adapt::SnapshotAt) -> Harness {
        Harness::with(variant, snapshot, |_| {})
    }

    /// The harness with DEER's settings changed by `tweak`.
    fn with(
        variant: deer::adapt::Variant,
        snapshot: deer::adapt::SnapshotAt,
        tweak: impl Fn(&mut deer::adapt::DeerConfig),
    ) -> Harness {
        let kind = match variant {
            deer::adapt::Variant::Full => deer::replay::SamplerKind::Deer,
            _ => deer::replay::SamplerKind::DeerNoDw,
        };
        Harness::of_kind(kind, variant, snapshot, tweak)
    }

    /// The harness with the sampler `kind` (DEER's component running `variant`).
    fn of_kind(
        kind: deer::replay::SamplerKind,
        variant: deer::adapt::Variant,
        snapshot: deer::adapt::SnapshotAt,
        tweak: impl Fn(&mut deer::adapt::DeerConfig),
    ) -> Harness {
        Harness::scheduled(kind, variant, snapshot, tweak, &[])
    }

    /// `of_kind`, DEER told the schedule's change steps `scheduled` (what `oracle` declares).
    fn scheduled(
        kind: deer::replay::SamplerKind,
        variant: deer::adapt::Variant,
        snapshot: deer::adapt::SnapshotAt,
        tweak: impl Fn(&mut deer::adapt::DeerConfig),
        scheduled: &[u64],
    ) -> Harness {
        use deer::adapt::detector::Arming;
        let stream = device_stream();
        let (agent, _) = agent_and_buffer();
        let mut buffer = deer::replay::ReplayBuffer::new(500, 5, 2).unwrap();
        let sampling = deer::replay::ReplayConfig {
            capacity: 500,
            sampler: kind,
            ..Default::default()
        };
        let mut cfg = deer::config::ReplaySection {
            sampling,
            ..Default::default()
        };
        cfg.deer.priority_refresh_every = 1_000_000_000;
        cfg.deer.snapshot = snapshot;
        cfg.deer.detector = DetectorConfig {
            window: H_WINDOW,
            segments: 5,
            score_every: H_EVERY,
            arm: Arming::Always,
            ..DetectorConfig::default()
        };
        tweak(&mut cfg.deer);
        let mut sampler = deer::replay::sampler::new(&cfg).unwrap();
        let mut d = deer::adapt::Deer::with_schedule(&cfg.deer, variant, 3, 500, None, scheduled).unwrap();
        let mut rng = Rng::new(1, 1);
        let mut f = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.normal() as f32).collect() };
        for step in 1..=300u64 {
            let ids = buffer
                .push_batch(&f(5), &f(2), &f(1), &f(5), &[step % 7 == 0], &[0], step)
                .unwrap();
            sampler.on_insert(&buffer, ids.clone()).unwrap();
            d.on_insert(&buffer, ids);
        }
        Harness {
            agent,
            buffer,
            sampler,
            deer: d,
            data: vec![deer::replay::Batch::default()],
            rng: Rng::new(2, 2),
            stream: Rng::new(4, 4),
            step: 0,
            shift: 150,
            _stream: stream,
        }
    }

    /// One step as the training loop takes it: reward -> detector, sample, update, priorities,
    /// end-of-step hook. Returns the critic before the update and the trained batch's slots.
    fn step(&mut self) -> (deer::agent::nets::TwinCritic, Vec<usize>) {
        let out = self.step_to_priorities();
        self.end_step();
        out
    }

    /// The step up to the trained batch's priorities (before the end-of-step hook's refresh).
    fn step_to_priorities(&mut self) -> (deer::agent::nets::TwinCritic, Vec<usize>) {
        self.step += 1;
        let mean = if self.step <= self.shift { 0.0 } else { 3.0 };
        let r = mean + 0.3 * self.stream.normal();
        self.deer.on_reward(r, 1, self.step, &self.agent);
        let before = self.agent.critic();
        let b = self.sampler.sample(&self.buffer, 64, 0.5, &mut self.rng).unwrap();
        self.buffer.gather(&b[0].sample.slots, &mut self.data[0]);
        let stats = self.agent.update(&b, &self.data, &mut self.rng).unwrap();
        self.deer
            .after_update(
                &b,
                &self.data,
                &stats,
                &self.buffer,
                self.sampler.priorities().unwrap(),
            )
            .unwrap();
        (before, b[0].sample.slots.clone())
    }

    /// The end-of-step hook.
    fn end_step(&mut self) {
        self.deer
            .after_step(
                self.step,
                &self.agent,
                0.99,
                &self.buffer,
                self.sampler.priorities().unwrap(),
            )
            .unwrap();
    }

    fn leaf(&self, slot: usize) -> f64 {
        self.sampler.priorities_ref().unwrap().tree().get(slot)
    }
}

fn same_weights(a: &deer::agent::nets::TwinCritic, b: &deer::agent::nets::TwinCritic) -> bool {
    a.weights() == b.weights()
}

/// Right after a declared change, before any further full refresh: the snapshot is the critic of the
/// change-point step (not of the declaration), and every pre-change transition a batch trains on
/// gets Eq. 15's leaf from its DoE against the live critic of that step.
#[test]
fn after_a_declaration_pre_change_leaves_follow_eq_15_with_the_live_critic() {
    let mut h = Harness::new(deer::adapt::Variant::Full, deer::adapt::SnapshotAt::ChangePoint);
    let alpha = h.sampler.priorities_ref().unwrap().alpha();
    let mut critics = Vec::new();
    while h.deer.boundary().is_none() {
        let (before, _) = h.step();
        critics.push(before);
        assert!(h.step < 400, "no change declared");
    }
    let (changes, declared) = h.deer.change_points();
    let (boundary, at) = (changes[0], declared[0]);
    assert!(
        boundary.abs_diff(h.shift) <= H_WINDOW as u64,
        "change point {boundary}"
    );
    assert_eq!(
        at - boundary,
        H_WINDOW as u64,
        "declared m rewards after the change point"
    );
    // the snapshot is the critic as it was when reward `boundary` arrived (one copy, origin 0):
    // critics[k] is the critic when reward k + 1 arrived, before that step's update
    let snap = h.deer.snapshot().unwrap().clone();
    let b = boundary as usize;
    assert!(
        same_weights(&snap, &critics[b - 1]),
        "snapshot is not the change-point critic"
    );
    assert!(
        !same_weights(&snap, &critics[at as usize - 1]),
        "snapshot is the declaration's critic"
    );
    let mut checked = 0;
    for _ in 0..6 {
        let (before, slots) = h.step();
        let n = slots.len();
        let mut obs = Vec::new();
        let mut act = Vec::new();
        for &s in &slots {
            obs.extend_from_slice(&h.buffer.obs[s * 5..(s + 1) * 5]);
            act.extend_from_slice(&h.buffer.action[s * 2..(s + 1) * 2]);
        }
        let live = deer::adapt::snapshot_values(&before, &obs, &act, n);
        let old = deer::adapt::snapshot_values(&snap, &obs, &act, n);
        for (i, &s) in slots.iter().enumerate() {
            if h.buffer.step[s] > boundary {
                continue;
            }
            // Eq. 15 by hand in float64: 2 sig(-|DoE|), then (p + eps)^alpha
            let doe = (live[i] as f64 - old[i] as f64).abs();
            let want = (2.0 / (1.0 + doe.exp()) + 1e-6).powf(alpha);
            let got = h.leaf(s);
            assert!(
                (got - want).abs() <= 1e-6,
                "slot {s}: leaf {got} want {want} (DoE {doe})"
            );
            checked += 1;
        }
    }
    assert!(checked > 50, "only {checked} pre-change rows checked");
}

/// DEER told the true change point (`replay.deer.oracle`): nothing before the schedule's step; at
/// the first step that holds a post-change transition, the boundary is the schedule's step, the
/// snapshot the critic of that moment, and the batch trained at that very step already gets Eq.
/// 15's leaf on pre-change and Eq. 16's on post-change transitions; the detector's own
/// declarations (the stream shifts there too) never move the boundary.
#[test]
fn told_the_change_point_deer_declares_it_at_once_and_its_first_batch_follows_eqs_15_16() {
    let mut h = Harness::scheduled(
        deer::replay::SamplerKind::Deer,
        deer::adapt::Variant::Full,
        deer::adapt::SnapshotAt::ChangePoint,
        |d| d.oracle = true,
        &[150],
    );
    let alpha = h.sampler.priorities_ref().unwrap().alpha();
    for _ in 0..150 {
        h.step();
        assert_eq!(h.deer.boundary(), None, "a change point before the scheduled one");
    }
    let (before, slots) = h.step_to_priorities();
    assert_eq!(h.deer.change_points(), (&[150u64][..], &[151u64][..]));
    assert!(
        same_weights(h.deer.snapshot().unwrap(), &before),
        "the snapshot is not the critic of the change"
    );
    let s = score_weight(h.deer.detector().last_score());
    let (mut pre, mut post) = (0, 0);
    for &k in &slots {
        let (Some(td), Some(d)) = h.deer.cached(k) else {
            panic!("slot {k} trained without a cached |TD| and DoE")
        };
        // the snapshot is the critic the batch was trained from: DoE 0 up to float rounding
        assert!(d.abs() < 1e-4, "DoE {d} of slot {k}");
        let p = match h.buffer.step[k] <= 150 {
            true => {
                pre += 1;
                2.0 * sig(-(d as f64).abs())
            }
            false => {
                post += 1;
                s * (2.0 * sig(d as f64) - 1.0) + (1.0 - s) * (2.0 * sig(td as f64) - 1.0)
            }
        };
        let want = (p + 1e-6).powf(alpha);
        assert!(
            (h.leaf(k) - want).abs() <= 1e-9 * want.max(1.0),
            "slot {k}: {} vs {want}",
            h.leaf(k)
        );
    }
    assert!(pre > 10 && post > 10, "{pre} pre, {post} post");
    h.end_step();
    // the stream's shift makes the detector declare; the boundary stays the schedule's
    for _ in 0..150 {
        h.step();
    }
    assert!(h.deer.detector().len() > 200);
    assert_eq!(h.deer.change_points().0, &[150u64][..]);
    assert_eq!(h.deer.boundary(), Some(150));
}

/// With no change scheduled there is nothing to tell: the oracle arm is DEER, leaf for leaf, its
/// detector's declarations included.
#[test]
fn told_nothing_deer_is_deer() {
    let tell = |oracle: bool| {
        Harness::scheduled(
            deer::replay::SamplerKind::Deer,
            deer::adapt::Variant::Full,
            deer::adapt::SnapshotAt::ChangePoint,
            move |d| d.oracle = oracle,
            &[],
        )
    };
    // one harness after the other (each one's steps as the training loop takes them)
    let run = |mut h: Harness| {
        let leaves = (0..260)
            .map(|_| {
                h.step();
                (0..h.buffer.len()).map(|k| h.leaf(k)).collect::<Vec<_>>()
            })
            .collect::<Vec<_>>();
        let (c, d) = h.deer.change_points();
        (leaves, c.to_vec(), d.to_vec())
    };
    let (told, deer) = (run(tell(true)), run(tell(false)));
    assert!(!deer.1.is_empty(), "DEER declared nothing: no test");
    assert_eq!((&told.1, &told.2), (&deer.1, &deer.2));
    for (k, (a, b)) in told.0.iter().zip(&deer.0).enumerate() {
        assert_eq!(a, b, "step {}", k + 1);
    }
}

/// The other reading, kept as an option: the snapshot is the critic at the declaration.
#[test]
fn snapshot_at_declaration_is_the_declaration_critic() {
    let mut h = Harness::new(deer::adapt::Variant::Full, deer::adapt::SnapshotAt::Declaration);
    let mut critics = Vec::new();
    while h.deer.boundary().is_none() {
        critics.push(h.step().0);
        assert!(h.step < 400, "no change declared");
    }
    let at = h.deer.change_points().1[0];
    // the declaration's on_reward ran before that step's update
    assert!(same_weights(
        h.deer.snapshot().unwrap(),
        &critics[at as usize - 1]
    ));
}

/// Eq. 16 weighs DoE and |TD| by the live score: each new score reaches every post-change leaf whose
/// |TD| and DoE are known, not only the sampled ones.
#[test]
fn a_new_score_reaches_every_post_change_leaf() {
    let mut h = Harness::new(deer::adapt::Variant::Full, deer::adapt::SnapshotAt::ChangePoint);
    let alpha = h.sampler.priorities_ref().unwrap().alpha();
    while h.deer.boundary().is_none() {
        h.step();
        assert!(h.step < 400, "no change declared");
    }
    let boundary = h.deer.boundary().unwrap();
    let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
    let mut weights = Vec::new();
    let mut checked_unsampled = 0;
    for _ in 0..3 * H_EVERY {
        let (_, slots) = h.step();
        if !h.step.is_multiple_of(H_EVERY as u64) {
            continue;
        }
        // a score came in this step: every post-change slot with known values follows it
        let s = (h.deer.detector().last_score() / std::f64::consts::LN_2).clamp(0.0, 1.0);
        weights.push(s);
        for k in 0..h.buffer.len() {
            let (Some(td), Some(doe)) = h.deer.cached(k) else {
                continue;
            };
            if h.buffer.step[k] <= boundary {
                continue;
            }
            let p = s * (2.0 * sig(doe as f64) - 1.0) + (1.0 - s) * (2.0 * sig(td as f64) - 1.0);
            let want = (p + 1e-6).powf(alpha);
            assert!(
                (h.leaf(k) - want).abs() <= 1e-9 * want.max(1.0),
                "slot {k}: {} vs {want}",
                h.leaf(k)
            );
            checked_unsampled += usize::from(!slots.contains(&k));
        }
    }
    assert!(checked_unsampled > 50, "{checked_unsampled}");
    assert!(
        weights.windows(2).any(|w| (w[0] - w[1]).abs() > 1e-3),
        "the score never moved: {weights:?}"
    );
}

/// The mechanism control through DEER's hooks: uniform over the buffer until the declaration, then
/// (from the end of the declaring step on, when DEER's refreshed tree stands for the new boundary)
/// DEER's mass on the post-change part, which here differs from that part's share of the buffer.
#[test]
fn the_mechanism_control_samples_deers_part_masses_from_the_declaration_on() {
    let mut h = Harness::of_kind(
        deer::replay::SamplerKind::DeerFlat,
        deer::adapt::Variant::Full,
        deer::adapt::SnapshotAt::ChangePoint,
        |_| {},
    );
    let mut rng = Rng::new(7, 7);
    while h.deer.boundary().is_none() {
        let b = h.sampler.sample(&h.buffer, 64, 0.5, &mut rng).unwrap();
        assert!(
            b[0].sample.weights.iter().all(|&w| w == 1.0),
            "not uniform before a change"
        );
        h.step();
        assert!(h.step < 400, "no change declared");
    }
    let boundary = h.deer.boundary().unwrap();
    for _ in 0..5 {
        let tree = h.sampler.priorities_ref().unwrap().tree();
        let is_post = |k: usize| h.buffer.step[k] > boundary;
        let post_mass: f64 = (0..h.buffer.len())
            .filter(|&k| is_post(k))
            .map(|k| tree.get(k))
            .sum();
        let q = post_mass / tree.total();
        let share = (0..h.buffer.len()).filter(|&k| is_post(k)).count() as f64 / h.buffer.len() as f64;
        assert!(
            (q - share).abs() > 0.05,
            "DEER's mass {q} is the buffer's share {share}: no test"
        );
        let b = h.sampler.sample(&h.buffer, 64, 0.5, &mut rng).unwrap();
        let post = b[0].sample.slots.iter().filter(|&&k| is_post(k)).count() as f64;
        assert!(
            post >= (64.0 * q).floor() && post <= (64.0 * q).ceil(),
            "{post} of 64 post, q = {q}"
        );
        h.step();
    }
}

/// The scale-free reading (`replay.deer.scale = "median-td"`): the declaration's refresh measures s,
/// the median |TD| of the buffer, and from then on Eqs. 15-16 read DoE / s and |TD| / s in every
/// leaf, the refreshed and the trained ones alike.
#[test]
fn the_scale_free_reading_measures_s_at_the_declaration_and_every_leaf_follows_it() {
    let mut h = Harness::with(
        deer::adapt::Variant::Full,
        deer::adapt::SnapshotAt::ChangePoint,
        |d| d.scale = deer::adapt::SigmoidScale::MedianTd,
    );
    let alpha = h.sampler.priorities_ref().unwrap().alpha();
    while h.deer.boundary().is_none() {
        h.step();
        assert!(h.step < 400, "no change declared");
    }
    // the declaration's refresh ran in that step: every slot's |TD| is fresh, s is their median
    let mut td: Vec<f64> = (0..h.buffer.len())
        .map(|k| h.deer.cached(k).0.unwrap() as f64)
        .collect();
    td.sort_by(f64::total_cmp);
    let s = h.deer.sigmoid_scale();
    assert_eq!(
        s,
        td[td.len() / 2],
        "s is not the median |TD| of the declaration's refresh"
    );
    assert!(
        (s - 1.0).abs() > 0.05,
        "s = {s}: too close to 1 for the test to tell"
    );
    let boundary = h.deer.boundary().unwrap();
    let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
    let mut checked = [0usize; 2];
    for _ in 0..2 * H_EVERY {
        h.step();
        let w = h.deer.score_weight();
        for k in 0..h.buffer.len() {
            let (Some(td), Some(doe)) = h.deer.cached(k) else {
                continue;
            };
            let (td, doe) = (td as f64 / s, doe as f64 / s);
            let pre = h.buffer.step[k] <= boundary;
            let p = match pre {
                true => 2.0 * sig(-doe),
                false => w * (2.0 * sig(doe) - 1.0) + (1.0 - w) * (2.0 * sig(td) - 1.0),
            };
            let want = (p + 1e-6).powf(alpha);
            assert!(
                (h.leaf(k) - want).abs() <= 1e-6 * want.max(1.0),
                "slot {k}: {} vs {want}",
                h.leaf(k)
            );
            checked[pre as usize] += 1;
        }
    }
    assert!(checked[0] > 50 && checked[1] > 50, "{checked:?}");
}

/// What the extension is for: with |TD| and DoE in the tens (as on InvertedDoublePendulum, whose
/// returns are in the thousands) Eq. 16 is about 1 for every new transition, so the score S and the
/// variants change nothing; on DoE / s and |TD| / s the priorities spread and the four variants
/// differ. A rule that ignored the scale fails both.
#[test]
fn on_large_td_errors_the_scale_free_reading_spreads_priorities_and_tells_the_variants_apart() {
    use deer::adapt::Variant;
    use deer::adapt::refresh::PriorityParams;
    let mut rng = Rng::new(5, 5);
    // |TD| log-uniform over [5, 500], DoE within a factor of it (both measure how far the critic
    // is off a new transition)
    let rows: Vec<(f64, f64)> = (0..2000)
        .map(|_| {
            let td = 5.0 * 100f64.powf(rng.uniform());
            (td, td * rng.uniform_range(0.5, 1.5))
        })
        .collect();
    let mut tds: Vec<f64> = rows.iter().map(|r| r.0).collect();
    tds.sort_by(f64::total_cmp);
    let median = tds[tds.len() / 2];
    let rule = |variant, scale| PriorityParams {
        variant,
        boundary: Some(0),
        s_weight: 0.9,
        eps: 1e-6,
        alpha: 0.6,
        scale,
    };
    let post = |r: &PriorityParams| -> Vec<f64> {
        let mut p: Vec<f64> = rows.iter().map(|&(td, doe)| r.priority(1, doe, td)).collect();
        p.sort_by(f64::total_cmp);
        p
    };
    let q = |p: &[f64], f: f64| p[((p.len() - 1) as f64 * f) as usize];
    let raw = post(&rule(Variant::Full, 1.0));
    assert!((q(&raw, 0.5) - 1.0).abs() < 0.01, "raw median {}", q(&raw, 0.5));
    let scaled = post(&rule(Variant::Full, median));
    assert!(
        q(&scaled, 0.9) / q(&scaled, 0.1) >= 10.0,
        "p90/p10 = {}",
        q(&scaled, 0.9) / q(&scaled, 0.1)
    );
    let variants = [Variant::Full, Variant::NoDw, Variant::TdOnly, Variant::DoeOnly];
    let leaves = |scale| -> Vec<Vec<f64>> {
        variants
            .iter()
            .map(|&v| {
                rows.iter()
                    .map(|&(td, doe)| rule(v, scale).leaf(1, doe, td))
                    .collect()
            })
            .collect()
    };
    // the median over transitions of the difference between two variants' leaves
    let gap = |a: &[f64], b: &[f64]| {
        let mut d: Vec<f64> = a.iter().zip(b).map(|(x, y)| (x - y).abs()).collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let (raw, scaled) = (leaves(1.0), leaves(median));
    for i in 0..4 {
        for j in i + 1..4 {
            assert!(gap(&raw[i], &raw[j]) < 1e-6, "raw: variants {i} and {j} differ");
            assert!(
                gap(&scaled[i], &scaled[j]) > 2e-3,
                "scaled: variants {i} and {j} agree"
            );
        }
    }
}

/// One TD definition: a whole-buffer refresh's |TD| equals the |TD| the critic step of the next
/// update computes for the same rows (same critic, same target noise), for SAC and TD3.
#[test]
fn refresh_td_equals_the_batch_td_of_the_same_step() {
    for algo in [deer::agent::Algo::Sac, deer::agent::Algo::Td3] {
        use deer::agent::{ActionScale, Agent, AgentConfig};
        let cfg = AgentConfig {
            algo,
            hidden: vec![32, 32],
            batch_size: 64,
            ..Default::default()
        };
        let scale = ActionScale::from_bounds(&[[-1.0, 1.0], [-0.5, 2.0]]);
        let mut agent = Agent::new(&cfg, 5, scale, &burn::prelude::Device::flex(), 7).unwrap();
        let (_, buf) = agent_and_buffer();
        let mut sampler = deer::replay::sampler::new(&deer::replay::ReplayConfig::default()).unwrap();
        let mut rng = Rng::new(2, 2);
        let mut data = vec![deer::replay::Batch::default()];
        for round in 0..12 {
            let b = sampler.sample(&buf, 64, 0.0, &mut rng).unwrap();
            buf.gather(&b[0].sample.slots, &mut data[0]);
            let t = buf.transitions();
            let refresh = deer::adapt::refresh::refresh_cpu(&t, &agent.refresh_nets(None, 0.99), 100);
            let stats = agent.update(&b, &data, &mut rng).unwrap();
            for (i, &s) in b[0].sample.slots.iter().enumerate() {
                let (a, r) = (stats.abs_td[0][i], refresh.abs_td[s]);
                assert!(
                    (a - r).abs() <= 2e-5 * (1.0 + r.abs()),
                    "{algo:?} round {round} slot {s}: batch |TD| {a} vs refresh {r}"
                );
            }
        }
    }
}

/// The arming rule (extension): on a learning-only stream (returns rising, episode-structured, no
/// physics change) the paper's rule declares changes and `plateau` does not; a real drop after the
/// plateau is declared either way.
#[test]
fn arming_suppresses_learning_progress_and_keeps_real_changes() {
    use deer::adapt::detector::Arming;
    // a learning curve: episodes of 200 steps whose per-step reward rises from 0 to 3 (logistic,
    // steepest at 10k, most of it within 10k +- 1.2k), then holds; within an episode the reward wanders
    // (AR(1)); `drop`: -1.5 from step 90k on
    let stream = |drop: bool, seed: u64| -> Vec<f64> {
        let mut rng = Rng::new(seed, 3);
        let mut x = 0.0;
        (0..120_000usize)
            .map(|i| {
                if i % 200 == 0 {
                    x = 0.0;
                }
                x = 0.9 * x + 0.3 * rng.normal();
                let level = 3.0 / (1.0 + (-(i as f64 - 10_000.0) / 300.0).exp());
                level + x - if drop && i >= 90_000 { 1.5 } else { 0.0 }
            })
            .collect()
    };
    let declared = |arm: Arming, s: &[f64]| -> Vec<u64> {
        let cfg = DetectorConfig {
            arm,
            ..DetectorConfig::default()
        };
        scan(s, &cfg, 0)
            .unwrap()
            .iter()
            .filter_map(|p| p.change_at)
            .collect()
    };
    let learning = stream(false, 1);
    let always = declared(Arming::Always, &learning);
    assert!(
        !always.is_empty(),
        "the paper's rule should fire on learning progress here"
    );
    assert_eq!(declared(Arming::Plateau, &learning), Vec::<u64>::new());
    let with_drop = stream(true, 2);
    let found = declared(Arming::Plateau, &with_drop);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].abs_diff(90_000) <= 500, "{found:?}");
}

/// The detector's fast f32 classifier gives the f64 reference's scores within 1e-4 (the threshold
/// is 0.25; the score lies in about [-0.1, 0.7]) on stationary and shifted windows alike, and the
/// same declarations.
#[test]
fn f32_detector_scores_match_the_f64_reference() {
    use deer::adapt::detector::{window_score, window_score_f64};
    let cfg = DetectorConfig::default();
    let m = cfg.window;
    let mut worst = 0f64;
    for (k, shift) in [0.0, 0.0, 0.3, 1.0, 3.0].into_iter().enumerate() {
        let s = gaussian(2 * m, 30 + k as u64, |i| (if i < m { 0.0 } else { shift }, 1.0));
        for seed in 0..4 {
            let a = window_score(&s[..m], &s[m..], &cfg, &mut Rng::new(seed, 1));
            let b = window_score_f64(&s[..m], &s[m..], &cfg, &mut Rng::new(seed, 1));
            worst = worst.max((a - b).abs());
        }
    }
    assert!(worst < 1e-4, "largest |f32 - f64| score difference {worst}");
    eprintln!("largest |f32 - f64| score difference {worst:.2e}");
}

/// The detector's answer does not depend on the reward's scale: the same stream times 1e-6, 1e6,
/// 1e155 and 1e-200 gives the same change points.
#[test]
fn change_points_do_not_depend_on_the_reward_scale() {
    let cfg = DetectorConfig {
        window: 250,
        // the change comes before the default arm_after
        arm: deer::adapt::detector::Arming::Always,
        ..DetectorConfig::default()
    };
    let stream = gaussian(4000, 6, |i| (if i < 2000 { 0.0 } else { 1.0 }, 1.0));
    let points = |k: f64| -> Vec<u64> {
        let s: Vec<f64> = stream.iter().map(|r| r * k).collect();
        scan(&s, &cfg, 0)
            .unwrap()
            .iter()
            .filter_map(|p| p.change_at)
            .collect()
    };
    let base = points(1.0);
    assert_eq!(base.len(), 1, "{base:?}");
    for k in [1e-6, 1e6, 1e155, 1e-200] {
        assert_eq!(points(k), base, "scale {k}");
    }
}
