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
//! A grid of branches names, instead of `configs`, the grid of its trunks (one run per seed); each
//! of its runs continues its seed's trunk from the trunk's checkpoint (`deer train --branch`) with
//! the grid's `set` and one arm's settings:
//!
//! ```toml
//! name = "halfcheetah-td3-mechanism"
//! trunk = "halfcheetah-td3-trunks.toml"            # a grid file, relative to this one
//! set = { total_steps = 180000, "env.changes" = [{ at_step = 150000, damping_scale = 2.0 }] }
//! arms = ["m+uniform", "m+deer+a0.4+b0.4",         # setting names (`setting_sets`)
//!         { selection = "../../docs/results/idp-td3-grid/selection-per.txt", prefix = "m" }]
//! ```
//!
//! An arm `{ selection = FILE }` is the setting a committed selection file chose (its first line's
//! third field), read when the grid is loaded, with `prefix` and `sampler` replacing its first two
//! parts where given; inside a git work tree the file must be committed as it is, so a held-out run
//! never follows an uncommitted choice.
//!
//! Each run's config is its base file (or its trunk's config) with `set`, the axis values or the
//! arm's settings and `seed` applied (the same rules as `--set`), validated as `deer train` would;
//! a bad value is an error naming the grid, the run and the field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::config::Config;
use crate::replay::SamplerKind;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    name: String,
    #[serde(default)]
    configs: Vec<PathBuf>,
    trunk: Option<PathBuf>,
    #[serde(default)]
    set: BTreeMap<String, toml::Value>,
    #[serde(default)]
    axes: BTreeMap<String, Vec<toml::Value>>,
    #[serde(default)]
    arms: Vec<toml::Value>,
}

/// One run of a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    /// Stable name, also the run directory's: `<config>__<axis values>__s<seed>`, or in a grid of
    /// branches `<arm or axis values>__s<seed>`.
    pub id: String,
    pub config: Config,
    /// In a grid of branches: the trunk this run continues.
    pub branch: Option<Branch>,
}

/// Where a branch run starts: its trunk's index in the grid's trunk grid, and the `key=value`
/// settings applied to the trunk's config (the grid's `set`, then the arm's).
#[derive(Clone, Debug, PartialEq)]
pub struct Branch {
    pub trunk: usize,
    pub set: Vec<String>,
}

#[derive(Clone, Debug)]
pub struct Grid {
    pub name: String,
    pub path: PathBuf,
    pub runs: Vec<RunSpec>,
    /// A grid of branches: the grid of its trunks (one run per seed).
    pub trunk: Option<Box<Grid>>,
}

/// One variant of a grid's runs: its labels in the run name and its `key=value` settings.
type Variant = (Vec<String>, Vec<String>);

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

/// The tokens of a setting name after its sampler, with what each sets: these, then each sampler
/// table's (`Section::TOKEN`, from its file).
const FIXED_TOKENS: &str = "aALPHA (replay.per.alpha), bBETA (beta fixed at BETA), banneal (beta 0.4 -> 1), \
     mean (batch-mean normalisation), sf (replay.deer.scale = median-td), first (replay.deer.detector.arm = first), \
     oracle (replay.deer.oracle = true)";

/// Every token with what it sets (errors and help).
pub fn setting_tokens() -> String {
    let sections = crate::replay::sampler::SECTIONS.iter().filter_map(|s| {
        let (letter, key) = s.token?;
        Some(format!(
            ", {letter}{} (replay.{}.{key})",
            key.to_uppercase(),
            s.name
        ))
    });
    format!(
        "{FIXED_TOKENS}{}; a deer-share setting replays the run of the same name with the sampler deer, \
         of the same seed",
        sections.collect::<String>()
    )
}

