//! `deer report RUN_DIRS... --out DIR`: the paper's figures and tables from run directories.
//!
//! Runs are read strictly: a run whose config.toml or episodes.csv is missing, unparsable or
//! truncated, or that has not finished (no summary.json, or an interrupted one), is left out and
//! named in `skipped.txt` and in report.md, so no table mixes in partial data. Runs are grouped by
//! every setting that can change their results (`Config::result_settings`: the whole config but
//! the seed and the keys that cannot): task, algorithm, sampler (with DEER's window when it is not
//! the default), budget and physics schedule, and a variant naming every other setting that differs
//! from the runs beside it; seeds are aggregated (mean and sample standard deviation).

pub mod adaptation;
pub mod family;
pub mod figures;
pub mod select;
pub mod share;
pub mod stats;
pub mod table4;
pub mod tables;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::config::Config;
use crate::csvio::read_rows;
use crate::run_dir;
use crate::train::rows::{DetectorRow, EpisodeRow, MetricsRow};
use crate::train::summary::Summary;

/// One finished run, read back.
#[derive(Clone, Debug)]
pub struct RunData {
    pub dir: PathBuf,
    pub config: Config,
    pub seed: u64,
    /// (global step at the episode's end, return), in file order.
    pub episodes: Vec<(u64, f64)>,
    /// Each episode's length in its copy's steps (as `episodes`).
    pub lengths: Vec<u64>,
    pub summary: Summary,
    /// DEER runs: (global step, score) of every detector score.
    pub scores: Vec<(u64, f64)>,
    /// DEER runs: the change points declared (global steps).
    pub declared: Vec<u64>,
    /// DEER runs: the priority logs, (step, file).
    pub priority_logs: Vec<(u64, PathBuf)>,
    /// PER and DEER runs: the importance weights of each metrics row that has them (none for a run
    /// written before deer logged them).
    pub is_weights: Vec<IsPoint>,
    /// The builds that ran its segments, in order, each once (none for a run from before
    /// provenance was recorded).
    pub builds: Vec<crate::provenance::Build>,
    /// The processors that ran its segments, each once (none where provenance records none).
    pub cpus: Vec<crate::provenance::Cpu>,
    /// DEER and the timing control under changes: each batch's post-change share (`share.csv`).
    pub share: Vec<crate::replay::ShareRow>,
}

/// One metrics row's importance-weight figures (`train::is_weights`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IsPoint {
    pub step: u64,
    pub ess: f64,
    pub new_draws: f64,
    pub new_weight: f64,
}

/// A PER or DEER run's importance weights from its metrics.csv (nothing for other samplers, or a
/// metrics.csv in an older layout without their columns: rows are read by column name; a run
/// without a metrics.csv still counts in the tables that need only its episodes).
fn read_is_weights(dir: &Path, c: &Config) -> Result<Vec<IsPoint>> {
    let path = dir.join(run_dir::METRICS);
    if !c.replay.sampler.is_weighted() || !path.exists() {
        return Ok(Vec::new());
    }
    Ok(read_rows::<MetricsRow>(&path)?
        .into_iter()
        .filter_map(|r| {
            Some(IsPoint {
                step: r.global_step,
                ess: r.is_ess?,
                new_draws: r.is_new_draws?,
                new_weight: r.is_new_weight?,
            })
        })
        .collect())
}

/// What groups runs: everything but the seed.
#[derive(Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct GroupKey {
    pub task: String,
    pub algo: String,
    pub sampler: String,
    /// DEER samplers: the detector's window m.
    pub window: Option<usize>,
    pub total_steps: u64,
    /// The physics changes, as text (`at_step:friction:damping;...`).
    pub schedule: String,
    /// The settings where the run differs from the runs beside it (`key=value;...`, against the most
    /// common value of each), so that runs differing in anything that can change their results
    /// (an ablation's knob, a hidden size, a buffer size) are never one group.
    pub variant: String,
    /// The settings its label names (`key=value;...`): the variant's, and each of its sampler's
    /// own settings that takes more than one value among the reported runs, so that each label
    /// says the setting that sets it apart (PER at alpha 0.4 beside PER at 0.6 is not plain `per`).
    pub named: String,
}

