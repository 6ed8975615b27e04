//! `scripts/study arms`: the kept records a mechanism stage leaves under $STUDY_KEEP. A machine can be
//! replaced between sessions and runs/ with it; a stage rerun there must restore every kept branch
//! instead of rerunning it (and train no trunk for a seed whose branches are all kept), rebuild only
//! what is missing, and report from the kept records exactly what it reports from the full runs.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{ok, only_run, tmp};

const ARMS: &str = "t+uniform t+deer+a0.4+b0.4";

/// A tiny Hopper trunk recipe, `DIR/cfg/tiny-trunk.toml` (rewards logged: DEER branches warm
/// their detector with them).
fn trunk_config(dir: &Path) -> PathBuf {
    let cfg = dir.join("cfg");
    std::fs::create_dir_all(&cfg).unwrap();
    std::fs::write(
        cfg.join("tiny-trunk.toml"),
        "seed = 3\ntotal_steps = 1200\n[env]\ntask = \"hopper-v4\"\nnum_envs = 2\n\
         [agent]\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 2000\n\
         [train]\nlearning_starts = 200\ndevice = \"cpu\"\nlog_every = 100\ncheckpoint_every = 300\n\
         log_rewards = true\n",
    )
    .unwrap();
    cfg
}

/// `scripts/study arms tiny 0-1 ARMS` through a friction change at 1200, 400 steps after.
fn arms(dir: &Path) -> Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/study");
    Command::new("bash")
        .arg(script)
        .args(["arms", "tiny", "0-1", ARMS])
        .args(["--set", "total_steps=1600"])
        .args(["--set", "env.changes=[{at_step = 1200, friction_scale = 0.5}]"])
        .env("DEER_BIN", env!("CARGO_BIN_EXE_deer"))
        .env("STUDY_OUT", dir.join("runs"))
        .env("STUDY_KEEP", dir.join("kept"))
        .env("STUDY_CONFIGS", dir.join("cfg"))
        .env_remove("STUDY_JOBS")
        .output()
        .unwrap()
}

fn report(paths: &[PathBuf], out: &Path) {
    let mut c = common::deer();
    c.arg("report").args(paths).arg("--out").arg(out);
    ok(c.output().unwrap());
}

/// Every table the report writes (report.md names its source folders, so it differs by path).
fn tables(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no tables in {}", dir.display());
    v
}

fn arm_dirs(root: &Path) -> Vec<PathBuf> {
    ARMS.split(' ').map(|n| root.join("tiny").join(n)).collect()
}

#[test]
fn a_lost_runs_folder_is_restored_from_the_kept_records_and_reports_the_same() {
    let d = tmp("kept");
    trunk_config(&d);
    ok(arms(&d));
    let kept = d.join("kept");
    // every branch kept, without the files a report never reads
    for a in arm_dirs(&kept) {
        for s in ["s0", "s1"] {
            let run = only_run(&a.join(s));
            for f in [
                "summary.json",
                "episodes.csv",
                "config.toml",
                "provenance.jsonl",
                "metrics.csv",
            ] {
                assert!(run.join(f).is_file(), "{} lacks {f}", run.display());
            }
            for e in std::fs::read_dir(&run).unwrap() {
                let n = e.unwrap().file_name().to_string_lossy().to_string();
                assert!(
                    !n.starts_with("checkpoint.bin") && !n.ends_with(".safetensors") && n != "rewards.csv",
                    "{} keeps {n}",
                    run.display()
                );
            }
        }
    }
    assert!(!kept.join("tiny/trunk").exists(), "a trunk was kept");
    report(&arm_dirs(&d.join("runs")), &d.join("full"));
    let episodes = std::fs::read(only_run(&kept.join("tiny/t+uniform/s1")).join("episodes.csv")).unwrap();

    // the machine is replaced: runs/ is gone; every branch comes back from its record, no trunk trains
    std::fs::remove_dir_all(d.join("runs")).unwrap();
    let o = ok(arms(&d));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.matches("restored from").count(), 4, "{out}");
    assert!(
        !d.join("runs/tiny/trunk").exists(),
        "a trunk trained for kept branches: {out}"
    );
    report(&arm_dirs(&kept), &d.join("from-kept"));
    assert_eq!(tables(&d.join("full")), tables(&d.join("from-kept")));

    // one record lost as well: only its seed's trunk and that branch run again, to the same record
    std::fs::remove_dir_all(d.join("runs")).unwrap();
    std::fs::remove_dir_all(kept.join("tiny/t+uniform/s1")).unwrap();
    let o = ok(arms(&d));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("runs/tiny/trunk/s1: starting"), "{out}");
    assert!(!out.contains("trunk/s0"), "seed 0's branches are kept: {out}");
    assert_eq!(out.matches("restored from").count(), 3, "{out}");
    let again = std::fs::read(only_run(&kept.join("tiny/t+uniform/s1")).join("episodes.csv")).unwrap();
    assert_eq!(episodes, again, "the rerun branch differs from its lost record");
}