/// The settings a setting name stands for, PREFIX+SAMPLER[+TOKEN...] (`setting_tokens`; the names
/// of the study's runs and selection files; PREFIX only labels), as `key=value` overrides. A token
/// for a setting its sampler does not read (`m+uniform+sf`), or two tokens for one setting
/// (`m+per+a0.4+a0.6`, `+b0.4+banneal`), is refused: such a name would stand for a run it does not
/// describe.
pub fn setting_sets(name: &str) -> Result<Vec<String>> {
    let parts: Vec<&str> = name.split('+').collect();
    if parts.len() < 2 || parts.iter().any(|p| p.is_empty()) {
        bail!("setting {name:?}: expected PREFIX+SAMPLER[+TOKEN...], e.g. m+per+a0.4+b0.4");
    }
    let Some(kind) = SamplerKind::of_name(parts[1]) else {
        bail!(
            "setting {name:?}: unknown sampler {:?} (one of {})",
            parts[1],
            SamplerKind::choices()
        );
    };
    let mut out = vec![format!("replay.sampler={}", parts[1])];
    let mut set_by: BTreeMap<String, &str> = BTreeMap::new();
    for t in &parts[2..] {
        let Some((section, sets)) = token_sets(t) else {
            bail!(
                "setting {name:?}: unknown token {t:?}; the tokens are {}",
                setting_tokens()
            );
        };
        if !kind.reads().contains(&section) {
            bail!(
                "setting {name:?}: token {t:?} sets replay.{section}.*, which the {} sampler does not read",
                kind.name()
            );
        }
        for kv in sets {
            let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).to_string();
            if let Some(first) = set_by.insert(key.clone(), t) {
                bail!("setting {name:?}: tokens {first:?} and {t:?} both set {key}");
            }
            out.push(kv);
        }
    }
    if kind == SamplerKind::DeerShare {
        out.push(format!("replay.share.from={}__s{{seed}}", share_pair(&parts)));
    }
    Ok(out)
}

/// A token's `[replay]` section and its `key=value` settings (None: not a token).
fn token_sets(t: &str) -> Option<(&'static str, Vec<String>)> {
    let num = |p: char| t.strip_prefix(p).filter(|v| v.parse::<f64>().is_ok());
    let fixed = |kvs: &[&str]| kvs.iter().map(|s| s.to_string()).collect();
    Some(match t {
        "banneal" => (
            "per",
            fixed(&["replay.per.beta_start=0.4", "replay.per.beta_end=1.0"]),
        ),
        "mean" => ("per", fixed(&["replay.per.is_normalisation=mean"])),
        "sf" => ("deer", fixed(&["replay.deer.scale=median-td"])),
        "first" => ("deer", fixed(&["replay.deer.detector.arm=first"])),
        "oracle" => ("deer", fixed(&["replay.deer.oracle=true"])),
        _ => {
            if let Some((s, key, v)) = section_token(t) {
                (s, vec![format!("replay.{s}.{key}={v}")])
            } else if let Some(v) = num('a') {
                ("per", vec![format!("replay.per.alpha={v}")])
            } else if let Some(v) = num('b') {
                (
                    "per",
                    vec![
                        format!("replay.per.beta_start={v}"),
                        format!("replay.per.beta_end={v}"),
                    ],
                )
            } else {
                return None;
            }
        }
    })
}

/// A sampler table's token (`Section::TOKEN`, e.g. `g16`): its table, key and value.
fn section_token(t: &str) -> Option<(&'static str, &'static str, &str)> {
    crate::replay::sampler::SECTIONS.iter().find_map(|s| {
        let (letter, key) = s.token?;
        let v = t.strip_prefix(letter).filter(|v| v.parse::<f64>().is_ok())?;
        Some((s.name, key, v))
    })
}

/// The DEER run a timing control's setting replays: its name with the sampler `deer`
/// (`s4+deer-share+a0.4+b0.4` replays `s4+deer+a0.4+b0.4` of the same seed).
fn share_pair(parts: &[&str]) -> String {
    let mut p = parts.to_vec();
    p[1] = SamplerKind::Deer.name();
    p.join("+")
}

/// A selection file's chosen setting: the third field of its first line (`MEAN SEEDS NAME`, best
/// first), from a file committed as it is when it lies in a git work tree.
pub fn chosen(path: &Path) -> Result<String> {
    committed(path)?;
    let text = crate::csvio::read_text(path, "selection file")?;
    let first = text.lines().next().unwrap_or("");
    match first.split_whitespace().nth(2) {
        Some(name) => Ok(name.to_string()),
        None => bail!(
            "selection file {}: its first line {first:?} is not `MEAN SEEDS NAME`",
            path.display()
        ),
    }
}

