//! The module graph is one-way (docs/design.md, "Layers"): a module of the library uses only modules
//! of its own layer or of the layers below it. Read from the `crate::` paths of every source file.

use std::path::Path;

/// The layers, lowest first, and the top-level modules in each.
const LAYERS: &[&[&str]] = &[
    &[
        "rng",
        "crc",
        "csvio",
        "mem",
        "lock",
        "signals",
        "checkpoint",
        "video",
        "provenance",
    ],
    &["env"],
    &["replay"],
    &["agent"],
    &["adapt"],
    &["gpu"],
    &["config", "config_docs"],
    &["train", "collect", "eval", "rollout"],
    &["experiments", "report", "bench"],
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
            for part in line.split("crate::").skip(1) {
                let to: String = part
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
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
