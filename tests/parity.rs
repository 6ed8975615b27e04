//! Parity with Gymnasium 1.4.0's v4 classes (the Python reference in `.deps/venv`, made by
//! `scripts/setup`): every task, several seeds, 1000-step random action sequences from set initial
//! states, with default and scaled physics. Observations and rewards must agree within 1e-9 absolute,
//! and the episode must end at the same step with the same terminated/truncated flags.

use std::path::{Path, PathBuf};
use std::process::Command;

use deer::env::{Env, Task};
use deer::rng::Rng;

const TOL: f64 = 1e-9;

fn python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".deps/venv/bin/python");
    assert!(
        p.is_file(),
        "reference venv missing at {}: run scripts/setup",
        p.display()
    );
    p
}

fn write_csv(path: &Path, rows: &[Vec<f64>]) {
    let text: String = rows
        .iter()
        .map(|r| r.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    std::fs::write(path, text).unwrap();
}

struct Table {
    rows: Vec<Vec<f64>>,
}

fn read_output(path: &Path) -> Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let rows = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect())
        .collect();
    Table { rows }
}

/// One rollout compared with Gymnasium: an exact initial state, one action row per step, physics
/// scales, and optionally a physics change inside the episode.
struct Case {
    what: String,
    task: Task,
    init: Vec<f64>,
    actions: Vec<Vec<f64>>,
    friction: f64,
    damping: f64,
    /// (action row, friction scale, damping scale)
    change: Option<(usize, f64, f64)>,
}

/// A random-action case: the model's initial state plus uniform noise of 0.1, 1000 uniform actions.
fn random_case(task: Task, seed: u64, friction: f64, damping: f64) -> Case {
    let env = Env::new(task).unwrap();
    let mut rng = Rng::new(seed, 77);
    // A set initial state: the model's initial state plus Gymnasium-like noise (drawn here).
    let mut init: Vec<f64> = env.qpos().to_vec();
    init.extend_from_slice(env.qvel());
    for x in init.iter_mut() {
        *x += rng.uniform_range(-0.1, 0.1);
    }
    let bounds = env.action_bounds();
    let actions: Vec<Vec<f64>> = (0..1000)
        .map(|_| bounds.iter().map(|[l, h]| rng.uniform_range(*l, *h)).collect())
        .collect();
    Case {
        what: format!("{task} seed {seed} friction {friction} damping {damping}"),
        task,
        init,
        actions,
        friction,
        damping,
        change: None,
    }
}

/// What one side of a comparison wrote, row by row.
type Rows = Vec<Vec<f64>>;

