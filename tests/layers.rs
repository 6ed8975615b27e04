//! The module graph is one-way (docs/design.md, "Layers"): a module of the library uses only modules
//! of its own layer or of the layers below it. Read from the `crate::` paths of every source file's
//! code (comments left out), grouped ones (`crate::{a, b}`, over several lines too) included; a
//! name in no layer is an error. Cargo keeps `deer-core` below the rest (it cannot name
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
    &["train", "eval", "rollout"],
    // `deer collect` is the training loop without learning: it stands on train's rows and log
    &["collect"],
    &["experiments", "report", "bench", "roofline"],
];

/// Exported macros (`crate::name!`) and the module that defines each: a use of one is a use of
/// that module.
const MACROS: &[(&str, &str)] = &[("rows", "csvio")];

fn layer_of(module: &str) -> Option<usize> {
    let module = MACROS
        .iter()
        .find(|(m, _)| *m == module)
        .map_or(module, |(_, defined)| defined);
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

/// Source text without its comments (line, block and doc comments), strings kept: a path named
/// in a comment is no use, and `"http://..."` is not a comment. Line ends are kept, so offsets
/// still give line numbers.
fn code_only(text: &str) -> String {
    let b: Vec<char> = text.chars().collect();
    let (mut out, mut i) = (String::with_capacity(text.len()), 0);
    while i < b.len() {
        let next = b.get(i + 1).copied();
        if b[i] == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if b[i] == '/' && next == Some('*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == '/' && b.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if b[i] == '*' && b.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if b[i] == '\n' {
                        out.push('\n');
                    }
                    i += 1;
                }
            }
        } else if b[i] == '"' {
            // a string (escapes skipped), copied whole
            out.push('"');
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    out.push(b[i]);
                    i += 1;
                }
                out.push(b[i]);
                i += 1;
            }
            out.push('"');
            i += 1;
        } else if b[i] == '\'' && (b.get(i + 2) == Some(&'\'') || next == Some('\\')) {
            // a char literal ('"', '\'', '\n'), copied whole; a lifetime is not one
            let end = (i + 1..b.len())
                .find(|&j| j > i + 1 && b[j] == '\'' && b[j - 1] != '\\')
                .unwrap_or(i + 2);
            out.extend(&b[i..=end.min(b.len() - 1)]);
            i = end + 1;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    out
}

/// The top-level modules named right after one `crate::`: `a::b` gives `a`, `{a::x, b}` gives `a`
/// and `b`, a group over several lines included.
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
    // a group rustfmt wraps over lines names every module in it (the test once read one line)
    assert_eq!(
        used_modules("{\n    agent::Agent,\n    report::tables,\n};"),
        ["agent", "report"]
    );
}

#[test]
fn comments_are_not_code_and_strings_stay() {
    let text = "use crate::env; // crate::report\n/* crate::train\n */ let u = \"http://x\"; let c = '\"'; // crate::gpu\n";
    let code = code_only(text);
    assert_eq!(code.lines().count(), text.lines().count());
    assert!(
        code.contains("crate::env") && code.contains("\"http://x\"") && code.contains("'\"'"),
        "{code}"
    );
    assert!(
        !code.contains("report") && !code.contains("train") && !code.contains("gpu"),
        "{code}"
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
        let code = code_only(&std::fs::read_to_string(f).unwrap());
        for (at, _) in code.match_indices("crate::") {
            let line = code[..at].matches('\n').count() + 1;
            for to in used_modules(&code[at + "crate::".len()..]) {
                // a name in no layer (a module missing from LAYERS, a macro missing from MACROS)
                // is an error, not a path to skip
                let Some(there) = layer_of(&to) else {
                    bad.push(format!(
                        "{}:{line}: `crate::{to}` is in no layer: add it to LAYERS",
                        f.display()
                    ));
                    continue;
                };
                checked += 1;
                if there > here {
                    bad.push(format!("{}:{line}: `{from}` uses `{to}` above it", f.display()));
                }
            }
        }
    }
    assert!(checked > 100, "only {checked} crate:: paths found");
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
