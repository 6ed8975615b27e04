//! The Python package over deer-core (crates/deer-py): build its wheel with maturin (installed by
//! `scripts/setup`), unpack it and run its tests (crates/deer-py/tests) with numpy, against the
//! papers' equations and against this build's `deer detect`; and the examples (examples/python) where
//! torch and Stable-Baselines3 are installed.
//!
//! The wheel builds in its own target folder (`target/python`): `cargo test` holds the lock of
//! `target/` while its tests run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The wheel built and unpacked once for this file's tests (they run in one process).
fn built_package() -> &'static Path {
    static SITE: OnceLock<PathBuf> = OnceLock::new();
    SITE.get_or_init(build_package)
}

/// Build the wheel and unpack it into a fresh folder; returns that folder.
fn build_package() -> PathBuf {
    let venv = root().join(".deps/venv/bin");
    let maturin = venv.join("maturin");
    assert!(
        maturin.exists(),
        "{} is missing: run scripts/setup (it installs maturin)",
        maturin.display()
    );
    let out = root().join("target/python");
    let wheels = out.join("wheels-test");
    let _ = std::fs::remove_dir_all(&wheels);
    let status = Command::new(&maturin)
        .args(["build", "--release", "--quiet", "-i"])
        .arg(venv.join("python"))
        .arg("-o")
        .arg(&wheels)
        .current_dir(root().join("crates/deer-py"))
        .env("CARGO_TARGET_DIR", &out)
        .status()
        .expect("running maturin");
    assert!(status.success(), "maturin build failed");
    let wheel = std::fs::read_dir(&wheels)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .expect("maturin wrote no wheel");
    // one wheel for every CPython >= 3.9 (PyO3's stable ABI: docs/python.md)
    let name = wheel.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.contains("-cp39-abi3-"), "{name} is not an abi3 wheel");
    let site = out.join("site-test");
    let _ = std::fs::remove_dir_all(&site);
    let status = Command::new(venv.join("python"))
        .args(["-m", "zipfile", "-e"])
        .arg(&wheel)
        .arg(&site)
        .status()
        .unwrap();
    assert!(status.success(), "unpacking {}", wheel.display());
    site
}

#[test]
fn the_python_package_passes_its_tests() {
    let site = built_package();
    let out = Command::new(root().join(".deps/venv/bin/python"))
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(root().join("crates/deer-py/tests"))
        .env("PYTHONPATH", site)
        .env("DEER_BIN", env!("CARGO_BIN_EXE_deer"))
        .output()
        .expect("running python");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    // every test ran: none skipped (the detector's comparison needs DEER_BIN, set above)
    assert!(!log.contains("skipped"), "{log}");
    let ran = log
        .lines()
        .find_map(|l| l.strip_prefix("Ran ")?.split(' ').next()?.parse::<usize>().ok())
        .unwrap_or(0);
    assert!(ran >= 20, "only {ran} Python tests ran:\n{log}");
}

/// The python for an examples' test file: `$var`, else `default` (under the repository); Err (why)
/// when it cannot import `imports`.
fn example_python(var: &str, default: &str, imports: &str) -> Result<PathBuf, String> {
    let python = std::env::var_os(var)
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(default));
    let has = Command::new(&python)
        .args(["-c", &format!("import {imports}")])
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    match has.status.success() {
        true => Ok(python),
        false => Err(format!(
            "{} cannot import {imports}; set {var} to a python that can",
            python.display()
        )),
    }
}

/// Run an examples' test file (examples/python) with the python `example_python` found, over the
/// built package: all `tests` of them, none skipped; skipped, saying why, where that python is
/// missing (CI installs no torch or jax).
fn run_example_tests(python: Result<PathBuf, String>, file: &str, tests: usize) {
    let python = match python {
        Ok(p) => p,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let site = built_package();
    let out = Command::new(&python)
        .args(["-m", "unittest", "-v"])
        .arg(root().join("examples/python").join(file))
        .env("PYTHONPATH", site)
        .output()
        .expect("running python");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains(&format!("Ran {tests} tests")) && !log.contains("skipped"),
        "{log}"
    );
}

#[test]
fn the_examples_learn_where_torch_is_installed() {
    let python = example_python(
        "DEER_TORCH_PYTHON",
        ".deps/venv/bin/python",
        "torch, gymnasium, mujoco, stable_baselines3",
    );
    run_example_tests(python, "test_examples.py", 3);
}

#[test]
fn the_jax_example_learns_where_jax_is_installed() {
    let python = example_python(
        "DEER_JAX_PYTHON",
        ".deps/jax-venv/bin/python",
        "jax, optax, gymnasium, mujoco",
    );
    run_example_tests(python, "test_example_jax.py", 2);
}

/// `pip install ./crates/deer-py` into a fresh virtual environment, as for any maturin project (pip
/// fetches maturin and numpy from PyPI into the build and the venv; the crate's build is shared with
/// the wheel's above through CARGO_TARGET_DIR): the package imports, works and reports the crate's
/// version. It waits for the wheel above first: two maturin builds in one target folder at once
/// race on its staging folder (`target/python/maturin`), and CI's clean clone fails on that.
#[test]
fn pip_installs_the_package_from_the_source_tree_into_a_fresh_venv() {
    built_package();
    let venv = root().join("target/python/venv-pip-test");
    let _ = std::fs::remove_dir_all(&venv);
    let status = Command::new(root().join(".deps/venv/bin/python"))
        .args(["-m", "venv"])
        .arg(&venv)
        .status()
        .expect("creating a venv");
    assert!(status.success(), "python -m venv failed");
    let out = Command::new(venv.join("bin/pip"))
        .args(["install", "--quiet", "--disable-pip-version-check"])
        .arg(root().join("crates/deer-py"))
        .env("CARGO_TARGET_DIR", root().join("target/python"))
        .output()
        .expect("running pip");
    assert!(
        out.status.success(),
        "pip install failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let check = "import deer_replay as dr, numpy as np\n\
                 b = dr.ReplayBuffer(10, 2, 1, sampler='per', seed=0)\n\
                 b.add(np.zeros((4, 2), np.float32), np.zeros((4, 1), np.float32), np.ones(4, np.float32),\n\
                       np.zeros((4, 2), np.float32), np.zeros(4, bool))\n\
                 assert b.sample(3)['obs'].shape == (3, 2)\n\
                 print(dr.__version__)";
    let out = Command::new(venv.join("bin/python"))
        .args(["-c", check])
        .current_dir(std::env::temp_dir()) // not the source tree: the installed package
        .output()
        .expect("running the venv's python");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cargo = std::fs::read_to_string(root().join("crates/deer-py/Cargo.toml")).unwrap();
    let crate_version = cargo
        .lines()
        .find_map(|l| l.strip_prefix("version = \""))
        .and_then(|v| v.strip_suffix('"'))
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), crate_version);
    let _ = std::fs::remove_dir_all(&venv);
}