impl GroupKey {
    pub fn of(c: &Config, reference: &Reference) -> GroupKey {
        GroupKey {
            task: c.env.task.name().to_string(),
            algo: c.agent.algo.name().to_string(),
            sampler: c.replay.sampler.name().to_string(),
            window: c
                .replay
                .sampler
                .is_deer()
                .then_some(c.replay.deer.detector.window),
            total_steps: c.total_steps,
            schedule: c
                .env
                .changes
                .iter()
                .map(|ch| format!("{}:{}:{}", ch.at_step, ch.friction_scale, ch.damping_scale))
                .collect::<Vec<_>>()
                .join(";"),
            variant: variant(c, reference),
            named: named(c, reference),
        }
    }

    /// The sampler (its properties: family, colour, rank).
    pub fn kind(&self) -> crate::replay::SamplerKind {
        crate::replay::SamplerKind::of_name(&self.sampler).expect("a group's sampler is a sampler's name")
    }

    /// The column or legend name: the sampler, with `m=<window>` when the report holds DEER runs at
    /// several windows.
    pub fn label(&self, show_window: bool) -> String {
        let base = match self.window {
            Some(m) if show_window => format!("{} m={m}", self.sampler),
            _ => self.sampler.clone(),
        };
        match self.named.as_str() {
            "" => base,
            v => format!("{base} [{v}]"),
        }
    }

    /// The same key without the sampler (a row of Table 1, a panel of a figure).
    pub(crate) fn setting(&self) -> GroupKey {
        GroupKey {
            sampler: String::new(),
            window: None,
            variant: String::new(),
            named: String::new(),
            ..self.clone()
        }
    }

    /// The steps where the physics changes (for the vertical lines).
    pub(crate) fn change_steps(&self) -> Vec<u64> {
        self.schedule
            .split(';')
            .filter_map(|c| c.split(':').next()?.parse().ok())
            .collect()
    }
}

/// The settings a group's other fields name (task, algorithm, sampler, DEER's window, budget,
/// schedule): left out of the variant.
const NAMED_BY_THE_KEY: [&str; 6] = [
    "env.task",
    "agent.algo",
    "replay.sampler",
    "replay.deer.detector.window",
    "total_steps",
    "env.changes",
];

/// Short names for the settings that ablations vary, in the order a label lists them; any other
/// setting is named by its dotted key, after these.
const SHORT_NAMES: [(&str, &str); 7] = [
    ("replay.per.is_normalisation", "is"),
    ("replay.per.beta_start", "beta_start"),
    ("replay.per.beta_end", "beta_end"),
    ("replay.per.alpha", "alpha"),
    ("replay.deer.snapshot", "snapshot"),
    ("replay.deer.detector.arm", "arm"),
    ("replay.deer.detector.threshold", "mu"),
];

/// A run's settings that can tell it apart from another run of the same key fields, as
/// (label name, rank, value text): every result setting (`Config::result_settings`) but those the
/// key names.
fn knobs(c: &Config) -> Vec<(String, String)> {
    let mut out: Vec<(usize, String, String)> = c
        .result_settings()
        .into_iter()
        .filter(|(k, _)| !NAMED_BY_THE_KEY.contains(&k.as_str()))
        .map(
            |(k, v)| match SHORT_NAMES.iter().position(|(full, _)| *full == k) {
                Some(i) => (i, SHORT_NAMES[i].1.to_string(), text(&v)),
                None => (SHORT_NAMES.len(), k, text(&v)),
            },
        )
        .collect();
    out.sort();
    out.into_iter().map(|(_, k, v)| (k, v)).collect()
}