/// Inside a git work tree, `path` must be tracked and unchanged from HEAD; outside one (or without
/// git) nothing is checked.
fn committed(path: &Path) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .with_context(|| format!("selection file {}", path.display()))?;
    let git = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !git(&["rev-parse".as_ref(), "--is-inside-work-tree".as_ref()]) {
        return Ok(());
    }
    let tracked = git(&[
        "ls-files".as_ref(),
        "--error-unmatch".as_ref(),
        "--".as_ref(),
        name,
    ]);
    if !tracked
        || !git(&[
            "diff".as_ref(),
            "--quiet".as_ref(),
            "HEAD".as_ref(),
            "--".as_ref(),
            name,
        ])
    {
        bail!(
            "selection file {} is not committed as it is: commit the selection before the runs that \
             follow it",
            path.display()
        );
    }
    Ok(())
}

/// One entry of `arms`: a setting name, or `{ selection = FILE, prefix = P, sampler = S }` (the
/// file's chosen name, relative to the grid's folder, with its prefix and its sampler replaced by P
/// and S where given: `sampler = "per"` runs PER at the setting chosen for DEER).
fn arm(grid: &Path, v: &toml::Value) -> Result<Variant> {
    let name = match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Table(t) => {
            let bad = || {
                format!(
                    "grid {}: arm {v}: expected a setting name or {{ selection = \"FILE\", prefix = \"P\" }}",
                    grid.display()
                )
            };
            if t.keys()
                .any(|k| !["selection", "prefix", "sampler"].contains(&k.as_str()))
            {
                bail!(bad());
            }
            let field = |k: &str| t.get(k).map(|v| v.as_str().with_context(bad)).transpose();
            let file = field("selection")?.with_context(bad)?;
            let base = grid.parent().unwrap_or(Path::new("."));
            let name = chosen(&base.join(file)).with_context(|| format!("grid {}", grid.display()))?;
            let mut parts: Vec<&str> = name.split('+').collect();
            for (i, k) in [(0, "prefix"), (1, "sampler")] {
                if let (Some(v), true) = (field(k)?, parts.len() > i) {
                    parts[i] = v;
                }
            }
            parts.join("+")
        }
        _ => bail!(
            "grid {}: arm {v}: expected a setting name (e.g. \"m+per+a0.4+b0.4\") or a selection table",
            grid.display()
        ),
    };
    let sets = setting_sets(&name).with_context(|| format!("grid {}", grid.display()))?;
    Ok((vec![name], sets))
}

/// `set`'s values as `key=value` overrides, a nested table's keys dotted (`[set.env]` holds
/// `env.KEY`), so that a table never replaces a whole section of the base config.
fn flatten(prefix: &str, t: &BTreeMap<String, toml::Value>, out: &mut Vec<String>) {
    for (k, v) in t {
        match v {
            toml::Value::Table(inner) => {
                let inner: BTreeMap<String, toml::Value> = inner.clone().into_iter().collect();
                flatten(&format!("{prefix}{k}."), &inner, out)
            }
            v => out.push(format!("{prefix}{k}={v}")),
        }
    }
}

/// Every combination of the axes' values, in key order (BTreeMap: sorted keys).
fn axis_variants(axes: &BTreeMap<String, Vec<toml::Value>>) -> Vec<Variant> {
    let mut combos: Vec<Variant> = vec![(Vec::new(), Vec::new())];
    for (k, vals) in axes {
        combos = combos
            .into_iter()
            .flat_map(|(labels, sets)| {
                vals.iter().map(move |v| {
                    let (mut l, mut s) = (labels.clone(), sets.clone());
                    l.push(label(k, v));
                    s.push(format!("{k}={v}"));
                    (l, s)
                })
            })
            .collect();
    }
    combos
}

impl Grid {
    /// Read a grid and expand it over `seeds`.
    pub fn load(path: &Path, seeds: &[u64]) -> Result<Grid> {
        Grid::load_in(path, seeds, &mut Vec::new())
    }

