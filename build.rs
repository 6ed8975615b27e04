//! Embeds an rpath to the MuJoCo library folder so `deer`, the tests and the benches run without
//! `LD_LIBRARY_PATH`, and fails early with the set-up command when the library is missing; records
//! the commit the binary is built from (and whether its code differed from it) for every run
//! directory's provenance (`src/provenance.rs`).
use std::path::{Path, PathBuf};
use std::process::Command;

/// The files a build reads: a change to any of them outside a commit makes the build "dirty".
const CODE: [&str; 8] = [
    "src",
    "crates",
    "shaders",
    "vendor",
    "benches",
    "build.rs",
    "Cargo.toml",
    "Cargo.lock",
];

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let dir = std::env::var("MUJOCO_DYNAMIC_LINK_DIR").unwrap_or_else(|_| {
        let root = std::env::var("CARGO_MANIFEST_DIR").unwrap();
        format!("{root}/.deps/mujoco/lib")
    });
    let lib = PathBuf::from(&dir).join("libmujoco.so");
    println!("cargo::rerun-if-changed={}", lib.display());
    if !lib.exists() {
        panic!(
            "MuJoCo 3.17.0 not found at {}: run `scripts/setup` first",
            lib.display()
        );
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    record_commit();
}

/// `DEER_GIT_COMMIT` (40 hex digits, or "unknown" outside a git checkout) and `DEER_GIT_DIRTY`
/// ("true" when the code differs from that commit), rerun when HEAD moves or the code changes.
fn record_commit() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    for p in CODE {
        println!("cargo::rerun-if-changed={}", root.join(p).display());
    }
    let git = |args: &[&str]| -> Option<String> {
        let out = Command::new("git")
            .arg("-C")
            .arg(&root)
            .args(args)
            .output()
            .ok()?;
        out.status
            .success()
            .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    if let Some(gd) = git(&["rev-parse", "--absolute-git-dir"]) {
        let gd = Path::new(&gd);
        println!("cargo::rerun-if-changed={}", gd.join("HEAD").display());
        if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
            println!("cargo::rerun-if-changed={}", gd.join(r).display());
        }
        println!("cargo::rerun-if-changed={}", gd.join("packed-refs").display());
    }
    let commit = git(&["rev-parse", "HEAD"])
        .filter(|c| c.len() == 40)
        .unwrap_or_else(|| "unknown".into());
    let mut status = vec!["status", "--porcelain", "--untracked-files=all", "--"];
    status.extend(CODE);
    let dirty = match git(&status) {
        Some(s) => !s.is_empty(),
        None => false,
    };
    println!("cargo::rustc-env=DEER_CODE_PATHS={}", CODE.join(" "));
    println!("cargo::rustc-env=DEER_GIT_COMMIT={commit}");
    println!("cargo::rustc-env=DEER_GIT_DIRTY={dirty}");
}
