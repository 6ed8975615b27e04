//! An experiment grid: base configs crossed with axes of config values and with seeds, expanded
//! into runs with stable names (so a sweep can find, skip and resume them).
//!
//! ```toml
//! name = "main"                                    # the sweep's folder under --out
//! configs = ["hopper.toml", "ant.toml"]            # relative to this file; one base per task
//! [axes]                                           # every combination of these values
//! "agent.algo" = ["sac", "td3"]
//! "replay.sampler" = ["uniform", "per", "cer", "la3p", "deer"]
//! ```
//!
//! Each run's config is its base file with the axis values and `seed` set (the same rules as `--set`),
//! validated as `deer train` would; a bad value is an error naming the grid, the run and the field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::config::Config;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    name: String,
    configs: Vec<PathBuf>,
    #[serde(default)]
    axes: BTreeMap<String, Vec<toml::Value>>,
}

/// One run of a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    /// Stable name, also the run directory's: `<config>__<axis values>__s<seed>`.
    pub id: String,
    pub config: Config,
}

#[derive(Clone, Debug)]
pub struct Grid {
    pub name: String,
    pub path: PathBuf,
    pub runs: Vec<RunSpec>,
}

/// How an axis value appears in a run name: strings as they are, others as `key=value` with the
/// key's last segment (`window=250`).
fn label(key: &str, v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => {
            let short = key.rsplit('.').next().unwrap_or(key);
            format!("{short}={other}")
        }
    }
}

impl Grid {
    /// Read a grid and expand it over `seeds`.
    pub fn load(path: &Path, seeds: &[u64]) -> Result<Grid> {
        let text = crate::csvio::read_text(path, "grid")?;
        let g: GridFile = toml::from_str(&text).with_context(|| format!("grid {}", path.display()))?;
        let plain = |c: char| c.is_ascii_alphanumeric() || "._-".contains(c);
        if g.name.is_empty() || !g.name.chars().all(plain) || g.name.starts_with('.') {
            bail!(
                "grid {}: name = {:?} must be a plain folder name: letters, digits, '.', '_' and '-', \
                 not starting with '.' (it names the sweep's folder and its Slurm job)",
                path.display(),
                g.name
            );
        }
        if g.configs.is_empty() {
            bail!(
                "grid {}: configs is empty (list at least one base config)",
                path.display()
            );
        }
        if seeds.is_empty() {
            bail!("--seeds: give at least one seed (e.g. --seeds 0,1,2)");
        }
        for (k, vals) in &g.axes {
            if vals.is_empty() {
                bail!("grid {}: axis {k:?} has no values", path.display());
            }
            if k == "seed" {
                bail!(
                    "grid {}: seeds come from --seeds, not from an axis",
                    path.display()
                );
            }
        }
        let base_dir = path.parent().unwrap_or(Path::new("."));
        // every combination of axis values, in file order (BTreeMap: sorted keys)
        let mut combos: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
        for (k, vals) in &g.axes {
            combos = combos
                .into_iter()
                .flat_map(|c| {
                    vals.iter().map(move |v| {
                        let mut c = c.clone();
                        c.push((k.clone(), v.clone()));
                        c
                    })
                })
                .collect();
        }
        let mut runs = Vec::new();
        for cfg_path in &g.configs {
            let full = base_dir.join(cfg_path);
            let text = crate::csvio::read_text(&full, &format!("grid {}: config", path.display()))?;
            let stem = full
                .file_stem()
                .and_then(|s| s.to_str())
                .with_context(|| format!("grid {}: config path {}", path.display(), full.display()))?
                .to_string();
            for combo in &combos {
                for &seed in seeds {
                    let mut sets: Vec<String> = combo.iter().map(|(k, v)| format!("{k}={v}")).collect();
                    sets.push(format!("seed={seed}"));
                    let mut parts = vec![stem.clone()];
                    parts.extend(combo.iter().map(|(k, v)| label(k, v)));
                    parts.push(format!("s{seed}"));
                    let id = parts.join("__");
                    let config = Config::parse(&text, &sets).with_context(|| {
                        format!(
                            "grid {}: run {id} ({} with {})",
                            path.display(),
                            full.display(),
                            sets.join(" ")
                        )
                    })?;
                    runs.push(RunSpec { id, config });
                }
            }
        }
        let mut seen = std::collections::HashSet::new();
        for r in &runs {
            if !seen.insert(r.id.as_str()) {
                bail!(
                    "grid {}: two runs are both named {} (two configs with one file name?)",
                    path.display(),
                    r.id
                );
            }
        }
        Ok(Grid {
            name: g.name,
            path: path.to_path_buf(),
            runs,
        })
    }
}

/// `--seeds 0,1,2` (or a range `0-4`).
/// The most seeds one `--seeds` may name (a grid of that many runs per cell is already far beyond
/// what any machine here runs).
pub const MAX_SEEDS: u64 = 10_000;

pub fn parse_seeds(s: &str) -> Result<Vec<u64>> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let bad = || format!("--seeds {s:?}: {part:?} is not a seed or a range like 0-4");
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u64, u64) = (a.parse().with_context(bad)?, b.parse().with_context(bad)?);
                if a > b {
                    bail!(bad());
                }
                if b - a >= MAX_SEEDS || out.len() as u64 + (b - a + 1) > MAX_SEEDS {
                    bail!("--seeds {s:?}: more than {MAX_SEEDS} seeds");
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().with_context(bad)?),
        }
        if out.len() as u64 > MAX_SEEDS {
            bail!("--seeds {s:?}: more than {MAX_SEEDS} seeds");
        }
    }
    if out.is_empty() {
        bail!("--seeds {s:?}: no seeds");
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(d) = out.iter().find(|&&x| !seen.insert(x)) {
        bail!("--seeds {s:?}: seed {d} appears more than once");
    }
    Ok(out)
}