fn text(x: &serde_json::Value) -> String {
    match x {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Each setting's reference value: the most common one among the reported runs it applies to (ties:
/// the built-in default, else the first in order), so a variant is named against the runs beside
/// it, not against today's defaults (a study made under older defaults keeps its labels).
#[derive(Clone, Debug, Default)]
pub struct Reference {
    /// Each setting's reference value.
    value: BTreeMap<String, String>,
    /// The settings with more than one value among the reported runs.
    varying: std::collections::BTreeSet<String>,
}

pub(crate) fn reference(configs: &[&Config]) -> Reference {
    let defaults = default_knobs();
    let mut counts: BTreeMap<String, BTreeMap<String, usize>> = Default::default();
    for c in configs {
        for (k, v) in knobs(c) {
            *counts.entry(k).or_default().entry(v).or_default() += 1;
        }
    }
    // a sampler's own settings (the `[replay.*]` tables it reads) that differ among the runs
    let varying = counts
        .iter()
        .filter(|(k, v)| v.len() > 1 && sampler_setting(k))
        .map(|(k, _)| k.clone())
        .collect();
    let value = counts
        .into_iter()
        .map(|(k, values)| {
            let best = values.values().copied().max().unwrap_or(0);
            let tied: Vec<&String> = values
                .iter()
                .filter(|(_, n)| **n == best)
                .map(|(v, _)| v)
                .collect();
            let pick = tied
                .iter()
                .find(|v| defaults.get(&k) == Some(**v))
                .unwrap_or(&tied[0]);
            let pick = (*pick).clone();
            (k, pick)
        })
        .collect();
    Reference { value, varying }
}

/// The built-in default of every setting (a DEER config, so that every sampler's settings are in it).
fn default_knobs() -> BTreeMap<String, String> {
    let c = Config::parse(
        "total_steps = 1\n[env]\ntask = \"hopper-v4\"\n[replay]\nsampler = \"deer\"\n",
        &[],
    )
    .expect("the defaults parse");
    knobs(&c).into_iter().collect()
}

/// The settings where a run differs from the reference (`key=value;...`).
fn variant(c: &Config, reference: &Reference) -> String {
    knobs(c)
        .into_iter()
        .filter(|(k, v)| reference.value.get(k) != Some(v))
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(";")
}

/// Whether a knob (its label name) is one of a sampler's own settings (`[replay.per]`,
/// `[replay.deer]`, `[replay.la3p]`).
fn sampler_setting(knob: &str) -> bool {
    SHORT_NAMES
        .iter()
        .any(|(full, short)| *short == knob && full.starts_with("replay."))
        || knob.starts_with("replay.")
}

/// The settings a run's label names: where it differs from the reference, and the sampler's own
/// settings where the reported runs differ among themselves (`key=value;...`).
fn named(c: &Config, reference: &Reference) -> String {
    knobs(c)
        .into_iter()
        .filter(|(k, v)| reference.value.get(k) != Some(v) || reference.varying.contains(k))
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(";")
}

/// Whether DEER runs at more than one window are present (then labels name the window).
pub(crate) fn show_window(groups: &Groups) -> bool {
    groups
        .keys()
        .filter_map(|k| k.window)
        .collect::<std::collections::BTreeSet<_>>()
        .len()
        > 1
}

/// Runs grouped by everything but the seed, each group's runs sorted by seed.
pub type Groups = BTreeMap<GroupKey, Vec<RunData>>;

/// Read one run directory (an error says why it cannot be used).
pub(crate) fn load_run(dir: &Path) -> Result<RunData> {
    // the provenance first: it holds the layout's version, so a run a newer deer wrote is refused
    // as that ("written by a newer deer"), not by the first of its files this deer misreads
    let segments = crate::provenance::read(dir)?;
    let cfg_path = dir.join(run_dir::CONFIG);
    let text = crate::csvio::read_text(&cfg_path, "run config")?;
    let config = Config::parse(&text, &[]).with_context(|| format!("{}", cfg_path.display()))?;
    let summary = Summary::read(dir)?;
    check_record(dir, &config, &summary)?;
    if !summary.finished() || summary.env_steps < config.total_steps {
        bail!(
            "{}: the run stopped at step {} of {} (interrupted; resume it first)",
            dir.join(run_dir::SUMMARY).display(),
            summary.env_steps,
            config.total_steps
        );
    }
    let ep_path = dir.join(run_dir::EPISODES);
    let mut episodes: Vec<(u64, f64)> = Vec::new();
    let mut lengths = Vec::new();
    for r in read_rows::<EpisodeRow>(&ep_path)? {
        episodes.push((r.global_step, r.ret));
        lengths.push(r.length);
    }
    if episodes.is_empty() {
        bail!("{}: no episodes", ep_path.display());
    }
    if let Some(i) = episodes.iter().position(|e| !e.1.is_finite()) {
        bail!(
            "{}: line {}: the return {} is not finite",
            ep_path.display(),
            i + 2,
            episodes[i].1
        );
    }
    if episodes.len() as u64 != summary.episodes {
        bail!(
            "{}: {} episodes, but summary.json counts {} (the file was cut short or extended)",
            ep_path.display(),
            episodes.len(),
            summary.episodes
        );
    }
    if episodes.last().is_some_and(|e| e.0 > summary.env_steps) {
        bail!(
            "{}: an episode ends at step {}, after the run's last step {}",
            ep_path.display(),
            episodes.last().unwrap().0,
            summary.env_steps
        );
    }
    let (mut scores, mut declared, mut priority_logs) = (Vec::new(), Vec::new(), Vec::new());
    if config.replay.sampler.is_deer() {
        let p = dir.join(run_dir::DETECTOR);
        for r in read_rows::<DetectorRow>(&p)? {
            scores.push((r.global_step, r.score));
            declared.extend(r.change_step);
        }
        if let Ok(rd) = std::fs::read_dir(dir.join(run_dir::PRIORITIES)) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if let Some(step) = run_dir::priority_log_step(&name) {
                    priority_logs.push((step, e.path()));
                }
            }
            priority_logs.sort();
        }
    }
    let is_weights = read_is_weights(dir, &config)?;
    let mut builds: Vec<crate::provenance::Build> = Vec::new();
    let mut cpus: Vec<crate::provenance::Cpu> = Vec::new();
    for seg in segments {
        if !builds.contains(&seg.build) {
            builds.push(seg.build);
        }
        if let Some(c) = seg.cpu.filter(|c| !cpus.contains(c)) {
            cpus.push(c);
        }
    }
    Ok(RunData {
        share: share::read(dir)?,
        dir: dir.to_path_buf(),
        is_weights,
        builds,
        cpus,
        seed: config.seed,
        config,
        episodes,
        lengths,
        summary,
        scores,
        declared,
        priority_logs,
    })
}

