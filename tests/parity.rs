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

struct Case {
    task: Task,
    seed: u64,
    friction: f64,
    damping: f64,
    dir: PathBuf,
}

fn make_case(task: Task, seed: u64, friction: f64, damping: f64, root: &Path) -> Case {
    let dir = root.join(format!("{}_{seed}_{friction}_{damping}", task.name()));
    std::fs::create_dir_all(&dir).unwrap();
    let env = Env::new(task).unwrap();
    let mut rng = Rng::new(seed, 77);
    // A set initial state: the model's initial state plus Gymnasium-like noise (drawn here).
    let mut state: Vec<f64> = env.qpos().to_vec();
    state.extend_from_slice(env.qvel());
    for x in state.iter_mut() {
        *x += rng.uniform_range(-0.1, 0.1);
    }
    let bounds = env.action_bounds();
    let actions: Vec<Vec<f64>> = (0..1000)
        .map(|_| bounds.iter().map(|[l, h]| rng.uniform_range(*l, *h)).collect())
        .collect();
    write_csv(&dir.join("init.csv"), &[state]);
    write_csv(&dir.join("actions.csv"), &actions);
    Case {
        task,
        seed,
        friction,
        damping,
        dir,
    }
}

#[test]
fn rollouts_match_gymnasium_v4() {
    let root = std::env::temp_dir().join(format!("deer-parity-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let mut cases = Vec::new();
    for task in Task::ALL {
        for seed in 0..3 {
            cases.push(make_case(task, seed, 1.0, 1.0, &root));
        }
        cases.push(make_case(task, 10, 1.7, 0.5, &root));
        cases.push(make_case(task, 11, 0.4, 3.0, &root));
    }
    // The Rust side, through the CLI as a user runs it.
    let deer = env!("CARGO_BIN_EXE_deer");
    for c in &cases {
        let out = Command::new(deer)
            .args(["rollout", "--task", c.task.name()])
            .arg("--actions")
            .arg(c.dir.join("actions.csv"))
            .arg("--init-state")
            .arg(c.dir.join("init.csv"))
            .arg("--physics")
            .arg(format!("friction={},damping={}", c.friction, c.damping))
            .arg("--out")
            .arg(c.dir.join("deer.csv"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "deer rollout failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // The reference, in one Python process.
    let manifest: Vec<serde_json::Value> = cases
        .iter()
        .map(|c| {
            serde_json::json!({
                "gym_id": c.task.spec().gymnasium_id,
                "actions": c.dir.join("actions.csv"),
                "init_state": c.dir.join("init.csv"),
                "friction": c.friction,
                "damping": c.damping,
                "out": c.dir.join("gym.csv"),
            })
        })
        .collect();
    let mpath = root.join("manifest.json");
    std::fs::write(&mpath, serde_json::to_string(&manifest).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/gym_rollout.py");
    let out = Command::new(python()).arg(script).arg(&mpath).output().unwrap();
    assert!(
        out.status.success(),
        "reference failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut terminated_somewhere = false;
    let mut truncated_somewhere = false;
    for c in &cases {
        let (ours, gym) = (
            read_output(&c.dir.join("deer.csv")),
            read_output(&c.dir.join("gym.csv")),
        );
        let what = format!(
            "{} seed {} friction {} damping {}",
            c.task, c.seed, c.friction, c.damping
        );
        assert_eq!(
            ours.rows.len(),
            gym.rows.len(),
            "{what}: episode length differs (termination step)"
        );
        let last = gym.rows.last().unwrap();
        terminated_somewhere |= last[2] == 1.0;
        truncated_somewhere |= last[3] == 1.0;
        for (i, (a, b)) in ours.rows.iter().zip(&gym.rows).enumerate() {
            assert_eq!(a.len(), b.len(), "{what}: row width");
            assert_eq!(a[0], b[0]);
            assert_eq!(
                (a[2], a[3]),
                (b[2], b[3]),
                "{what} step {i}: terminated/truncated differ"
            );
            for (j, (x, y)) in a.iter().zip(b).enumerate().skip(1) {
                assert!(
                    (x - y).abs() <= TOL,
                    "{what} step {i} column {j}: deer {x} vs gymnasium {y}"
                );
            }
        }
    }
    assert!(
        terminated_somewhere && truncated_somewhere,
        "the cases should cover both episode endings"
    );
    std::fs::remove_dir_all(&root).ok();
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
