//! `deer sweep`: a small grid runs to the end two at a time, a second call skips every finished run,
//! a run killed mid-way (kill -9 after a checkpoint) is resumed and ends with the episodes an
//! uninterrupted run writes, `--emit slurm` writes an array script, and bad grids are refused by name.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{run as deer, tmp};

/// A grid of Hopper SAC runs (per and deer, 2 seeds) of `steps` env steps, checkpointing every 300.
pub fn write_grid(dir: &Path, steps: u64) -> PathBuf {
    std::fs::write(
        dir.join("hopper.toml"),
        format!(
            "total_steps = {steps}\n[env]\ntask = \"hopper-v4\"\n[[env.changes]]\nat_step = {}\ndamping_scale = 5.0\n\
             [agent]\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 2000\n\
             [replay.deer]\npriority_refresh_every = 300\n[replay.deer.detector]\nwindow = 100\nscore_every = 25\n\
             [train]\nlearning_starts = 200\ndevice = \"cpu\"\nlog_every = 100\ncheckpoint_every = 300\n",
            steps / 2
        ),
    )
    .unwrap();
    let grid = dir.join("grid.toml");
    std::fs::write(
        &grid,
        "name = \"tiny\"\nconfigs = [\"hopper.toml\"]\n[axes]\n\"replay.sampler\" = [\"per\", \"deer\"]\n",
    )
    .unwrap();
    grid
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn sweep_runs_skips_finished_and_resumes_killed_runs() {
    let root = tmp("sweep");
    let grid = write_grid(&root, 1500);
    let out = root.join("out");
    // a run killed with SIGKILL after its first checkpoint (index 3: hopper__deer__s1)
    let mut child = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args([
            "sweep",
            s(&grid),
            "--seeds",
            "0,1",
            "--out",
            s(&out),
            "--only",
            "3",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let ckpt = out.join("tiny/hopper__deer__s1/checkpoint.bin");
    let t0 = Instant::now();
    while !ckpt.exists() {
        assert!(t0.elapsed() < Duration::from_secs(300), "no checkpoint written");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!out.join("tiny/hopper__deer__s1/summary.json").exists());
    let list =
        String::from_utf8(deer(&["sweep", s(&grid), "--seeds", "0,1", "--out", s(&out), "--list"]).stdout)
            .unwrap();
    assert!(list.contains("3\thopper__deer__s1\tResumable"), "{list}");
    assert!(list.contains("0\thopper__per__s0\tFresh"), "{list}");

    let o = deer(&[
        "sweep",
        s(&grid),
        "--seeds",
        "0,1",
        "--jobs",
        "2",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["runs"], 4);
    assert_eq!(j["finished"].as_array().unwrap().len(), 3, "{j}");
    assert_eq!(
        j["resumed_and_finished"],
        serde_json::json!(["hopper__deer__s1"]),
        "{j}"
    );
    for id in [
        "hopper__per__s0",
        "hopper__per__s1",
        "hopper__deer__s0",
        "hopper__deer__s1",
    ] {
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("tiny").join(id).join("summary.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(summary["env_steps"], 1500, "{id}");
        assert_eq!(summary["interrupted"], false, "{id}");
    }
    // the resumed run wrote what an uninterrupted one writes
    let fresh = root.join("fresh");
    let o = deer(&[
        "sweep",
        s(&grid),
        "--seeds",
        "0,1",
        "--out",
        s(&fresh),
        "--only",
        "hopper__deer__s1",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["episodes.csv", "detector.csv"] {
        let a = std::fs::read(out.join("tiny/hopper__deer__s1").join(f)).unwrap();
        let b = std::fs::read(fresh.join("tiny/hopper__deer__s1").join(f)).unwrap();
        assert!(a == b, "{f} differs after kill -9 and resume");
    }

    // everything finished: a second sweep runs nothing
    let o = deer(&["sweep", s(&grid), "--seeds", "0,1", "--out", s(&out)]);
    assert!(o.status.success());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["skipped_finished"], 4, "{j}");
    assert_eq!(j["finished"].as_array().unwrap().len(), 0);

    // a grid whose base changed under a finished run is refused, not mixed in
    let text = std::fs::read_to_string(root.join("hopper.toml")).unwrap();
    std::fs::write(
        root.join("hopper.toml"),
        text.replace("hidden = [16, 16]", "hidden = [32, 32]"),
    )
    .unwrap();
    let o = deer(&["sweep", s(&grid), "--seeds", "0,1", "--out", s(&out)]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("holds another experiment"));

    // the report reads the sweep
    std::fs::write(root.join("hopper.toml"), text).unwrap();
    let rep = root.join("report");
    let o = deer(&["report", s(&out), "--out", s(&rep)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["runs"], 4, "{j}");
    assert_eq!(j["skipped"], serde_json::json!([]), "{j}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn emit_slurm_writes_an_array_script() {
    let root = tmp("emit");
    let grid = write_grid(&root, 600);
    let out = root.join("out");
    let o = deer(&[
        "sweep",
        s(&grid),
        "--seeds",
        "0-2",
        "--out",
        s(&out),
        "--emit",
        "slurm",
        "--cpus-per-task",
        "1",
        "--time",
        "0:10:00",
        "--gres",
        "gpu:1",
        "--partition",
        "gpu",
        "--account",
        "lab-42",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let path = PathBuf::from(String::from_utf8(o.stdout).unwrap().trim());
    let script = std::fs::read_to_string(&path).unwrap();
    assert!(script.starts_with("#!/bin/bash\n"));
    for want in [
        "#SBATCH --array=0-5\n",
        "#SBATCH --requeue\n",
        "#SBATCH --cpus-per-task=1\n",
        "#SBATCH --time=0:10:00\n",
        "#SBATCH --gres=gpu:1\n",
        "#SBATCH --partition=gpu\n",
        "#SBATCH --account=lab-42\n",
        "--seeds 0-2",
        "--only \"$SLURM_ARRAY_TASK_ID\"",
    ] {
        assert!(script.contains(want), "{want:?} missing from\n{script}");
    }
    let tsv = std::fs::read_to_string(out.join("tiny/runs.tsv")).unwrap();
    assert_eq!(tsv.lines().count(), 7);
    assert!(tsv.contains("5\thopper__deer__s2"));
    for (flag, value, says) in [
        ("--time", "soon", "--time \"soon\""),
        ("--gres", "gpu 1", "--gres"),
    ] {
        let o = deer(&[
            "sweep",
            s(&grid),
            "--out",
            s(&out),
            "--emit",
            "slurm",
            flag,
            value,
        ]);
        assert!(!o.status.success(), "{flag} {value} was accepted");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(says),
            "{flag} {value}"
        );
    }
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn bad_grids_are_refused_by_name() {
    let root = tmp("bad");
    write_grid(&root, 600);
    let err = |grid: &str, seeds: &str| {
        let p = root.join("bad.toml");
        std::fs::write(&p, grid).unwrap();
        let o = deer(&["sweep", s(&p), "--seeds", seeds, "--list"]);
        assert!(!o.status.success(), "{grid} accepted");
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let base = "name = \"g\"\nconfigs = [\"hopper.toml\"]\n[axes]\n";
    let e = err(&format!("{base}\"env.task\" = [\"walker-v4\"]\n"), "0");
    assert!(
        e.contains("walker-v4") && e.contains("hopper-v4") && e.contains("run hopper__walker-v4__s0"),
        "{e}"
    );
    let e = err(&format!("{base}\"agent.algo\" = [\"ppo\"]\n"), "0");
    assert!(e.contains("ppo") && e.contains("td3"), "{e}");
    let e = err(&format!("{base}\"replay.sampler\" = [\"rank\"]\n"), "0");
    assert!(
        e.contains("rank") && e.contains("la3p") && e.contains("deer-doe-only"),
        "{e}"
    );
    let e = err(&format!("{base}\"replay.sampler\" = []\n"), "0");
    assert!(e.contains("has no values"), "{e}");
    let e = err("name = \"g\"\nconfigs = [\"missing.toml\"]\n", "0");
    assert!(e.contains("missing.toml"), "{e}");
    let e = err("name = \"g\"\nconfig = [\"hopper.toml\"]\n", "0");
    assert!(e.contains("unknown field") && e.contains("configs"), "{e}");
    let e = err(&format!("{base}\"replay.sampler\" = [\"per\"]\n"), "0,x");
    assert!(e.contains("--seeds"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn the_shipped_grids_expand_and_validate() {
    // (grid, runs for 3 seeds)
    for (grid, n) in [
        ("configs/paper/main.toml", 120),
        ("configs/paper/ablation.toml", 12),
        ("configs/paper/windows.toml", 9),
        ("configs/quick/main.toml", 120),
        ("configs/quick/ablation.toml", 12),
        ("configs/quick/windows.toml", 9),
    ] {
        let g = deer::experiments::grid::Grid::load(Path::new(grid), &[0, 1, 2])
            .unwrap_or_else(|e| panic!("{grid}: {e:#}"));
        assert_eq!(g.runs.len(), n, "{grid}");
        for r in &g.runs {
            let c = &r.config;
            // the physics change at half the budget
            assert_eq!(c.env.changes.len(), 1, "{}", r.id);
            assert_eq!(c.env.changes[0].at_step * 2, c.total_steps, "{}", r.id);
            if grid.starts_with("configs/paper") {
                let want = if c.env.task.name() == "inverted-double-pendulum-v4" {
                    500_000
                } else {
                    1_000_000
                };
                assert_eq!(c.total_steps, want, "{}", r.id);
            }
        }
    }
}

/// A trunk grid of tiny IDP SAC runs (1500 steps, uniform) and a grid of branches over it: uniform,
/// DEER at alpha 0.4 / beta 0.4, and the arm `sel.txt` chose, through damping x5 at the trunk's end.
fn write_branch_grid(dir: &Path) -> PathBuf {
    std::fs::write(
        dir.join("trunk.toml"),
        "total_steps = 1500\n[env]\ntask = \"inverted-double-pendulum-v4\"\napply = \"immediate\"\n\
         [agent]\nhidden = [16, 16]\nbatch_size = 32\n[replay]\ncapacity = 5000\nsampler = \"uniform\"\n\
         [replay.deer.detector]\nwindow = 100\nscore_every = 25\n\
         [train]\nlearning_starts = 500\ndevice = \"cpu\"\nlog_every = 250\nlog_rewards = true\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("trunks.toml"),
        "name = \"t\"\nconfigs = [\"trunk.toml\"]\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("sel.txt"),
        "7111.6 5 g+per+a0.6+b0.2\n6984.7 5 g+per+a0.6+b0.4\n",
    )
    .unwrap();
    let grid = dir.join("arms.toml");
    std::fs::write(
        &grid,
        "name = \"b\"\ntrunk = \"trunks.toml\"\n\
         set = { total_steps = 2500, \"env.changes\" = [{ at_step = 1500, damping_scale = 5.0 }] }\n\
         arms = [\"m+uniform\", \"m+deer+a0.4+b0.4\", { selection = \"sel.txt\", prefix = \"m\" }]\n",
    )
    .unwrap();
    grid
}

#[test]
fn a_grid_of_branches_runs_its_trunks_first_and_equals_deer_train_branch() {
    let root = tmp("branches");
    let grid = write_branch_grid(&root);
    let out = root.join("out");
    let sweep = |extra: &[&str]| {
        let mut a = vec!["sweep", s(&grid), "--seeds", "0,1", "--out", s(&out)];
        a.extend(extra);
        deer(&a)
    };
    // a branch asked for alone before its trunk ran is refused, naming the trunk
    let e = common::fails(sweep(&["--only", "m+uniform__s1"]));
    assert!(
        e.contains("trunk") && e.contains("trunk__s1") && e.contains("is not finished"),
        "{e}"
    );
    let list = String::from_utf8(common::ok(sweep(&["--list"])).stdout).unwrap();
    assert!(
        list.contains("trunk 1\ttrunk__s1\tFresh") && list.contains("2\tm+per+a0.6+b0.2__s0\tFresh"),
        "{list}"
    );

    let j: serde_json::Value = serde_json::from_slice(&common::ok(sweep(&["--jobs", "2"])).stdout).unwrap();
    assert_eq!(j["finished"].as_array().unwrap().len(), 6, "{j}");
    // each branch is `deer train --branch` of its seed's trunk with the grid's and the arm's settings
    let trunk = out.join("t/trunk__s1");
    let manual = root.join("manual");
    let mut args = vec!["train", "--branch", s(&trunk), "--out", s(&manual)];
    for set in [
        "total_steps=2500",
        "env.changes=[{at_step = 1500, damping_scale = 5.0}]",
        "replay.sampler=deer",
        "replay.per.alpha=0.4",
        "replay.per.beta_start=0.4",
        "replay.per.beta_end=0.4",
    ] {
        args.extend(["--set", set]);
    }
    common::ok(deer(&args));
    let m = common::only_run(&manual);
    for f in [
        "config.toml",
        "episodes.csv",
        "eval.csv",
        "rewards.csv",
        "detector.csv",
    ] {
        let a = std::fs::read(m.join(f)).unwrap();
        let b = std::fs::read(out.join("b/m+deer+a0.4+b0.4__s1").join(f)).unwrap();
        assert!(a == b, "{f}: the sweep's branch differs from deer train --branch");
    }
    let cfg = std::fs::read_to_string(out.join("b/m+per+a0.6+b0.2__s0/config.toml")).unwrap();
    assert!(
        cfg.contains("sampler = \"per\"") && cfg.contains("alpha = 0.6") && cfg.contains("beta_end = 0.2"),
        "{cfg}"
    );
    // a second sweep runs nothing, trunks included
    let j: serde_json::Value = serde_json::from_slice(&common::ok(sweep(&[])).stdout).unwrap();
    assert_eq!(j["skipped_finished"], 6, "{j}");
    let list = String::from_utf8(common::ok(sweep(&["--list"])).stdout).unwrap();
    assert!(list.contains("trunk 0\ttrunk__s0\tDone"), "{list}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn selection_arms_read_the_committed_file_when_the_grid_loads() {
    let root = tmp("selection");
    let grid = write_branch_grid(&root);
    let list = || {
        deer(&[
            "sweep",
            s(&grid),
            "--seeds",
            "0",
            "--out",
            s(&root.join("out")),
            "--list",
        ])
    };
    let listed = |o: std::process::Output| String::from_utf8(common::ok(o).stdout).unwrap();
    assert!(listed(list()).contains("m+per+a0.6+b0.2__s0"));
    // the file is read each time the grid loads: a new choice is a new arm
    std::fs::write(root.join("sel.txt"), "7200.0 5 g+per+a0.4+banneal+mean\n").unwrap();
    assert!(listed(list()).contains("m+per+a0.4+banneal+mean__s0"));
    // inside a git work tree the selection must be committed as it is
    let git = |args: &[&str]| {
        let o = Command::new("git")
            .args(["-c", "user.name=t", "-c", "user.email=t@t", "-C", s(&root)])
            .args(args)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "git {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    git(&["init", "-q"]);
    let e = common::fails(list());
    assert!(e.contains("sel.txt") && e.contains("not committed"), "{e}");
    git(&["add", "sel.txt"]);
    git(&["commit", "-q", "-m", "the selection"]);
    assert!(listed(list()).contains("m+per+a0.4+banneal+mean__s0"));
    std::fs::write(root.join("sel.txt"), "7300.0 5 g+per+a0.6+b1.0\n").unwrap();
    let e = common::fails(list());
    assert!(e.contains("not committed"), "{e}");
    // a bad setting name or arm is refused by name
    std::fs::write(
        root.join("bad.toml"),
        "name = \"b\"\ntrunk = \"trunks.toml\"\narms = [\"m+per+x3\"]\n",
    )
    .unwrap();
    let e = common::fails(deer(&["sweep", s(&root.join("bad.toml")), "--list"]));
    assert!(e.contains("\"x3\"") && e.contains("banneal"), "{e}");
    std::fs::write(
        root.join("bad.toml"),
        "name = \"b\"\ntrunk = \"trunks.toml\"\narms = [{ file = \"sel.txt\" }]\n",
    )
    .unwrap();
    let e = common::fails(deer(&["sweep", s(&root.join("bad.toml")), "--list"]));
    assert!(e.contains("selection"), "{e}");
    std::fs::write(
        root.join("bad.toml"),
        "name = \"b\"\nconfigs = [\"trunk.toml\"]\ntrunk = \"trunks.toml\"\n",
    )
    .unwrap();
    let e = common::fails(deer(&["sweep", s(&root.join("bad.toml")), "--list"]));
    assert!(e.contains("configs and trunk"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// Stage 4's arms through a sweep: the recency samplers, DEER told the true change point, and the
/// timing control, which waits for its seed's DEER branch and replays its trace update by update
/// (round(n q) of each of its batches after the change step, the same steps); `deer select` ranks
/// the settings by mean `after`; a control pointed at another seed's DEER run is refused by name.
#[test]
fn the_timing_control_runs_after_its_deer_arm_and_replays_its_share() {
    let root = tmp("timing");
    write_branch_grid(&root);
    let grid = root.join("s4.toml");
    std::fs::write(
        &grid,
        "name = \"s4\"\ntrunk = \"trunks.toml\"\n\
         set = { total_steps = 2500, \"env.changes\" = [{ at_step = 1500, damping_scale = 5.0 }] }\n\
         arms = [\"s4+deer-share+a0.4+b0.4\", \"s4+deer+a0.4+b0.4\", \"s4+deer+a0.4+b0.4+oracle\", \"s4+geom+g8\", \"s4+ere+e0.99\"]\n",
    )
    .unwrap();
    let out = root.join("out");
    // listed first in the grid, the control still runs after DEER (here, with two jobs)
    let j: serde_json::Value = serde_json::from_slice(
        &common::ok(deer(&[
            "sweep",
            s(&grid),
            "--seeds",
            "0",
            "--out",
            s(&out),
            "--jobs",
            "2",
        ]))
        .stdout,
    )
    .unwrap();
    assert_eq!(j["finished"].as_array().unwrap().len(), 5, "{j}");
    let (d, c) = (
        out.join("s4/s4+deer+a0.4+b0.4__s0"),
        out.join("s4/s4+deer-share+a0.4+b0.4__s0"),
    );
    let rows = |dir: &Path, f: &str| -> Vec<Vec<String>> {
        let text = std::fs::read_to_string(dir.join(f)).unwrap();
        text.lines()
            .skip(1)
            .map(|l| l.split(',').map(String::from).collect())
            .collect()
    };
    let (dr, cr) = (rows(&d, "share.csv"), rows(&c, "share.csv"));
    assert_eq!(dr.len(), 1000, "one row per update after the change");
    assert_eq!(dr.len(), cr.len());
    for (a, b) in dr.iter().zip(&cr) {
        assert_eq!(
            (&a[0], &a[1], &a[2]),
            (&b[0], &b[1], &b[2]),
            "step, batch, boundary"
        );
        let q: f64 = a[3].parse().unwrap();
        let post: f64 = b[4].parse().unwrap();
        assert_eq!(
            post,
            (32.0 * q).round(),
            "step {}: DEER's q {q}, the control drew {post}",
            a[0]
        );
    }
    assert_eq!(
        std::fs::read(d.join("share.json")).unwrap(),
        std::fs::read(c.join("share_trace.json")).unwrap()
    );
    let cfg = std::fs::read_to_string(c.join("config.toml")).unwrap();
    assert!(cfg.contains("from = \"s4+deer+a0.4+b0.4__s{seed}\""), "{cfg}");
    // the oracle's change point is the schedule's
    let sum: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("s4/s4+deer+a0.4+b0.4+oracle__s0/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(sum["change_points"], serde_json::json!([1500]), "{sum}");
    let geom = std::fs::read_to_string(out.join("s4/s4+geom+g8__s0/config.toml")).unwrap();
    assert!(geom.contains("[replay.geom]\nalpha = 8.0"), "{geom}");
    // the selection rule over the recency arms
    let sel = String::from_utf8(
        common::ok(deer(&[
            "select",
            s(&out.join("s4")),
            "--arms",
            "s4+geom+*,s4+ere+*",
        ]))
        .stdout,
    )
    .unwrap();
    let names: Vec<&str> = sel.lines().map(|l| l.split(' ').nth(2).unwrap()).collect();
    assert_eq!(names.len(), 2, "{sel}");
    assert!(
        names.contains(&"s4+geom+g8") && names.contains(&"s4+ere+e0.99"),
        "{sel}"
    );
    let means: Vec<f64> = sel
        .lines()
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert!(means[0] >= means[1], "not best first: {sel}");
    // a control replaying another seed's DEER branch is refused before it writes anything
    let trunk1 = out.join("t/trunk__s1");
    common::ok(deer(&[
        "sweep",
        s(&root.join("trunks.toml")),
        "--seeds",
        "1",
        "--out",
        s(&out),
    ]));
    let wrong = root.join("wrong");
    let e = common::fails(deer(&[
        "train",
        "--branch",
        s(&trunk1),
        "--out",
        s(&wrong),
        "--set",
        "total_steps=2500",
        "--set",
        "env.changes=[{at_step = 1500, damping_scale = 5.0}]",
        "--set",
        "replay.sampler=deer-share",
        "--set",
        &format!("replay.share.from={}", d.display()),
    ]));
    assert!(e.contains("another experiment") && e.contains("trunk"), "{e}");
    assert!(
        !wrong.exists() || std::fs::read_dir(&wrong).unwrap().next().is_none(),
        "a refused start left a run"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn setting_names_are_the_settings_docs_study_defines() {
    use deer::experiments::grid::setting_sets;
    let sets = |n: &str| setting_sets(n).unwrap_or_else(|e| panic!("{n}: {e:#}"));
    assert_eq!(
        sets("g+per+a0.6+banneal+mean"),
        [
            "replay.sampler=per",
            "replay.per.alpha=0.6",
            "replay.per.beta_start=0.4",
            "replay.per.beta_end=1.0",
            "replay.per.is_normalisation=mean"
        ]
    );
    assert_eq!(
        sets("m+deer-flat+a0.4+b0.4"),
        [
            "replay.sampler=deer-flat",
            "replay.per.alpha=0.4",
            "replay.per.beta_start=0.4",
            "replay.per.beta_end=0.4"
        ]
    );
    assert_eq!(
        sets("s+deer-doe-only+sf+first"),
        [
            "replay.sampler=deer-doe-only",
            "replay.deer.scale=median-td",
            "replay.deer.detector.arm=first"
        ]
    );
    assert_eq!(sets("m+uniform"), ["replay.sampler=uniform"]);
    assert_eq!(
        sets("s4c+geom+g16"),
        ["replay.sampler=geom", "replay.geom.alpha=16"]
    );
    assert_eq!(
        sets("s4c+ere+e0.996"),
        ["replay.sampler=ere", "replay.ere.eta=0.996"]
    );
    assert_eq!(
        sets("s4+deer+a0.4+b0.4+oracle"),
        [
            "replay.sampler=deer",
            "replay.per.alpha=0.4",
            "replay.per.beta_start=0.4",
            "replay.per.beta_end=0.4",
            "replay.deer.oracle=true"
        ]
    );
    // the timing control replays the DEER run of its own name and seed
    assert_eq!(
        sets("s4+deer-share+a0.4+b0.4"),
        [
            "replay.sampler=deer-share",
            "replay.per.alpha=0.4",
            "replay.per.beta_start=0.4",
            "replay.per.beta_end=0.4",
            "replay.share.from=s4+deer+a0.4+b0.4__s{seed}"
        ]
    );
    for bad in [
        "uniform",
        "m+",
        "m+per+a",
        "m+per+bx",
        "m+per++a0.4",
        "m+geom+g",
        "m+ere+ex",
    ] {
        assert!(setting_sets(bad).is_err(), "{bad} accepted");
    }
}

#[test]
fn the_study_grids_are_the_arms_scripts_study_ran() {
    // the kept records' arm names (docs/results/runs/TASK/NAME) and each cell's change
    for (grid, seeds, names, change) in [
        ("halfcheetah-mechanism", [10], "m", ("damping", 2.0)),
        ("halfcheetah-mechanism-second", [20], "m2", ("damping", 1.5)),
        ("halfcheetah-td3-mechanism", [20], "m", ("damping", 2.0)),
    ] {
        let path = format!("configs/study/grids/{grid}.toml");
        let g = deer::experiments::grid::Grid::load(Path::new(&path), &seeds)
            .unwrap_or_else(|e| panic!("{path}: {e:#}"));
        let per = if grid.contains("td3") {
            "per+a0.6+b0.2"
        } else {
            "per+a0.6+banneal+mean"
        };
        let want: Vec<String> = [
            "uniform",
            per,
            "per+a0.4+b0.4",
            "deer+a0.4+b0.4",
            "deer-flat+a0.4+b0.4",
        ]
        .iter()
        .map(|a| format!("{names}+{a}__s{}", seeds[0]))
        .collect();
        let ids: Vec<&str> = g.runs.iter().map(|r| r.id.as_str()).collect();
        assert_eq!(ids, want, "{path}");
        for r in &g.runs {
            let c = &r.config;
            assert_eq!(
                (c.total_steps, c.seed, c.env.changes.len()),
                (180_000, seeds[0], 1),
                "{}",
                r.id
            );
            let ch = &c.env.changes[0];
            let scale = if change.0 == "damping" {
                ch.damping_scale
            } else {
                ch.friction_scale
            };
            assert_eq!((ch.at_step, scale), (150_000, change.1), "{}", r.id);
            let keep = Path::new("docs/results/runs").join(if grid.contains("td3") {
                "halfcheetah-td3"
            } else {
                "halfcheetah"
            });
            let arm = r.id.rsplit_once("__").unwrap().0;
            // stage 1 ran before records were kept
            let kept = grid == "halfcheetah-mechanism" || keep.join(arm).is_dir();
            assert!(kept, "{}: no kept records of arm {arm}", r.id);
        }
    }
    // every cell's trunk grid: one run of its trunk recipe per seed
    for t in ["halfcheetah", "halfcheetah-td3", "hopper", "ant"] {
        let path = format!("configs/study/grids/{t}-trunks.toml");
        let g = deer::experiments::grid::Grid::load(Path::new(&path), &[0, 1])
            .unwrap_or_else(|e| panic!("{path}: {e:#}"));
        let ids: Vec<&str> = g.runs.iter().map(|r| r.id.as_str()).collect();
        assert_eq!(
            ids,
            [format!("{t}-trunk__s0"), format!("{t}-trunk__s1")],
            "{path}"
        );
        assert!(
            g.runs
                .iter()
                .all(|r| r.config.env.changes.is_empty() && r.config.train.log_rewards),
            "{path}"
        );
    }
    // stage 3's cell follows its committed calibration choice
    let choice =
        std::fs::read_to_string("docs/results/halfcheetah-td3-mechanism-calibration/choice.txt").unwrap();
    assert!(choice.starts_with("chosen damping 2.0"), "{choice}");
}