/// A run's config.toml must describe what the run's summary records it finished under (its seed
/// and result settings; summaries from before those were kept record its task, algorithm and
/// sampler): an edited config.toml is refused, not believed.
fn check_record(dir: &Path, config: &Config, summary: &Summary) -> Result<()> {
    let differ = match &summary.settings {
        Some(s) => {
            let mine = config.result_settings();
            // a summary written before an optional setting existed ran under its default
            let mut s = s.clone();
            for (k, v) in crate::config::optional_defaults() {
                if mine.contains_key(&k) {
                    s.entry(k).or_insert(v);
                }
            }
            crate::config::differences(
                (Some(config.seed), &mine),
                (summary.seed, &s),
                &[],
                "summary.json",
            )
        }
        None => [
            ("env.task", config.env.task.name(), summary.task.as_str()),
            ("agent.algo", config.agent.algo.name(), summary.algo.as_str()),
            (
                "replay.sampler",
                config.replay.sampler.name(),
                summary.sampler.as_str(),
            ),
        ]
        .iter()
        .filter(|(_, a, b)| a != b)
        .map(|(k, a, b)| format!("{k} = {a:?} (summary.json: {b:?})"))
        .collect(),
    };
    if !differ.is_empty() {
        bail!(
            "{}: it differs from what the run recorded when it finished ({}): was it edited after the run?",
            dir.join(run_dir::CONFIG).display(),
            differ.join(", ")
        );
    }
    Ok(())
}