/// `DIR/grids/tiny-arms.toml`: the arms of `arms()` as a grid of branches over the tiny trunk recipe
/// (the trunk grid `tiny-trunks.toml`), the same change.
fn write_grids(dir: &Path) {
    let g = dir.join("grids");
    std::fs::create_dir_all(&g).unwrap();
    std::fs::write(
        g.join("tiny-trunks.toml"),
        "name = \"tiny-trunks\"\nconfigs = [\"../cfg/tiny-trunk.toml\"]\n",
    )
    .unwrap();
    let arms: Vec<String> = ARMS.split(' ').map(|a| format!("\"{a}\"")).collect();
    std::fs::write(
        g.join("tiny-arms.toml"),
        format!(
            "name = \"tiny-arms\"\ntrunk = \"tiny-trunks.toml\"\n\
             set = {{ total_steps = 1600, \"env.changes\" = [{{ at_step = 1200, friction_scale = 0.5 }}] }}\n\
             arms = [{}]\n",
            arms.join(", ")
        ),
    )
    .unwrap();
}

/// `scripts/study sweep tiny tiny-arms 0-1 REPORT` with the grids of `write_grids`.
fn sweep_step(dir: &Path, keep: &str, report: &Path) -> Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/study");
    Command::new("bash")
        .arg(script)
        .args(["sweep", "tiny", "tiny-arms", "0-1"])
        .arg(report)
        .env("DEER_BIN", env!("CARGO_BIN_EXE_deer"))
        .env("STUDY_OUT", dir.join("runs"))
        .env("STUDY_KEEP", dir.join(keep))
        .env("STUDY_GRIDS", dir.join("grids"))
        .env_remove("STUDY_JOBS")
        .output()
        .unwrap()
}

#[test]
fn the_study_as_a_grid_writes_the_records_and_report_that_arms_writes() {
    let d = tmp("grid");
    trunk_config(&d);
    write_grids(&d);
    // the same cell through the old path (`arms`) and through the grid (`sweep`)
    ok(arms(&d));
    let kept = d.join("kept");
    report(&arm_dirs(&kept), &d.join("from-arms"));
    ok(sweep_step(&d, "kept-grid", &d.join("from-grid")));
    let grid_kept = d.join("kept-grid");
    for a in ARMS.split(' ') {
        for s in ["s0", "s1"] {
            let old = only_run(&kept.join("tiny").join(a).join(s));
            let new = grid_kept.join("tiny").join(a).join(s).join(format!("{a}__{s}"));
            for f in ["episodes.csv", "eval.csv", "config.toml"] {
                let (x, y) = (
                    std::fs::read(old.join(f)).unwrap(),
                    std::fs::read(new.join(f)).unwrap(),
                );
                assert!(x == y, "{a} {s}: {f} differs between the two paths");
            }
        }
    }
    // two trainings of the same runs: every table but the wall-clock one
    let results = |dir: &Path| {
        let mut t = tables(dir);
        t.retain(|(name, _)| name != "table2_time_per_step.csv");
        t
    };
    assert_eq!(results(&d.join("from-arms")), results(&d.join("from-grid")));

    // runs/ lost: every branch is restored from its record, no trunk trains, the report is the same
    std::fs::remove_dir_all(d.join("runs")).unwrap();
    let o = ok(sweep_step(&d, "kept-grid", &d.join("again")));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.matches("restored from").count(), 4, "{out}");
    assert!(
        !d.join("runs/sweep/tiny-trunks/tiny-trunk__s0").exists()
            && !d.join("runs/sweep/tiny-trunks/tiny-trunk__s1").exists(),
        "a trunk trained for kept branches: {out}"
    );
    assert_eq!(tables(&d.join("from-grid")), tables(&d.join("again")));
}
