//! The third hostile probe (docs/testing.md, "The hostile probe, third pass"): each case here failed
//! on a8c59f4 and passes after its mend. Tiny Hopper SAC runs, as a new user would run them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;
use common::{deer, fails, ok, only_run, runs_in, tmp};

fn config(dir: &Path, extra: &str) -> PathBuf {
    common::tiny_hopper(dir, extra)
}

fn train(cfg: &Path, out: &Path, set: &[&str]) -> Output {
    common::train_output(cfg, out, set)
}

/// `deer ARGS... PATHS... [--set S]...`.
fn deer_with(args: &[&str], paths: &[&Path], set: &[&str]) -> Output {
    let mut c = deer();
    c.args(args).args(paths);
    for s in set {
        c.args(["--set", s]);
    }
    c.output().unwrap()
}

fn resume(run: &Path, set: &[&str]) -> Output {
    deer_with(&["train", "--resume"], &[run], set)
}

/// Every file of a run directory and its bytes (the lock too: a refused start does not even name
/// itself as the holder).
fn contents(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

/// Assert `dir` holds exactly `before`, naming the files that changed.
fn unchanged(dir: &Path, before: &BTreeMap<String, Vec<u8>>, what: &str) {
    let after = contents(dir);
    let changed: std::collections::BTreeSet<&String> = before
        .keys()
        .chain(after.keys())
        .filter(|k| before.get(*k) != after.get(*k))
        .collect();
    assert!(changed.is_empty(), "{what} changed {changed:?}");
}

fn config_line(run: &Path, key: &str) -> String {
    let text = std::fs::read_to_string(run.join("config.toml")).unwrap();
    text.lines()
        .find(|l| l.starts_with(&format!("{key} =")))
        .unwrap_or_else(|| panic!("no {key} in config.toml"))
        .to_string()
}

/// Case 1: a refused `--resume` changes not a byte of the run directory (on a8c59f4 it rewrote
/// config.toml first, so the finished run read as interrupted at total_steps = 8000).
#[test]
fn a_refused_resume_leaves_the_run_directory_byte_identical() {
    let d = tmp("refused-resume");
    let out = d.join("o");
    ok(train(&config(&d, ""), &out, &[]));
    let run = only_run(&out);
    // a log cut short: the resume must be refused, after every other check has passed
    let m = run.join("metrics.csv");
    let rows = std::fs::read(&m).unwrap();
    std::fs::write(&m, &rows[..rows.len() - 10]).unwrap();
    let before = contents(&run);
    let e = fails(resume(&run, &["total_steps=8000", "train.replay_ratio=0.5"]));
    assert!(e.contains("metrics.csv") && e.contains("cut short"), "{e}");
    unchanged(&run, &before, "a refused --resume");
    assert_eq!(config_line(&run, "total_steps"), "total_steps = 1200");
}

/// Case 1: lowering `train.replay_ratio` on resume (documented as allowed) works, and keeps
/// working on every later resume (on a8c59f4 the counter check applied the new ratio to past steps:
/// "checkpoint counters are inconsistent", for good).
#[test]
fn lowering_the_replay_ratio_on_resume_works_and_keeps_working() {
    let d = tmp("lower-ratio");
    let out = d.join("o");
    ok(train(&config(&d, ""), &out, &[]));
    let run = only_run(&out);
    ok(resume(&run, &["total_steps=1600", "train.replay_ratio=0.5"]));
    ok(resume(&run, &["total_steps=2000"]));
    ok(resume(&run, &["total_steps=2400", "train.replay_ratio=0"]));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    // 1000 learning steps at ratio 1, 400 at 0.5, 400 more at 0.5, none after
    let grad = s["grad_steps"].as_u64().unwrap();
    assert!((1395..=1405).contains(&grad), "{s}");
    assert_eq!(s["env_steps"], 2400, "{s}");
}

/// Case 1: a refused `--branch` leaves no half-built branch folder (on a8c59f4 a branch whose
/// trunk log was short left a folder without a checkpoint), and a branch at a lower replay ratio
/// than its trunk's is not refused at all.
#[test]
fn a_refused_branch_leaves_no_folder() {
    let d = tmp("refused-branch");
    let out = d.join("o");
    ok(train(&config(&d, ""), &out, &[]));
    let trunk = only_run(&out);
    let branches = d.join("b");
    let branch = |set: &[&str]| {
        deer_with(
            &["train", "--branch"],
            &[&trunk, Path::new("--out"), &branches],
            set,
        )
    };
    ok(branch(&["total_steps=1500", "train.replay_ratio=0.5"]));
    assert_eq!(runs_in(&branches).len(), 1);
    let m = trunk.join("episodes.csv");
    let rows = std::fs::read(&m).unwrap();
    std::fs::write(&m, &rows[..rows.len() / 2]).unwrap();
    let e = fails(branch(&["total_steps=1500"]));
    assert!(e.contains("episodes.csv"), "{e}");
    assert_eq!(runs_in(&branches).len(), 1, "a refused branch left a folder");
}

/// Wait until the run under `out` has logged a loss (learning began); its directory.
fn wait_learning(out: &Path) -> PathBuf {
    let t = std::time::Instant::now();
    loop {
        for run in runs_in(out) {
            let rows = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
            if rows
                .lines()
                .skip(1)
                .any(|l| l.split(',').nth(1).is_some_and(|q| !q.is_empty()))
            {
                return run;
            }
        }
        assert!(t.elapsed().as_secs() < 120, "the run never started learning");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

fn summary(run: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap()
}

/// Case 5: a stop request is heard between gradient steps, not only between env steps (on a8c59f4
/// a replay ratio of 1e9 never finished a vector step and SIGTERM went unheard), and the run
/// resumed from inside an update phase is the uninterrupted run. Ratios past 1000 are refused.
#[test]
fn a_stop_inside_a_long_update_phase_is_heard_and_resumes_exactly() {
    let d = tmp("long-phase");
    let cfg = config(&d, "");
    let set = [
        "total_steps=212",
        "train.replay_ratio=100",
        "train.log_every=2",
        "train.checkpoint_every=0",
    ];
    let straight = d.join("straight");
    ok(train(&cfg, &straight, &set));
    let want = only_run(&straight);
    let out = d.join("stopped");
    let mut c = deer();
    c.args(["train", "--config"]).arg(&cfg).arg("--out").arg(&out);
    for s in set {
        c.args(["--set", s]);
    }
    let mut child = c
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run = wait_learning(&out);
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(child.wait().unwrap().code(), Some(130));
    let per_step = 100 * 2;
    let grad = summary(&run)["grad_steps"].as_u64().unwrap();
    assert!(
        !grad.is_multiple_of(per_step),
        "stopped after {grad} gradient steps: at a vector step's end, not inside it"
    );
    ok(resume(&run, &[]));
    assert_eq!(summary(&run)["grad_steps"], summary(&want)["grad_steps"]);
    let episodes = |r: &Path| std::fs::read_to_string(r.join("episodes.csv")).unwrap();
    assert_eq!(
        episodes(&run),
        episodes(&want),
        "the resumed run differs from the uninterrupted one"
    );
    let e = fails(train(&cfg, &d.join("no"), &["train.replay_ratio=1e9"]));
    assert!(e.contains("train.replay_ratio") && e.contains("1000"), "{e}");
    // the other phase that runs whole, an evaluation, is bounded too
    let e = fails(train(
        &cfg,
        &d.join("no"),
        &["train.eval_every=100", "train.eval_episodes=1000000"],
    ));
    assert!(
        e.contains("train.eval_episodes") && e.contains("at most 1000"),
        "{e}"
    );
}

/// Case 2: every allocation a user can size is in the budget or checked before it is made: a DEER
/// run whose detector network cannot fit is refused before its directory exists (on a8c59f4 it
/// aborted at the first score: "memory allocation of 40000000000 bytes failed", no checkpoint), and
/// so are a detector and a null calibration too large for `deer detect`.
#[test]
fn a_detector_too_large_for_the_machine_is_refused_before_anything_runs() {
    let d = tmp("huge-detector");
    let cfg = config(&d, "");
    let out = d.join("o");
    let huge = "replay.deer.detector.hidden=[100000, 100000]";
    let e = fails(train(&cfg, &out, &["replay.sampler=\"deer\"", huge]));
    assert!(e.contains("replay.deer.detector.hidden"), "{e}");
    assert!(runs_in(&out).is_empty(), "a refused run left a directory");
    let rewards = d.join("rewards.txt");
    let text: String = (0..4000).map(|i| format!("{}\n", (i % 7) as f64)).collect();
    std::fs::write(&rewards, text).unwrap();
    let refused = |args: &[&str]| {
        let o = deer()
            .args(["detect", "--rewards"])
            .arg(&rewards)
            .args(args)
            .output()
            .unwrap();
        let e = fails(o);
        assert!(e.contains("available on this machine"), "{args:?}: {e}");
    };
    ok(deer()
        .args(["detect", "--rewards"])
        .arg(&rewards)
        .output()
        .unwrap());
    refused(&["--null-steps", "100000000000"]);
    refused(&["--window", "400000000", "--segments", "2", "--quantiles", "0"]);
}

/// The global steps of a run's eval.csv rows.
fn eval_steps(run: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(run.join("eval.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect()
}

/// Case 9: raising `train.eval_every` from 0 on resume evaluates once where the run stands, then on
/// the schedule (on a8c59f4 it wrote one evaluation per step to catch up with a schedule at 0).
#[test]
fn raising_eval_every_on_resume_does_not_catch_up_step_by_step() {
    let d = tmp("eval-every");
    let out = d.join("o");
    ok(train(
        &config(&d, "eval_every = 0\neval_episodes = 1\n"),
        &out,
        &[],
    ));
    let run = only_run(&out);
    assert!(eval_steps(&run).is_empty());
    ok(resume(&run, &["total_steps=2000", "train.eval_every=300"]));
    assert_eq!(eval_steps(&run), [1202, 1500, 1800]);
}

/// Case 10: a change that cannot act on the task is refused, naming why (on a8c59f4 a friction
/// change on InvertedDoublePendulum, whose geoms never touch, was accepted: episodes identical to a
/// run without it, while the report treated it as a change).
#[test]
fn a_change_that_cannot_act_on_the_task_is_refused() {
    let d = tmp("inert-change");
    let cfg = config(&d, "");
    let idp = [
        "env.task=\"inverted-double-pendulum-v4\"",
        "env.changes=[{at_step = 600, friction_scale = 0.5}]",
    ];
    let e = fails(train(&cfg, &d.join("o"), &idp));
    assert!(
        e.contains("friction") && e.contains("cannot act") && e.contains("env.changes[0]"),
        "{e}"
    );
    // damping acts there, and friction on Hopper
    let ok_idp = [
        "env.task=\"inverted-double-pendulum-v4\"",
        "env.changes=[{at_step = 600, damping_scale = 2.0}]",
        "total_steps=700",
    ];
    ok(train(&cfg, &d.join("idp"), &ok_idp));
    ok(train(
        &cfg,
        &d.join("hop"),
        &[
            "env.changes=[{at_step = 600, friction_scale = 0.5}]",
            "total_steps=700",
        ],
    ));
    let e = fails(
        deer()
            .args(["eval"])
            .arg(only_run(&d.join("idp")))
            .args(["--physics", "friction=2"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("cannot act"), "{e}");
}

/// Case 6: a sweep compares every result setting of a stored run with the grid's, not only the
/// keys it varies (on a8c59f4, after the grid's learning_starts and replay_ratio changed, `--list`
/// called the old runs Done and the sweep skipped them).
#[test]
fn a_sweep_refuses_runs_of_another_experiment_naming_the_settings() {
    let d = tmp("sweep-identity");
    let base = |learning: u64| {
        let text = format!(
            "total_steps = 400\n[env]\ntask = \"hopper-v4\"\n[agent]\nhidden = [16, 16]\nbatch_size = 16\n\
             [replay]\ncapacity = 1000\n[train]\nlearning_starts = {learning}\ndevice = \"cpu\"\nlog_every = 100\n"
        );
        std::fs::write(d.join("hopper.toml"), text).unwrap();
    };
    let grid = d.join("grid.toml");
    std::fs::write(
        &grid,
        "name = \"g\"\nconfigs = [\"hopper.toml\"]\n[axes]\n\"replay.sampler\" = [\"per\", \"uniform\"]\n",
    )
    .unwrap();
    let out = d.join("out");
    let sweep = |extra: &[&str]| {
        deer()
            .arg("sweep")
            .arg(&grid)
            .args(["--seeds", "0"])
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap()
    };
    base(100);
    ok(sweep(&[]));
    base(200);
    let list = String::from_utf8(ok(sweep(&["--list"])).stdout).unwrap();
    assert!(!list.contains("Done"), "{list}");
    assert!(
        list.contains("train.learning_starts = 100 (the grid: 200)"),
        "{list}"
    );
    let o = sweep(&[]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
    assert_ne!(
        j["skipped_finished"], 2,
        "the sweep skipped runs of another experiment: {j}"
    );
}

/// `deer report ROOT --out OUT`, which must succeed; its JSON summary.
fn report(root: &Path, out: &Path) -> serde_json::Value {
    let o = ok(deer()
        .arg("report")
        .arg(root)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap());
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Cases 7 and 8: the report trusts what a run recorded over an edited config.toml, and finds a
/// run nested in another (on a8c59f4 a config.toml edited from per to cer made a "cer" column
/// without a word, and `--branch T --out T` then `deer report` gave "runs": 1, "skipped": []).
#[test]
fn the_report_trusts_the_runs_record_and_finds_nested_runs() {
    let d = tmp("report-record");
    let cfg = config(&d, "");
    let out = d.join("runs");
    ok(train(&cfg, &out, &["total_steps=600"]));
    ok(train(&cfg, &out, &["total_steps=600", "seed=4"]));
    let runs = runs_in(&out);
    let trunk = &runs[0];
    ok(deer_with(
        &["train", "--branch"],
        &[trunk, Path::new("--out"), trunk],
        &["total_steps=900"],
    ));
    let j = report(&out, &d.join("r1"));
    assert_eq!(j["runs"], 3, "the branch inside its trunk was not found: {j}");
    let edited = &runs[1];
    let p = edited.join("config.toml");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replace("sampler = \"per\"", "sampler = \"cer\"")).unwrap();
    let j = report(&out, &d.join("r2"));
    assert_eq!(j["runs"], 2, "{j}");
    let skipped = j["skipped"].to_string();
    assert!(
        skipped.contains("replay.sampler") && skipped.contains("edited"),
        "{skipped}"
    );
}

/// Cases 11 and 12: a Slurm script carries no name or path it cannot write safely (on a8c59f4 a grid
/// named "x\ntouch INJECTED" wrote a shell line into the sbatch script, and a space or '%' in
/// `--out` went into `#SBATCH --output=` unquoted, where Slurm splits and expands it).
#[test]
fn slurm_scripts_refuse_unsafe_names_and_paths() {
    let d = tmp("slurm-safe");
    std::fs::write(
        d.join("hopper.toml"),
        "total_steps = 400\n[env]\ntask = \"hopper-v4\"\n",
    )
    .unwrap();
    let emit = |name: &str, out: &Path| {
        let grid = d.join("grid.toml");
        std::fs::write(&grid, format!("name = {name:?}\nconfigs = [\"hopper.toml\"]\n")).unwrap();
        deer()
            .arg("sweep")
            .arg(&grid)
            .args(["--seeds", "0", "--emit", "slurm", "--out"])
            .arg(out)
            .output()
            .unwrap()
    };
    let e = fails(emit("x\ntouch INJECTED", &d.join("out")));
    assert!(e.contains("name") && e.contains("letters, digits"), "{e}");
    for bad in ["with space", "100%", "quo'te"] {
        let e = fails(emit("g", &d.join(bad)));
        assert!(e.contains("--out") && e.contains("Slurm"), "{bad}: {e}");
        assert!(!d.join(bad).exists(), "{bad}: a refused script left a folder");
    }
    let o = ok(emit("g", &d.join("plain")));
    let hint = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(
        hint.contains("sbatch '"),
        "the submit hint quotes the script's path: {hint}"
    );
}

/// Case 14: a resume removes the scratch files a kill -9 left mid-write (on a8c59f4
/// `policy.safetensors.<pid>-N.tmp` stayed for good).
#[test]
fn a_resume_removes_stale_scratch_files() {
    let d = tmp("scratch");
    let out = d.join("o");
    ok(train(&config(&d, ""), &out, &["total_steps=400"]));
    let run = only_run(&out);
    let stale = ["policy.safetensors.4242-0.tmp", "checkpoint.bin.tmp"];
    for s in stale {
        std::fs::write(run.join(s), b"partial").unwrap();
    }
    ok(resume(&run, &["total_steps=600"]));
    for s in stale {
        assert!(!run.join(s).exists(), "{s} left after the resume");
    }
}

/// Case 14: DEER settings no run of this length can use get a word (on a8c59f4 a detector window
/// no run could fill was accepted in silence, and `priority_log_steps = [0, 100000]` wrote step 0
/// as step_201.csv and never wrote 100000).
#[test]
fn deer_settings_the_run_cannot_use_are_refused_or_warned() {
    let d = tmp("deer-unusable");
    let cfg = config(&d, "");
    let deer = "replay.sampler=\"deer\"";
    let e = fails(train(
        &cfg,
        &d.join("a"),
        &[deer, "replay.deer.priority_log_steps=[0, 100000]"],
    ));
    assert!(
        e.contains("priority_log_steps") && e.contains("learning_starts = 200"),
        "{e}"
    );
    let o = ok(train(
        &cfg,
        &d.join("b"),
        &[
            deer,
            "total_steps=400",
            "replay.deer.detector.window=100000",
            "replay.deer.priority_log_steps=[100000]",
        ],
    ));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("window = 100000") && e.contains("never declare"),
        "{e}"
    );
    assert!(e.contains("step 100000 is past total_steps = 400"), "{e}");
}