    /// `load`, with the chain of grids whose trunk this one is (a grid that is its own trunk, or a
    /// cycle of trunks, is refused by name).
    fn load_in(path: &Path, seeds: &[u64], chain: &mut Vec<PathBuf>) -> Result<Grid> {
        let me = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        if let Some(i) = chain.iter().position(|p| *p == me) {
            let cycle: Vec<String> = chain[i..]
                .iter()
                .chain([&me])
                .map(|p| p.display().to_string())
                .collect();
            bail!(
                "grid {}: its trunk grids form a cycle ({})",
                path.display(),
                cycle.join(" -> ")
            );
        }
        chain.push(me);
        let text = crate::csvio::read_text(path, "grid")?;
        let g: GridFile = toml::from_str(&text).with_context(|| format!("grid {}", path.display()))?;
        check(path, &g, seeds)?;
        let mut fixed = Vec::new();
        flatten("", &g.set, &mut fixed);
        let variants = match g.arms.is_empty() {
            true => axis_variants(&g.axes),
            false => g.arms.iter().map(|a| arm(path, a)).collect::<Result<_>>()?,
        };
        let base_dir = path.parent().unwrap_or(Path::new("."));
        let (runs, trunk) = match &g.trunk {
            Some(t) => {
                let trunk = Grid::load_in(&base_dir.join(t), seeds, chain)
                    .with_context(|| format!("grid {}: its trunk grid", path.display()))?;
                (
                    branch_runs(path, &trunk, seeds, &fixed, &variants)?,
                    Some(Box::new(trunk)),
                )
            }
            None => (plain_runs(path, &g.configs, seeds, &fixed, &variants)?, None),
        };
        let mut seen = std::collections::HashSet::new();
        if let Some(r) = runs.iter().find(|r| !seen.insert(r.id.as_str())) {
            bail!(
                "grid {}: two runs are both named {} (two configs with one file name?)",
                path.display(),
                r.id
            );
        }
        for r in &runs {
            run_name_ok(path, &r.id)?;
        }
        one_run_per_experiment(path, &runs)?;
        Ok(Grid {
            name: g.name,
            path: path.to_path_buf(),
            runs,
            trunk,
        })
    }
}

/// The longest run name (a file name is at most 255 bytes, and a run's log adds `.log`).
pub const MAX_RUN_NAME: usize = 200;

/// A run's name is a folder under the sweep's (and a line of runs.tsv and the Slurm list): it must
/// be one plain file name, whatever made it (a config's file name, axis values, an arm, a prefix, a
/// selection file's choice): no path separator, no control character (a newline would break the
/// lists), not starting with '.' (so never `.` or `..`), at most `MAX_RUN_NAME` bytes.
fn run_name_ok(path: &Path, id: &str) -> Result<()> {
    let bad = id.chars().find(|c| c.is_control() || *c == '/' || *c == '\\');
    if id.is_empty() || id.starts_with('.') || bad.is_some() || id.len() > MAX_RUN_NAME {
        bail!(
            "grid {}: run name {id:?} is not a plain folder name (no '/', '\\' or control characters, not \
             starting with '.', at most {MAX_RUN_NAME} bytes): it comes from the grid's arms, prefixes, \
             selection files, axis values or config names",
            path.display()
        );
    }
    Ok(())
}

/// Two runs of a grid that are one experiment (the same seed and result settings under two names,
/// e.g. `m+per+a0.4` and `m+per+a0.40`) would be one group twice: refused, naming both.
fn one_run_per_experiment(path: &Path, runs: &[RunSpec]) -> Result<()> {
    let mut seen: std::collections::HashMap<String, &str> = std::collections::HashMap::new();
    for r in runs {
        let key = serde_json::to_string(&(
            r.config.seed,
            r.branch.as_ref().map(|b| b.trunk),
            r.config.result_settings(),
        ))?;
        if let Some(other) = seen.insert(key, &r.id) {
            bail!(
                "grid {}: runs {other} and {} are one experiment (the same seed and settings under two names)",
                path.display(),
                r.id
            );
        }
    }
    Ok(())
}

