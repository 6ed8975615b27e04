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