/// Every run directory under the given paths (a folder with a config.toml and an episodes.csv or
/// summary.json is a run); every folder is searched, a run's too (`--branch T --out T` puts the
/// branch inside its trunk).
fn find_runs(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(p: &Path, out: &mut Vec<PathBuf>, depth: usize) -> Result<()> {
        let is_run = p.join(run_dir::CONFIG).is_file()
            && (p.join(run_dir::EPISODES).exists() || p.join(run_dir::SUMMARY).exists());
        if is_run {
            out.push(p.to_path_buf());
        }
        if depth > 6 {
            return Ok(());
        }
        let mut entries: Vec<PathBuf> = std::fs::read_dir(p)
            .with_context(|| format!("reading {}", p.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        entries.sort();
        for e in entries {
            walk(&e, out, depth + 1)?;
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in paths {
        if !p.is_dir() {
            bail!("{}: no such directory", p.display());
        }
        walk(p, &mut out, 0)?;
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// Load and group runs; the second list is (run dir, why it was skipped).
pub(crate) fn load_groups(paths: &[PathBuf]) -> Result<(Groups, Vec<(PathBuf, String)>)> {
    let dirs = find_runs(paths)?;
    if dirs.is_empty() {
        bail!(
            "no run directories under {} (a run directory holds config.toml and episodes.csv)",
            paths
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let mut skipped = Vec::new();
    let mut runs = Vec::new();
    for d in dirs {
        match load_run(&d) {
            Ok(r) => runs.push(r),
            Err(e) => skipped.push((d, format!("{e:#}"))),
        }
    }
    let reference = reference(&runs.iter().map(|r| &r.config).collect::<Vec<_>>());
    let mut groups = Groups::new();
    for r in runs {
        let g = groups.entry(GroupKey::of(&r.config, &reference)).or_default();
        if let Some(other) = g.iter().find(|o| o.seed == r.seed) {
            skipped.push((
                r.dir.clone(),
                format!("same experiment and seed as {}", other.dir.display()),
            ));
        } else {
            g.push(r);
        }
    }
    for g in groups.values_mut() {
        g.sort_by_key(|r| r.seed);
    }
    Ok((groups, skipped))
}

/// Mean and sample standard deviation (n - 1; 0 for one value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// The builds a group's runs were made with, each with the runs it made (a run resumed or
/// branched by another build counts under each).
fn group_builds(runs: &[RunData]) -> Vec<(String, usize)> {
    let mut out: BTreeMap<String, usize> = BTreeMap::new();
    for r in runs {
        if r.builds.is_empty() {
            *out.entry("not recorded (a run from before provenance)".into())
                .or_default() += 1;
        }
        for b in &r.builds {
            *out.entry(b.short()).or_default() += 1;
        }
    }
    out.into_iter().collect()
}

/// The labels of the groups whose runs come from more than one build.
fn mixed_builds(groups: &Groups) -> Vec<String> {
    let show = show_window(groups);
    groups
        .iter()
        .filter(|(_, runs)| group_builds(runs).len() > 1)
        .map(|(k, _)| format!("{} / {} / {}", k.task, k.algo, k.label(show)))
        .collect()
}

/// A report folder's files are written in place: a link among them (report.md pointing elsewhere)
/// would be written through, so the report refuses a folder that holds one.
fn refuse_links_in(out: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    for e in entries.flatten() {
        if e.file_type().is_ok_and(|t| t.is_symlink()) {
            bail!(
                "--out {}: {} is a symbolic link; the report writes its files in place and would write \
                 through it (remove it, or report into another folder)",
                out.display(),
                e.path().display()
            );
        }
    }
    Ok(())
}

/// A CSV field always in quotes, its own quotes doubled.
fn quoted(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "\"\""))
}

/// Per group: the CPU kinds its runs ran on (None when no run records one: runs from before
/// provenance kept the CPU, whose reports stay as they were).
fn cpus_table(groups: &Groups) -> Option<tables::Table> {
    if groups.values().flatten().all(|r| r.cpus.is_empty()) {
        return None;
    }
    let show = show_window(groups);
    let mut t = tables::Table {
        header: [
            "task / algo",
            "group",
            "runs",
            "CPU kinds (model (SIMD level): runs)",
        ]
        .map(String::from)
        .to_vec(),
        csv_header: "task,algo,group,cpu,runs".into(),
        ..tables::Table::default()
    };
    for (k, runs) in groups {
        let mut kinds: BTreeMap<String, usize> = BTreeMap::new();
        for r in runs {
            match r.cpus.is_empty() {
                true => *kinds.entry("not recorded".into()).or_default() += 1,
                false => r
                    .cpus
                    .iter()
                    .for_each(|c| *kinds.entry(c.short()).or_default() += 1),
            }
        }
        let cells: Vec<String> = kinds.iter().map(|(name, n)| format!("{name}: {n}")).collect();
        let warn = if kinds.len() > 1 {
            " **mixed CPU kinds**"
        } else {
            ""
        };
        t.rows.push(vec![
            format!("{} / {}", k.task, k.algo),
            k.label(show),
            runs.len().to_string(),
            format!("{}{warn}", cells.join("; ")),
        ]);
    }
    Some(t)
}

/// The seeds (per task and algorithm) whose runs across the groups ran on more than one CPU kind,
/// so a paired difference of that seed compares two kinds of kernels.
fn mixed_cpu_seeds(groups: &Groups) -> Vec<String> {
    let mut by_seed: BTreeMap<(String, String, u64), std::collections::BTreeSet<String>> = BTreeMap::new();
    for (k, runs) in groups {
        for r in runs.iter().filter(|r| !r.cpus.is_empty()) {
            let e = by_seed
                .entry((k.task.clone(), k.algo.clone(), r.seed))
                .or_default();
            e.extend(r.cpus.iter().map(|c| c.simd.clone()));
        }
    }
    by_seed
        .into_iter()
        .filter(|(_, kinds)| kinds.len() > 1)
        .map(|((task, algo, seed), kinds)| {
            let k: Vec<String> = kinds.into_iter().collect();
            format!("{task} / {algo} seed {seed} ({})", k.join(", "))
        })
        .collect()
}

/// Per group: the builds it pooled, and whether it mixes them.
fn builds_table(groups: &Groups) -> tables::Table {
    let show = show_window(groups);
    let mut t = tables::Table {
        header: ["task / algo", "group", "runs", "builds (commit, build id: runs)"]
            .map(String::from)
            .to_vec(),
        csv_header: "task,algo,group,build,runs".into(),
        ..tables::Table::default()
    };
    for (k, runs) in groups {
        let b = group_builds(runs);
        let cells: Vec<String> = b.iter().map(|(name, n)| format!("{name}: {n}")).collect();
        let warn = if b.len() > 1 { " **mixed builds**" } else { "" };
        t.rows.push(vec![
            format!("{} / {}", k.task, k.algo),
            k.label(show),
            runs.len().to_string(),
            format!("{}{warn}", cells.join("; ")),
        ]);
        for (name, n) in &b {
            // these two fields were always quoted; csv_line quotes only where needed
            t.csv.push(format!(
                "{},{},{},{},{n}",
                k.task,
                k.algo,
                quoted(&k.label(show)),
                quoted(name)
            ));
        }
    }
    t
}

/// What `deer report` is asked beyond its runs.
#[derive(Clone, Debug, Default)]
pub struct Options {
    /// The pre-registered family: DEER minus each group of these samplers (every setting of the
    /// report) gets a Holm-adjusted sign-flip p in Table 4.
    pub holm: Vec<crate::replay::SamplerKind>,
    /// Further members of the family, each a Table 4 difference as printed (`A - B`): a pair
    /// `holm` cannot name, such as two DEER groups (oracle DEER minus DEER).
    pub pairs: Vec<String>,
}

/// Write the report: figures, tables, report.md and skipped.txt under `out`.
pub fn report(paths: &[PathBuf], out: &Path, opts: &Options) -> Result<serde_json::Value> {
    let (groups, skipped) = load_groups(paths)?;
    // a family member with no runs would leave the family smaller than registered, silently
    for k in &opts.holm {
        if !groups.keys().any(|g| g.kind() == *k) {
            bail!(
                "--holm {}: no run of the {} sampler among the reported ones (the family would lack its hypotheses)",
                k.name(),
                k.name()
            );
        }
    }
    refuse_links_in(out)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (d, why) in &skipped {
        eprintln!("skipped {}: {why}", d.display());
    }
    let t1 = tables::convergence(&groups);
    let t2 = tables::time_per_step(&groups);
    tables::write(out, "table1_convergence", &t1)?;
    tables::write(out, "table2_time_per_step", &t2)?;
    let t3 = adaptation::table(&groups);
    let t4 = adaptation::paired_table(&groups, &opts.holm, &opts.pairs)?;
    let builds = builds_table(&groups);
    tables::write(out, "table3_adaptation", &t3)?;
    tables::write(out, "table4_paired_differences", &t4)?;
    let drawn = figures::draw_all(&groups, out)?;
    let mut md = String::from("# deer report\n\n");
    md.push_str(&format!(
        "{} runs in {} groups from {}.\n\n",
        groups.values().map(Vec::len).sum::<usize>(),
        groups.len(),
        paths
            .iter()
            .map(|p| format!("`{}`", p.display()))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    md.push_str("## Table 1: average return of the last 100 training episodes (mean +- std over seeds)\n\n");
    md.push_str(&t1.markdown());
    md.push_str("\n## Table 2: wall time per env step, ms (mean over seeds)\n\n");
    md.push_str(&t2.markdown());
    md.push_str("\n## Table 3: adaptation after the first physics change (mean over seeds, 95 % bootstrap interval)\n\n");
    md.push_str(&t3.markdown());
    md.push_str("\n## Table 4: paired differences after the change, seed by seed\n\n");
    md.push_str(&t4.markdown());
    md.push_str("\n## Builds: the code behind each group (`provenance.jsonl`)\n\n");
    md.push_str(&builds.markdown());
    if let Some(t) = share::table(&groups) {
        tables::write(out, "table5_post_change_share", &t)?;
        md.push_str("\n## Table 5: the realised post-change share of the draws (`share.csv`)\n\n");
        md.push_str(&t.markdown());
    }
    let mixed_cpus = mixed_cpu_seeds(&groups);
    if let Some(t) = cpus_table(&groups) {
        md.push_str("\n## Processors: the CPU kinds behind each group (`provenance.jsonl`)\n\n");
        md.push_str(&t.markdown());
        for m in &mixed_cpus {
            md.push_str(&format!("\n- **pairs across CPU kinds**: {m}\n"));
        }
    }
    for (file, title, note) in &drawn.drawn {
        md.push_str(&format!("\n## {title}\n\n{note}\n\n![{title}]({file})\n"));
    }
    if !drawn.not_drawn.is_empty() {
        md.push_str("\n## Not drawn\n\n");
        for n in &drawn.not_drawn {
            md.push_str(&format!("- {n}\n"));
        }
    }
    if !drawn.left_out.is_empty() {
        md.push_str("\n## Left out of a figure\n\n");
        for n in &drawn.left_out {
            md.push_str(&format!("- {n}\n"));
        }
    }
    let mut sk = String::new();
    if !skipped.is_empty() {
        md.push_str("\n## Skipped runs\n\n");
        for (d, why) in &skipped {
            md.push_str(&format!("- `{}`: {why}\n", d.display()));
            sk.push_str(&format!("{}\t{why}\n", d.display()));
        }
    }
    std::fs::write(out.join("report.md"), md)?;
    std::fs::write(out.join("skipped.txt"), sk)?;
    let mixed = mixed_builds(&groups);
    for g in &mixed {
        eprintln!("warning: group {g} pools runs of more than one build (report.md, \"Builds\")");
    }
    for m in &mixed_cpus {
        eprintln!("warning: {m}: its runs ran on more than one CPU kind (report.md, \"Processors\")");
    }
    Ok(serde_json::json!({
        "out": out.display().to_string(),
        "runs": groups.values().map(Vec::len).sum::<usize>(),
        "groups": groups.len(),
        "figures": drawn.drawn.iter().map(|d| d.0.clone()).collect::<Vec<_>>(),
        "not_drawn": drawn.not_drawn,
        "left_out": drawn.left_out,
        "mixed_builds": mixed,
        "skipped": skipped.iter().map(|(d, why)| format!("{}: {why}", d.display())).collect::<Vec<_>>(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deer(arm: &str) -> Config {
        let text = format!(
            "total_steps = 100\n[env]\ntask = \"hopper-v4\"\n[replay]\ncapacity = 1000\nsampler = \"deer\"\n\
             [replay.deer.detector]\narm = \"{arm}\"\n"
        );
        Config::parse(&text, &["agent.batch_size=32".into()]).unwrap()
    }

    #[test]
    fn variants_are_named_against_the_runs_beside_them() {
        let (always, plateau, after) = (deer("always"), deer("plateau"), deer("after"));
        // a study made under the paper's arming: its DEER runs carry no label, the ablation does
        let r = reference(&[&always, &always, &always, &plateau]);
        assert_eq!(GroupKey::of(&always, &r).variant, "");
        assert_eq!(GroupKey::of(&plateau, &r).variant, "arm=plateau");
        // a tie goes to the built-in default
        let r = reference(&[&after, &plateau]);
        assert_eq!(
            (
                GroupKey::of(&after, &r).variant.as_str(),
                GroupKey::of(&plateau, &r).label(false)
            ),
            ("", "deer [arm=plateau]".to_string())
        );
        // one run alone is its own reference
        assert_eq!(GroupKey::of(&always, &reference(&[&always])).variant, "");
    }

    /// An optional setting a config.toml leaves out at its default (`replay.deer.oracle`): a run
    /// that sets it is its own group, and a summary written before the setting existed reads as
    /// the default, not as an edited config.
    #[test]
    fn an_optional_setting_names_its_group_and_older_summaries_read_as_its_default() {
        let plain = deer("always");
        let mut told = plain.clone();
        told.replay.deer.oracle = true;
        let r = reference(&[&plain, &told]);
        assert_ne!(GroupKey::of(&plain, &r), GroupKey::of(&told, &r));
        assert!(
            GroupKey::of(&told, &r).label(false).contains("oracle"),
            "{}",
            GroupKey::of(&told, &r).label(false)
        );
        let mut older = plain.result_settings();
        older.remove("replay.deer.oracle");
        let summary = |settings| Summary {
            seed: Some(plain.seed),
            settings: Some(settings),
            ..serde_json::from_value::<Summary>(blank_summary()).unwrap()
        };
        check_record(Path::new("run"), &plain, &summary(older.clone())).unwrap();
        let e = check_record(Path::new("run"), &told, &summary(older))
            .unwrap_err()
            .to_string();
        assert!(e.contains("replay.deer.oracle = true"), "{e}");
    }

    fn blank_summary() -> serde_json::Value {
        serde_json::json!({
            "run_dir": "", "task": "hopper-v4", "algo": "sac", "sampler": "deer", "device": "cpu",
            "env_steps": 0, "total_steps": 100, "segment_env_steps": 0, "grad_steps": 0, "episodes": 0,
            "wall_s": 0.0, "env_steps_per_s": 0.0, "grad_steps_per_s": 0.0, "checkpoint_bytes": 0,
            "interrupted": false, "time_s": crate::train::summary::TimeSplit::default(), "physics_switches": []
        })
    }
}