/// A grid file's fields, checked before anything is expanded.
fn check(path: &Path, g: &GridFile, seeds: &[u64]) -> Result<()> {
    let plain = |c: char| c.is_ascii_alphanumeric() || "._-".contains(c);
    if g.name.is_empty() || !g.name.chars().all(plain) || g.name.starts_with('.') {
        bail!(
            "grid {}: name = {:?} must be a plain folder name: letters, digits, '.', '_' and '-', \
             not starting with '.' (it names the sweep's folder and its Slurm job)",
            path.display(),
            g.name
        );
    }
    match (g.configs.is_empty(), g.trunk.is_some()) {
        (true, false) => bail!(
            "grid {}: configs is empty (list at least one base config, or name a trunk grid with trunk = \"FILE\")",
            path.display()
        ),
        (false, true) => bail!(
            "grid {}: configs and trunk are both given: a grid of branches takes its configs from its trunks",
            path.display()
        ),
        _ => {}
    }
    if seeds.is_empty() {
        bail!("--seeds: give at least one seed (e.g. --seeds 0,1,2)");
    }
    if !g.arms.is_empty() && !g.axes.is_empty() {
        bail!("grid {}: give axes or arms, not both", path.display());
    }
    for (k, vals) in &g.axes {
        if vals.is_empty() {
            bail!("grid {}: axis {k:?} has no values", path.display());
        }
    }
    if g.axes.contains_key("seed") || g.set.contains_key("seed") {
        bail!(
            "grid {}: seeds come from --seeds, not from an axis or set",
            path.display()
        );
    }
    Ok(())
}

/// The runs of a plain grid: each base config with each variant, for each seed.
fn plain_runs(
    path: &Path,
    configs: &[PathBuf],
    seeds: &[u64],
    fixed: &[String],
    variants: &[Variant],
) -> Result<Vec<RunSpec>> {
    let base_dir = path.parent().unwrap_or(Path::new("."));
    let mut runs = Vec::new();
    for cfg_path in configs {
        let full = base_dir.join(cfg_path);
        let text = crate::csvio::read_text(&full, &format!("grid {}: config", path.display()))?;
        let stem = full
            .file_stem()
            .and_then(|s| s.to_str())
            .with_context(|| format!("grid {}: config path {}", path.display(), full.display()))?
            .to_string();
        for (labels, vsets) in variants {
            for &seed in seeds {
                let mut sets = [fixed, vsets].concat();
                sets.push(format!("seed={seed}"));
                let mut parts = vec![stem.clone()];
                parts.extend(labels.iter().cloned());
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
                runs.push(RunSpec {
                    id,
                    config,
                    branch: None,
                });
            }
        }
    }
    Ok(runs)
}

/// The runs of a grid of branches: for each seed, each variant on that seed's trunk.
fn branch_runs(
    path: &Path,
    trunk: &Grid,
    seeds: &[u64],
    fixed: &[String],
    variants: &[Variant],
) -> Result<Vec<RunSpec>> {
    if trunk.trunk.is_some() {
        bail!(
            "grid {}: its trunk grid {} is itself a grid of branches",
            path.display(),
            trunk.path.display()
        );
    }
    let mut runs = Vec::new();
    for &seed in seeds {
        let of_seed: Vec<usize> = (0..trunk.runs.len())
            .filter(|&i| trunk.runs[i].config.seed == seed)
            .collect();
        let [t] = of_seed[..] else {
            bail!(
                "grid {}: its trunk grid {} has {} runs of seed {seed}; a trunk grid has one run per seed \
                 (one config, no axes or arms)",
                path.display(),
                trunk.path.display(),
                of_seed.len()
            );
        };
        let text = trunk.runs[t].config.to_toml();
        for (labels, vsets) in variants {
            let set = [fixed, vsets].concat();
            let mut parts = labels.clone();
            parts.push(format!("s{seed}"));
            let id = parts.join("__");
            let config = Config::parse(&text, &set).with_context(|| {
                format!(
                    "grid {}: run {id} (trunk {} with {})",
                    path.display(),
                    trunk.runs[t].id,
                    set.join(" ")
                )
            })?;
            runs.push(RunSpec {
                id,
                config,
                branch: Some(Branch { trunk: t, set }),
            });
        }
    }
    Ok(runs)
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
