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