/// Run every case through `deer rollout` (the CLI, as a user runs it) and through Gymnasium (one
/// Python process); returns (ours, theirs) per case.
fn run_both(cases: &[Case], tag: &str) -> Vec<(Rows, Rows)> {
    let root = std::env::temp_dir().join(format!("deer-parity-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let deer = env!("CARGO_BIN_EXE_deer");
    let mut manifest = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let dir = root.join(i.to_string());
        std::fs::create_dir_all(&dir).unwrap();
        write_csv(&dir.join("init.csv"), std::slice::from_ref(&c.init));
        write_csv(&dir.join("actions.csv"), &c.actions);
        let mut cmd = Command::new(deer);
        cmd.args(["rollout", "--task", c.task.name()])
            .arg("--actions")
            .arg(dir.join("actions.csv"))
            .arg("--init-state")
            .arg(dir.join("init.csv"))
            .arg("--physics")
            .arg(format!("friction={},damping={}", c.friction, c.damping))
            .arg("--out")
            .arg(dir.join("deer.csv"));
        if let Some((at, f, d)) = c.change {
            cmd.arg("--physics-change")
                .arg(format!("{at}:friction={f},damping={d}"));
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}: deer rollout failed: {}",
            c.what,
            String::from_utf8_lossy(&out.stderr)
        );
        let mut m = serde_json::json!({
            "gym_id": c.task.spec().gymnasium_id,
            "actions": dir.join("actions.csv"),
            "init_state": dir.join("init.csv"),
            "friction": c.friction,
            "damping": c.damping,
            "out": dir.join("gym.csv"),
        });
        if let Some((at, f, d)) = c.change {
            m["change"] = serde_json::json!({"at": at, "friction": f, "damping": d});
        }
        manifest.push(m);
    }
    let mpath = root.join("manifest.json");
    std::fs::write(&mpath, serde_json::to_string(&manifest).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/gym_rollout.py");
    let out = Command::new(python()).arg(script).arg(&mpath).output().unwrap();
    assert!(
        out.status.success(),
        "reference failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = (0..cases.len())
        .map(|i| {
            let dir = root.join(i.to_string());
            (
                read_output(&dir.join("deer.csv")).rows,
                read_output(&dir.join("gym.csv")).rows,
            )
        })
        .collect();
    std::fs::remove_dir_all(&root).ok();
    rows
}

/// Same episode length, the same terminated/truncated flags at every step, and every reward and
/// observation within TOL.
fn assert_same(what: &str, ours: &Rows, gym: &Rows) {
    assert_eq!(
        ours.len(),
        gym.len(),
        "{what}: episode length differs (termination step): deer {} vs gymnasium {}",
        ours.len(),
        gym.len()
    );
    for (i, (a, b)) in ours.iter().zip(gym).enumerate() {
        assert_eq!(a.len(), b.len(), "{what}: row width");
        assert_eq!(a[0], b[0]);
        assert_eq!(
            (a[2], a[3]),
            (b[2], b[3]),
            "{what} step {i}: terminated/truncated differ (deer, gymnasium)"
        );
        for (j, (x, y)) in a.iter().zip(b).enumerate().skip(1) {
            assert!(
                (x - y).abs() <= TOL,
                "{what} step {i} column {j}: deer {x} vs gymnasium {y}"
            );
        }
    }
}

/// The friction scale of a case: none on InvertedDoublePendulum, whose geoms never touch (deer
/// refuses a friction change there: it could not act).
fn friction(task: Task, f: f64) -> f64 {
    match task {
        Task::InvertedDoublePendulum => 1.0,
        _ => f,
    }
}

#[test]
fn rollouts_match_gymnasium_v4() {
    let mut cases = Vec::new();
    for task in Task::ALL {
        for seed in 0..3 {
            cases.push(random_case(task, seed, 1.0, 1.0));
        }
        cases.push(random_case(task, 10, friction(task, 1.7), 0.5));
        cases.push(random_case(task, 11, friction(task, 0.4), 3.0));
    }
    let results = run_both(&cases, "random");
    let mut terminated_somewhere = false;
    let mut truncated_somewhere = false;
    for (c, (ours, gym)) in cases.iter().zip(&results) {
        assert_same(&c.what, ours, gym);
        let last = gym.last().unwrap();
        terminated_somewhere |= last[2] == 1.0;
        truncated_somewhere |= last[3] == 1.0;
    }
    assert!(
        terminated_somewhere && truncated_somewhere,
        "the cases should cover both episode endings"
    );
}

/// Physics changed inside an episode (as `apply = "immediate"` does in training): friction and
/// damping move to new scales before a given action row, in deer and in Gymnasium's model fields.
#[test]
fn physics_change_mid_episode_matches_gymnasium() {
    let mut cases = Vec::new();
    for task in Task::ALL {
        for (seed, at, f, d) in [(20, 5, 0.3, 4.0), (21, 3, 2.5, 0.2), (22, 1, 0.5, 20.0)] {
            let mut c = random_case(task, seed, 1.0, 1.0);
            // a gentle start, so every task's episode runs well past the change
            let (env, mut rng) = (Env::new(task).unwrap(), Rng::new(seed, 78));
            c.init = state_of(&env)
                .into_iter()
                .map(|x| x + rng.uniform_range(-0.01, 0.01))
                .collect();
            for a in c.actions.iter_mut().flatten() {
                *a *= 0.1;
            }
            let f = friction(task, f);
            c.change = Some((at, f, d));
            c.what = format!("{task} seed {seed}, physics x({f}, {d}) from step {at}");
            cases.push(c);
        }
    }
    let results = run_both(&cases, "change");
    for (c, (ours, gym)) in cases.iter().zip(&results) {
        let (at, ..) = c.change.unwrap();
        assert!(
            gym.len() > at + 3,
            "{}: the episode must run past the change ({} steps)",
            c.what,
            gym.len()
        );
        assert_same(&c.what, ours, gym);
    }
    // the change must matter: the same case without it differs after the change step
    let mut plain = random_case(Task::HalfCheetah, 20, 1.0, 1.0);
    plain.actions.truncate(30);
    let mut changed = random_case(Task::HalfCheetah, 20, 1.0, 1.0);
    changed.actions.truncate(30);
    changed.change = Some((15, 0.3, 4.0));
    let r = run_both(&[plain, changed], "change-matters");
    let (a, b) = (&r[0].0, &r[1].0);
    assert_eq!(a[14], b[14], "identical before the change");
    assert!(
        (a[20][1] - b[20][1]).abs() > 1e-6,
        "the physics change had no effect"
    );
}

/// A termination threshold and how to approach it: the state coordinate varied (an index into
/// qpos ++ qvel) over a range, and the quantity Gymnasium compares with the threshold.
struct Threshold {
    name: &'static str,
    task: Task,
    /// Gymnasium's value (`*_v4.py` defaults).
    value: f64,
    /// Whether the healthy side is above the value.
    healthy_above: bool,
    /// The base state (qpos then qvel) before the varied coordinate and the approach speed are set.
    base: fn(&Env) -> Vec<f64>,
    /// Index of the varied coordinate in qpos ++ qvel, and its search range.
    vary: usize,
    range: (f64, f64),
    /// Index of the coordinate that sets the approach (usually a velocity; None: the approach is not
    /// ours to choose, e.g. a velocity under gravity), and its values that move the state towards
    /// the unhealthy side and towards the healthy side (with `speed: None`, `[0.0]` in the list of
    /// the way gravity goes).
    speed: Option<usize>,
    to_unhealthy: &'static [f64],
    to_healthy: &'static [f64],
    /// Steps of approach for the healthy-to-unhealthy crossings (from the unhealthy side the
    /// crossing is the first step: Gymnasium checks the state after each step only).
    steps: &'static [usize],
    measure: fn(&Env) -> f64,
}

fn state_of(env: &Env) -> Vec<f64> {
    env.qpos().iter().chain(env.qvel()).copied().collect()
}

/// `measure` after each of `k` steps with zero actions from `state`.
fn trajectory(env: &mut Env, t: &Threshold, state: &[f64], k: usize) -> Vec<f64> {
    let nq = env.nq();
    env.reset_to(&state[..nq], &state[nq..]).unwrap();
    let zero = vec![0.0; env.spec().act_dim];
    (0..k)
        .map(|_| {
            env.step(&zero).unwrap();
            (t.measure)(env)
        })
        .collect()
}

/// States whose `measure` after exactly `k` steps lies just on either side of the threshold (within
/// 1e-9 of the per-step change), every earlier step on the healthy side: found by a scan of the
/// varied coordinate for a sign change, then bisection.
fn landings(t: &Threshold, speed: f64, k: usize) -> [Vec<f64>; 2] {
    let mut env = Env::new(t.task).unwrap();
    let mut base = (t.base)(&env);
    if let Some(j) = t.speed {
        base[j] = speed;
    }
    let healthy = |v: f64| if t.healthy_above { v > t.value } else { v < t.value };
    let at = |env: &mut Env, x: f64| {
        let mut s = base.clone();
        s[t.vary] = x;
        let tr = trajectory(env, t, &s, k);
        let early_ok = tr[..k - 1].iter().all(|&v| healthy(v));
        (s, tr[k - 1] - t.value, early_ok)
    };
    let n = 400;
    let xs: Vec<f64> = (0..=n)
        .map(|i| t.range.0 + (t.range.1 - t.range.0) * i as f64 / n as f64)
        .collect();
    let (mut lo, mut hi) = (None, None);
    let mut prev = at(&mut env, xs[0]);
    for &x in &xs[1..] {
        let cur = at(&mut env, x);
        if prev.2 && cur.2 && prev.1.signum() != cur.1.signum() {
            (lo, hi) = (Some((x - (xs[1] - xs[0]), prev.1)), Some((x, cur.1)));
            break;
        }
        prev = cur;
    }
    let (Some((mut a, mut ga)), Some((mut b, _))) = (lo, hi) else {
        panic!(
            "{} at speed {speed}, step {k}: no crossing in {:?}",
            t.name, t.range
        );
    };
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if m == a || m == b {
            break;
        }
        let (_, g, ok) = at(&mut env, m);
        assert!(ok, "{}: an earlier step left the healthy side", t.name);
        if g.signum() == ga.signum() {
            (a, ga) = (m, g);
        } else {
            b = m;
        }
    }
    let (sa, ga, _) = at(&mut env, a);
    let (sb, gb, _) = at(&mut env, b);
    // the per-step change of the measure near the crossing, for the closeness check
    let tr = trajectory(&mut env, t, &sa, k + 1);
    let step = (tr[k] - tr[k - 1]).abs().max(1e-6);
    for g in [ga, gb] {
        assert!(
            g.abs() <= 1e-9 * step.max(1.0),
            "{} at speed {speed}, step {k}: landed {g:e} from the threshold (step {step:e})",
            t.name
        );
    }
    [sa, sb]
}

fn thresholds() -> Vec<Threshold> {
    let init = |e: &Env| state_of(e);
    // Hopper half a metre higher than its initial state: the angle cases fly clear of the floor
    let airborne = |e: &Env| {
        let mut s = state_of(e);
        s[1] += 0.5;
        s
    };
    vec![
        // Hopper: qpos = [rootx, rootz, rooty, thigh, leg, foot]; z = qpos[1], angle = qpos[2]; the
        // z cases fold the leg up (thigh -140 degrees, knee -10) so the torso falls freely past 0.7
        Threshold {
            name: "hopper z > 0.7",
            task: Task::Hopper,
            value: 0.7,
            healthy_above: true,
            base: |e| {
                let mut s = state_of(e);
                (s[3], s[4]) = (-2.44, -0.17);
                s
            },
            vary: 1,
            range: (0.55, 0.9),
            speed: Some(6 + 1),
            to_unhealthy: &[-0.05, -0.5, -3.0],
            to_healthy: &[0.5],
            steps: &[1, 4],
            measure: |e| e.qpos()[1],
        },
        Threshold {
            name: "hopper angle < 0.2",
            task: Task::Hopper,
            value: 0.2,
            healthy_above: false,
            base: airborne,
            vary: 2,
            range: (0.1, 0.3),
            speed: Some(6 + 2),
            to_unhealthy: &[0.05, 0.5, 3.0],
            to_healthy: &[-0.5],
            steps: &[1, 4],
            measure: |e| e.qpos()[2],
        },
        Threshold {
            name: "hopper angle > -0.2",
            task: Task::Hopper,
            value: -0.2,
            healthy_above: true,
            base: airborne,
            vary: 2,
            range: (-0.3, -0.1),
            speed: Some(6 + 2),
            to_unhealthy: &[-0.05, -0.5, -3.0],
            to_healthy: &[0.5],
            steps: &[1, 4],
            measure: |e| e.qpos()[2],
        },
        // the state bound on qvel: the torso's vertical velocity in free flight, high above the floor
        Threshold {
            name: "hopper |qvel| < 100 (falling)",
            task: Task::Hopper,
            value: -100.0,
            healthy_above: true,
            base: |e| {
                let mut s = state_of(e);
                s[1] = 30.0;
                s
            },
            vary: 6 + 1,
            range: (-100.5, -99.0),
            speed: None,
            to_unhealthy: &[0.0],
            to_healthy: &[],
            steps: &[1, 4],
            measure: |e| e.qvel()[1],
        },
        Threshold {
            name: "hopper |qvel| < 100 (rising)",
            task: Task::Hopper,
            value: 100.0,
            healthy_above: false,
            base: |e| {
                let mut s = state_of(e);
                s[1] = 3.0;
                s
            },
            vary: 6 + 1,
            range: (99.0, 101.0),
            speed: None,
            to_unhealthy: &[],
            to_healthy: &[0.0],
            steps: &[1],
            measure: |e| e.qvel()[1],
        },
        // Ant: qpos = [x, y, z, quaternion, 8 joints]; z = qpos[2] in the closed [0.2, 1.0]. Rising
        // through 1.0 in free flight: the vertical speed qvel[2] is the approach, z the coordinate.
        Threshold {
            name: "ant z <= 1.0",
            task: Task::Ant,
            value: 1.0,
            healthy_above: false,
            base: init,
            vary: 2,
            range: (0.7, 1.15),
            speed: Some(15 + 2),
            to_unhealthy: &[1.0, 2.0, 4.0],
            to_healthy: &[-0.5, -2.0],
            steps: &[1],
            measure: |e| e.qpos()[2],
        },
        // Below 0.2 the torso sphere (radius 0.25) is in the floor: upside down (legs up), falling
        // from a start height (the approach) at a vertical speed found by the scan.
        Threshold {
            name: "ant z >= 0.2",
            task: Task::Ant,
            value: 0.2,
            healthy_above: true,
            base: |e| {
                let mut s = state_of(e);
                s[3..7].copy_from_slice(&[0.0, 1.0, 0.0, 0.0]);
                s
            },
            vary: 15 + 2,
            range: (-30.0, 0.0),
            speed: Some(2),
            to_unhealthy: &[0.25, 0.3, 0.4],
            to_healthy: &[0.05, 0.1],
            steps: &[1],
            measure: |e| e.qpos()[2],
        },
        // InvertedDoublePendulum: qpos = [cart, hinge, hinge2]; the tip's height y must stay > 1
        Threshold {
            name: "inverted double pendulum tip y > 1",
            task: Task::InvertedDoublePendulum,
            value: 1.0,
            healthy_above: true,
            base: init,
            vary: 1,
            range: (-0.5, 1.2),
            speed: Some(3 + 1),
            to_unhealthy: &[0.05, 0.5, 3.0],
            to_healthy: &[-0.5],
            steps: &[1, 4],
            measure: |e| e.site_xpos(0)[2],
        },
    ]
}

/// Every termination condition crossed close to its threshold, from both sides, at a ladder of
/// approach speeds: the step at which the episode ends, and its flags, must be Gymnasium's.
/// (A shifted constant, e.g. Hopper's angle limit 0.2 -> 0.199, makes one of these differ.)
#[test]
fn termination_thresholds_match_gymnasium() {
    let mut cases = Vec::new();
    for t in thresholds() {
        // the healthy-to-unhealthy crossings come after 1 or 4 steps of approach; the ones from the
        // unhealthy side land at the first step (Gymnasium checks the state after each step only)
        let ladder = t
            .to_unhealthy
            .iter()
            .flat_map(|&v| t.steps.iter().map(move |&k| (v, k)));
        for (speed, k) in ladder.chain(t.to_healthy.iter().map(|&v| (v, 1))) {
            {
                for (side, state) in landings(&t, speed, k).into_iter().enumerate() {
                    let mut actions = vec![vec![0.0; t.task.spec().act_dim]; k];
                    let mut rng = Rng::new(k as u64, 9);
                    actions.extend((0..20).map(|_| {
                        (0..t.task.spec().act_dim)
                            .map(|_| rng.uniform_range(-1.0, 1.0))
                            .collect::<Vec<f64>>()
                    }));
                    cases.push(Case {
                        what: format!("{} (speed {speed}, crossing at step {k}, side {side})", t.name),
                        task: t.task,
                        init: state,
                        actions,
                        friction: 1.0,
                        damping: 1.0,
                        change: None,
                    });
                }
            }
        }
    }
    let results = run_both(&cases, "thresholds");
    let mut ended_at_crossing = 0;
    for (c, (ours, gym)) in cases.iter().zip(&results) {
        assert_same(&c.what, ours, gym);
        ended_at_crossing += (gym.last().unwrap()[2] == 1.0) as usize;
    }
    assert!(
        ended_at_crossing > 0 && ended_at_crossing < cases.len(),
        "the cases must end on both sides of the thresholds"
    );
}

/// The termination rules on states no stepping reaches (MuJoCo resets a state with NaN, Inf or
/// values over 1e10 before it can be observed): non-finite values and exact threshold values, read by
/// Gymnasium's own `terminated` property and by deer's rules.
#[test]
fn termination_rules_on_exact_states_match_gymnasium() {
    let mut states: Vec<(Task, Vec<f64>, Vec<f64>)> = Vec::new();
    let ant = Env::new(Task::Ant).unwrap();
    let hopper = Env::new(Task::Hopper).unwrap();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for i in [0, 2, 5, 14] {
            let mut q = ant.qpos().to_vec();
            q[i] = bad;
            states.push((Task::Ant, q, ant.qvel().to_vec()));
        }
        let mut v = ant.qvel().to_vec();
        v[13] = bad;
        states.push((Task::Ant, ant.qpos().to_vec(), v));
        for i in [1, 2, 4] {
            let mut q = hopper.qpos().to_vec();
            q[i] = bad;
            states.push((Task::Hopper, q, hopper.qvel().to_vec()));
        }
    }
    for z in [
        0.2,
        1.0,
        0.2 - 1e-12,
        1.0 + 1e-12,
        0.2 + 1e-12,
        1.0 - 1e-12,
        0.19,
        1.01,
    ] {
        let mut q = ant.qpos().to_vec();
        q[2] = z;
        states.push((Task::Ant, q, ant.qvel().to_vec()));
    }
    for (i, x) in [(1, 0.7), (2, 0.2), (2, -0.2), (3, 100.0), (3, -100.0), (3, 99.5)] {
        let mut q = hopper.qpos().to_vec();
        q[i] = x;
        states.push((Task::Hopper, q, hopper.qvel().to_vec()));
    }
    for (i, x) in [(0, 100.0), (5, -100.0), (2, 99.5), (2, -99.5)] {
        let mut v = hopper.qvel().to_vec();
        v[i] = x;
        states.push((Task::Hopper, hopper.qpos().to_vec(), v));
    }
    let text = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>();
    let cases: Vec<serde_json::Value> = states
        .iter()
        .map(|(t, q, v)| {
            serde_json::json!({"gym_id": t.spec().gymnasium_id, "qpos": text(q), "qvel": text(v)})
        })
        .collect();
    let root = std::env::temp_dir().join(format!("deer-terminated-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let (inp, out) = (root.join("cases.json"), root.join("out.json"));
    std::fs::write(&inp, serde_json::to_string(&cases).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/gym_terminated.py");
    let st = Command::new(python())
        .arg(script)
        .arg(&inp)
        .arg(&out)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let theirs: Vec<bool> = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    std::fs::remove_dir_all(&root).ok();
    assert_eq!(theirs.len(), states.len());
    for ((task, q, v), gym) in states.iter().zip(theirs) {
        let ours = match task {
            Task::Ant => !deer::env::ant::is_healthy(q, v),
            Task::Hopper => !deer::env::hopper::is_healthy(q, v),
            _ => unreachable!(),
        };
        assert_eq!(
            ours, gym,
            "{task} qpos {q:?} qvel {v:?}: terminated deer {ours}, gymnasium {gym}"
        );
    }
}

/// Two-sample Kolmogorov-Smirnov statistic.
fn ks(mut a: Vec<f64>, mut b: Vec<f64>) -> f64 {
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (mut i, mut j, mut d) = (0, 0, 0.0f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
    }
    d
}

/// Reset states: every qpos/qvel coordinate has the same distribution as Gymnasium's resets
/// (KS test per coordinate at alpha = 0.001 with a Bonferroni-safe critical value).
#[test]
fn reset_noise_matches_gymnasium() {
    let n = 2000;
    let root = std::env::temp_dir().join(format!("deer-resets-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/gym_resets.py");
    for task in Task::ALL {
        let out = root.join(format!("{}.csv", task.name()));
        let st = Command::new(python())
            .arg(&script)
            .arg(task.spec().gymnasium_id)
            .arg(n.to_string())
            .arg(&out)
            .output()
            .unwrap();
        assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
        let theirs = deer::csvio::read_matrix(&out, None, "resets").unwrap();
        let mut env = Env::new(task).unwrap();
        let mut rng = Rng::new(5, 5);
        let ours: Vec<Vec<f64>> = (0..n)
            .map(|_| {
                env.reset(&mut rng);
                env.qpos().iter().chain(env.qvel()).copied().collect()
            })
            .collect();
        let dims = ours[0].len();
        assert_eq!(theirs[0].len(), dims, "{task}: state size");
        // critical value of the two-sample KS statistic at alpha = 1e-4: c(alpha) sqrt(2/n)
        let crit = 2.23 * (2.0 / n as f64).sqrt();
        for k in 0..dims {
            let d = ks(
                ours.iter().map(|r| r[k]).collect(),
                theirs.iter().map(|r| r[k]).collect(),
            );
            assert!(
                d < crit,
                "{task}: coordinate {k} reset distribution differs (KS {d:.4} >= {crit:.4})"
            );
        }
        // and the scale really is the task's (a check that would catch a wrong noise kind)
        let spread = |rows: &Vec<Vec<f64>>, k: usize| {
            let m = rows.iter().map(|r| r[k]).sum::<f64>() / n as f64;
            (rows.iter().map(|r| (r[k] - m).powi(2)).sum::<f64>() / n as f64).sqrt()
        };
        let last = dims - 1;
        let rel = (spread(&ours, last) - spread(&theirs, last)).abs() / spread(&theirs, last);
        assert!(rel < 0.1, "{task}: qvel spread differs by {rel}");
    }
    std::fs::remove_dir_all(&root).ok();
}
