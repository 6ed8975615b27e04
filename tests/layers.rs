//! The module graph is one-way (docs/design.md, "Layers"): a module of the library uses only modules
//! of its own layer or of the layers below it. Read from the `crate::` paths of every source file,
//! grouped ones (`crate::{a, b}`) included. Cargo keeps `deer-core` below the rest (it cannot name
//! `deer`); what Cargo cannot check, that the core stays free of burn, wgpu and MuJoCo, is tested here
//! from `cargo tree`.

use std::path::Path;

/// The layers, lowest first, and the top-level modules in each.
const LAYERS: &[&[&str]] = &[
    // deer-core's modules, re-exported by the crate root
    &["rng", "crc", "files", "mem", "checkpoint", "replay"],
    &["csvio", "lock", "signals", "video", "provenance", "run_dir"],
    &["env"],
    &["agent"],
    &["adapt"],
    &["gpu"],
    &["config", "config_docs"],
    &["train", "collect", "eval", "rollout"],
    &["experiments", "report", "bench", "roofline"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The top-level module a source file belongs to (`src/adapt/refresh.rs` -> `adapt`).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel.components().next().unwrap().as_os_str().to_str().unwrap();
    first.trim_end_matches(".rs").to_string()
}

fn files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level modules named right after one `crate::`: `a::b` gives `a`, `{a::x, b}` gives `a`
/// and `b` (a group cut by a line end gives the names on its line).
fn used_modules(after: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let Some(group) = after.strip_prefix('{') else {
        return vec![ident(after)];
    };
    let (mut names, mut depth, mut start) = (Vec::new(), 0, true);
    for (i, c) in group.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 0 => break,
            '}' => depth -= 1,
            ',' if depth == 0 => start = true,
            c if start && !c.is_whitespace() => {
                names.push(ident(&group[i..]));
                start = false;
            }
            _ => {}
        }
    }
    names
}

#[test]
fn grouped_paths_name_each_module() {
    assert_eq!(used_modules("replay::Batch;"), ["replay"]);
    assert_eq!(
        used_modules("{agent::{Agent, nets}, train::logs, env};"),
        ["agent", "train", "env"]
    );
}

#[test]
fn the_core_crate_needs_neither_burn_nor_wgpu_nor_mujoco() {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "tree",
            "--offline",
            "-p",
            "deer-core",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("running cargo tree");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8(out.stdout).unwrap();
    assert!(tree.contains("deer-core") && tree.contains("gemm"), "{tree}");
    let heavy: Vec<&str> = tree
        .lines()
        .filter(|l| {
            ["burn", "wgpu", "mujoco", "cubecl"]
                .iter()
                .any(|h| l.starts_with(h))
        })
        .collect();
    assert!(heavy.is_empty(), "deer-core depends on {heavy:?}");
}

#[test]
fn every_module_uses_only_its_own_layer_and_those_below() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut all = Vec::new();
    files(&src, &mut all);
    let mut bad = Vec::new();
    let mut checked = 0;
    for f in &all {
        let from = module_of(&src, f);
        if from == "lib" || from == "main" || from == "cli" {
            continue; // the crate root and the binary's command line sit above everything
        }
        let here =
            layer_of(&from).unwrap_or_else(|| panic!("module `{from}` is in no layer: add it to LAYERS"));
        let text = std::fs::read_to_string(f).unwrap();
        for (i, line) in text.lines().enumerate() {
            for to in line.split("crate::").skip(1).flat_map(used_modules) {
                let Some(there) = layer_of(&to) else { continue };
                checked += 1;
                if there > here {
                    bad.push(format!(
                        "{}:{}: `{from}` uses `{to}` above it",
                        f.display(),
                        i + 1
                    ));
                }
            }
        }
    }
    assert!(checked > 100, "only {checked} crate:: paths found");
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
