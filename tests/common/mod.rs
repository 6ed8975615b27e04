//! What the integration tests share: a fresh scratch folder per test and the `deer` binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh, empty folder for one test: `deer-<test file>-<pid>-<name>` in the temp dir.
pub fn tmp(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary's path");
    let stem = exe.file_stem().and_then(|s| s.to_str()).unwrap_or("test");
    let area = stem.split('-').next().unwrap_or(stem);
    let d = std::env::temp_dir().join(format!("deer-{area}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The `deer` binary this build made, with backtraces off (an error must read as one).
/// `DEER_TEST_BIN` names another build to run the tests against instead (to show that a test fails
/// on the build before its mend: docs/testing.md).
pub fn deer() -> Command {
    let bin = std::env::var_os("DEER_TEST_BIN").unwrap_or(env!("CARGO_BIN_EXE_deer").into());
    let mut c = Command::new(bin);
    c.env_remove("RUST_BACKTRACE");
    c
}

/// `deer ARGS...`, run to its end.
pub fn run(args: &[&str]) -> Output {
    deer().args(args).output().unwrap()
}

/// `deer train --config CONFIG --out OUT [--set ...]`, which must succeed; its summary (stdout).
pub fn train(config: &Path, out: &Path, sets: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    for s in sets {
        args.extend(["--set", s]);
    }
    let o = run(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// A small, fast Hopper SAC run (PER): 1200 steps, learning from 200, checkpoints every 300; `extra`
/// is appended to its `[train]` table. Written to `dir/c.toml`.
pub fn tiny_hopper(dir: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "seed = 3\ntotal_steps = 1200\n[env]\ntask = \"hopper-v4\"\nnum_envs = 2\n\
         [agent]\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 2000\nsampler = \"per\"\n\
         [train]\nlearning_starts = 200\ndevice = \"cpu\"\nlog_every = 100\ncheckpoint_every = 300\n{extra}"
    );
    let p = dir.join("c.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// stderr of a command that must fail: non-zero status, no panic or backtrace.
pub fn fails(o: Output) -> String {
    let e = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "expected a failure, got success: {e}");
    assert!(
        !e.contains("panicked") && !e.contains("stack backtrace") && !e.contains("RUST_BACKTRACE"),
        "a panic instead of an error: {e}"
    );
    e
}

/// A command that must succeed (its stderr shown if not).
pub fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// `deer train --config CONFIG --out OUT [--set ...]`, whatever its outcome.
pub fn train_output(cfg: &Path, out: &Path, set: &[&str]) -> Output {
    let mut c = deer();
    c.args(["train", "--config"]).arg(cfg).arg("--out").arg(out);
    for s in set {
        c.args(["--set", s]);
    }
    c.output().unwrap()
}

/// The run directories under `out`, sorted (none if `out` does not exist).
pub fn runs_in(out: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(out)
        .map(|rd| rd.map(|e| e.unwrap().path()).filter(|p| p.is_dir()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// The one run directory under `out`.
pub fn only_run(out: &Path) -> PathBuf {
    let v = runs_in(out);
    assert_eq!(v.len(), 1, "{v:?}");
    v[0].clone()
}
