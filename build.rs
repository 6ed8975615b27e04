//! Embeds an rpath to the MuJoCo library folder so `deer`, the tests and the benches run without
//! `LD_LIBRARY_PATH`, and fails early with the set-up command when the library is missing.
use std::path::PathBuf;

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
}
