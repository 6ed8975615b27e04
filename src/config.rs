//! Experiment configs (TOML): serde structs that reject unknown keys, `--set key=value` overrides,
//! and `validate()` with errors that name the field.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::adapt::DeerConfig;
use crate::agent::AgentConfig;
use crate::agent::device::DeviceChoice;
use crate::env::{ApplyMode, PhysicsChange, PhysicsSchedule, Task};
use crate::gpu::PriorityBackend;
use crate::replay::ReplayConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Experiment seed (env copies and policies derive their streams from it).
    #[serde(default)]
    pub seed: u64,
    /// Total env steps, summed over copies (CleanRL's `total_timesteps`).
    pub total_steps: u64,
    pub env: EnvConfig,
    #[serde(default)]
    pub agent: AgentConfig,
    #[serde(default)]
    pub replay: ReplaySection,
    #[serde(default)]
    pub train: TrainConfig,
}

/// The `[replay]` section: the sampler's settings (`replay::ReplayConfig`, read through `Deref`)
/// and DEER's (`[replay.deer]`), apart in the code so that the replay layer never sees DEER's types.
/// Unknown keys are refused by `Config::parse` (serde's flatten cannot).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReplaySection {
    #[serde(flatten)]
    pub sampling: ReplayConfig,
    #[serde(default)]
    pub deer: DeerConfig,
}

impl std::ops::Deref for ReplaySection {
    type Target = ReplayConfig;
    fn deref(&self) -> &ReplayConfig {
        &self.sampling
    }
}

impl std::ops::DerefMut for ReplaySection {
    fn deref_mut(&mut self) -> &mut ReplayConfig {
        &mut self.sampling
    }
}

/// The training loop's schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Env steps (summed over copies) of uniform random actions before learning starts.
    pub learning_starts: u64,
    /// Gradient steps per env step (summed over copies); fractions accumulate.
    pub replay_ratio: f64,
    /// "auto" (wgpu only on a real GPU adapter), "cpu" (burn's flex) or "wgpu".
    pub device: DeviceChoice,
    /// DEER's whole-buffer priority refreshes: "auto" (the WGSL refresh on a real GPU adapter, else the
    /// CPU path), "gpu" (the WGSL refresh on the best adapter, software ones such as lavapipe
    /// included) or "cpu".
    pub priority_backend: PriorityBackend,
    /// Write a metrics.csv row every this many env steps.
    pub log_every: u64,
    /// Deterministic evaluation every this many env steps (0 = never), over eval_episodes episodes.
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Render each evaluation's first episode into TensorBoard (`videos`, an animated GIF of
    /// 240 x 240 frames); needs the offscreen renderer (`deer eval --video`).
    pub eval_video: bool,
    /// Write the checkpoint every this many env steps (0 = only on Ctrl-C and at the end).
    pub checkpoint_every: u64,
    /// Write rewards.csv: each vector step's mean reward over the copies (the stream DEER's
    /// detector watches), for `deer detect`.
    pub log_rewards: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            learning_starts: 5000,
            replay_ratio: 1.0,
            device: DeviceChoice::Auto,
            priority_backend: PriorityBackend::Auto,
            log_every: 1000,
            eval_every: 0,
            eval_episodes: 5,
            eval_video: false,
            checkpoint_every: 50_000,
            log_rewards: false,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    pub task: Task,
    /// Env copies stepped together.
    #[serde(default = "default_num_envs")]
    pub num_envs: usize,
    /// rayon threads for stepping the copies (0 = one per core).
    #[serde(default)]
    pub threads: usize,
    /// When a change reaches a running copy: "boundary" (its next episode) or "immediate".
    #[serde(default)]
    pub apply: ApplyMode,
    /// The non-stationary schedule: `[[env.changes]]` with at_step, friction_scale, damping_scale.
    #[serde(default)]
    pub changes: Vec<PhysicsChange>,
}

fn default_num_envs() -> usize {
    1
}

impl EnvConfig {
    pub fn schedule(&self) -> Result<PhysicsSchedule> {
        PhysicsSchedule::new(self.changes.clone(), self.apply)
    }
}

/// A named list of `--set` overrides (`deer train --preset NAME`, applied before `--set`).
#[derive(Clone, Copy, Debug)]
pub struct Preset {
    pub name: &'static str,
    pub sets: &'static [&'static str],
    /// What it is and where it comes from.
    pub about: &'static str,
}

/// Every preset. `replay.sampler = "deer"` alone is the paper's reading (Eqs. 17-18 at PER's
/// alpha 0.6 and beta annealed 0.4 -> 1); `deer-study` is DEER at the importance-sampling setting
/// the evidence study chose on InvertedDoublePendulum and confirmed on HalfCheetah (docs/study.md).
pub const PRESETS: [Preset; 1] = [Preset {
    name: "deer-study",
    sets: &[
        "replay.sampler=\"deer\"",
        "replay.per.alpha=0.4",
        "replay.per.beta_start=0.4",
        "replay.per.beta_end=0.4",
        "replay.per.is_normalisation=\"batch\"",
    ],
    about: "DEER with alpha 0.4 and beta fixed at 0.4 (batch-max IS normalisation): the setting the evidence \
            study chose on InvertedDoublePendulum and confirmed on held-out HalfCheetah seeds (docs/study.md)",
}];

/// The preset of a name, or an error naming the presets.
pub fn preset(name: &str) -> Result<&'static Preset> {
    PRESETS.iter().find(|p| p.name == name).with_context(|| {
        let all: Vec<String> = PRESETS
            .iter()
            .map(|p| format!("{}: {}", p.name, p.about))
            .collect();
        format!("--preset: unknown preset '{name}' (one of {})", all.join("; "))
    })
}

/// A preset's overrides (none without one), then `set`.
pub fn with_preset(name: Option<&str>, set: &[String]) -> Result<Vec<String>> {
    let mut out: Vec<String> = match name {
        Some(n) => preset(n)?.sets.iter().map(|s| s.to_string()).collect(),
        None => Vec::new(),
    };
    out.extend(set.iter().cloned());
    Ok(out)
}

/// The most entries of a config's lists (the physics changes, the priority-log steps): a run with
/// that many changes already changes its physics every few hundred steps of a million.
pub const MAX_LIST: usize = 10_000;

/// The settings a config.toml leaves out at their defaults (so that a config which does not use them
/// serialises as it did before they existed), with those defaults: result settings all the same, so
/// that a run which sets one differs from a run which leaves it out.
pub fn optional_defaults() -> Vec<(String, serde_json::Value)> {
    let mut out = vec![("replay.deer.oracle".to_string(), serde_json::Value::Bool(false))];
    for s in crate::replay::sampler::SECTIONS {
        if let Ok(serde_json::Value::Object(m)) = serde_json::to_value((s.defaults)()) {
            out.extend(m.into_iter().map(|(k, v)| (format!("replay.{}.{k}", s.name), v)));
        }
    }
    out
}

/// A seed and result settings against another's: each key that differs (`skip` aside) as
/// `key = a (label: b)`, the seed first (a seed of None is not compared).
pub fn differences(
    a: (
        Option<u64>,
        &std::collections::BTreeMap<String, serde_json::Value>,
    ),
    b: (
        Option<u64>,
        &std::collections::BTreeMap<String, serde_json::Value>,
    ),
    skip: &[&str],
    label: &str,
) -> Vec<String> {
    let show = |v: Option<&serde_json::Value>| v.map_or("unset".to_string(), |v| v.to_string());
    let mut keys: Vec<&String> =
        a.1.keys()
            .chain(b.1.keys())
            .filter(|k| !skip.contains(&k.as_str()))
            .collect();
    keys.sort();
    keys.dedup();
    let mut out: Vec<String> = keys
        .into_iter()
        .filter(|k| a.1.get(*k) != b.1.get(*k))
        .map(|k| format!("{k} = {} ({label}: {})", show(a.1.get(k)), show(b.1.get(k))))
        .collect();
    if let (Some(x), Some(y)) = (a.0, b.0)
        && x != y
    {
        out.insert(0, format!("seed = {x} ({label}: {y})"));
    }
    out
}

/// The most episodes one evaluation may run: an evaluation runs whole (a stop request waits for its
/// end), so its length is bounded (1000 Hopper episodes are about a million env steps).
pub const MAX_EVAL_EPISODES: usize = 1000;

/// The largest `train.replay_ratio` accepted: past it a vector step's update phase runs for
/// minutes (a stop request is still heard between gradient steps).
pub const MAX_REPLAY_RATIO: f64 = 1000.0;

impl Config {
    /// Read a config file and apply `key=value` overrides (dotted keys, TOML values).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Config> {
        let text = crate::csvio::read_text(path, "config")?;
        Config::parse(&text, overrides).with_context(|| format!("config {}", path.display()))
    }

    pub fn parse(text: &str, overrides: &[String]) -> Result<Config> {
        let mut value: toml::Table = toml::from_str(text)?;
        for o in overrides {
            apply_override(&mut value, o)?;
        }
        refuse_unknown_replay_keys(&value)?;
        let mut cfg: Config = value.try_into()?;
        cfg.replay.sampling = cfg.replay.sampling.with_read_sections();
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        if self.total_steps == 0 {
            bail!("total_steps must be at least 1");
        }
        // whatever is accepted must read back: config.toml (and summary.json) stay far under the
        // size deer reads a config of
        let lists = [
            ("env.changes", self.env.changes.len()),
            (
                "replay.deer.priority_log_steps",
                self.replay.deer.priority_log_steps.len(),
            ),
            (
                "replay.deer.priority_log_after_change",
                self.replay.deer.priority_log_after_change.len(),
            ),
        ];
        for (name, n) in lists {
            if n > MAX_LIST {
                bail!("{name} has {n} entries; at most {MAX_LIST} are accepted");
            }
        }
        // a TOML integer is a signed 64-bit number: config.toml could not hold a larger one
        for (name, v) in [("seed", self.seed), ("total_steps", self.total_steps)] {
            if v > i64::MAX as u64 {
                bail!(
                    "{name} = {v} is out of range: at most {} (TOML's largest integer)",
                    i64::MAX
                );
            }
        }
        if self.train.learning_starts < self.agent.batch_size as u64 {
            bail!(
                "train.learning_starts = {} is below agent.batch_size = {}: the first gradient step would \
                 sample a batch larger than the buffer holds (raise train.learning_starts or lower the batch)",
                self.train.learning_starts,
                self.agent.batch_size
            );
        }
        if self.env.num_envs == 0 {
            bail!("env.num_envs must be at least 1");
        }
        self.agent.validate()?;
        self.replay.validate()?;
        self.replay.deer.validate()?;
        let learning = self.train.learning_starts;
        if let Some(s) = self
            .replay
            .deer
            .priority_log_steps
            .iter()
            .find(|&&s| s <= learning)
            && self.replay.sampler.is_deer()
        {
            bail!(
                "replay.deer.priority_log_steps: step {s} is not after train.learning_starts = {learning}: \
                 priorities exist only once learning starts, so choose steps after it"
            );
        }
        if !(0.0..=MAX_REPLAY_RATIO).contains(&self.train.replay_ratio) {
            bail!(
                "train.replay_ratio = {} must be a number from 0 to {MAX_REPLAY_RATIO} (gradient steps per \
                 env step; CleanRL uses 1, REDQ and DroQ 20)",
                self.train.replay_ratio
            );
        }
        if self.env.num_envs > self.replay.capacity {
            bail!(
                "env.num_envs = {} is more than replay.capacity = {} holds",
                self.env.num_envs,
                self.replay.capacity
            );
        }
        if self.agent.batch_size > self.replay.capacity {
            bail!(
                "agent.batch_size = {} is larger than replay.capacity = {}",
                self.agent.batch_size,
                self.replay.capacity
            );
        }
        if self.train.log_every == 0 {
            bail!("train.log_every must be at least 1");
        }
        if self.train.eval_every > 0 && self.train.eval_episodes == 0 {
            bail!("train.eval_episodes must be at least 1 when train.eval_every > 0");
        }
        if self.train.eval_episodes > MAX_EVAL_EPISODES {
            bail!(
                "train.eval_episodes = {} must be at most {MAX_EVAL_EPISODES} (an evaluation runs to its end \
                 before a stop request is heard)",
                self.train.eval_episodes
            );
        }
        let schedule = self.env.schedule()?;
        for (i, c) in schedule.changes.iter().enumerate() {
            let scale = crate::env::PhysicsScale {
                friction: c.friction_scale,
                damping: c.damping_scale,
            };
            scale.check_for(self.env.task, &format!("env.changes[{i}]"))?;
        }
        if let Some((i, c)) = schedule
            .changes
            .iter()
            .enumerate()
            .find(|(_, c)| c.at_step >= self.total_steps)
        {
            bail!(
                "env.changes[{i}].at_step = {} is not before total_steps = {}",
                c.at_step,
                self.total_steps
            );
        }
        Ok(())
    }

    /// Whether two configs describe the same experiment: the same seed, env, agent and replay
    /// (`total_steps` and `train.*` may differ: a resumed run may extend or move).
    pub(crate) fn same_experiment(&self, other: &Config) -> bool {
        self.seed == other.seed
            && self.env == other.env
            && self.agent == other.agent
            && self.replay == other.replay
    }

    /// Every setting that can change what the run learns, as dotted key -> value: the whole config
    /// but the seed, the keys of [`RESULT_NEUTRAL_KEYS`] and the `[replay]` sub-tables the run's
    /// sampler does not read. Two runs are seeds of one experiment when these are equal.
    pub fn result_settings(&self) -> std::collections::BTreeMap<String, serde_json::Value> {
        let reads = self.replay.sampler.reads();
        let unread = |k: &str| {
            k.strip_prefix("replay.")
                .and_then(|rest| rest.split_once('.'))
                .is_some_and(|(section, _)| !reads.contains(&section))
        };
        let mut all = self.settings();
        for (k, v) in optional_defaults() {
            all.entry(k).or_insert(v);
        }
        all.into_iter()
            .filter(|(k, _)| k != "seed" && !RESULT_NEUTRAL_KEYS.contains(&k.as_str()) && !unread(k))
            .collect()
    }

    /// The seed and the result settings in which `self` differs from `other`, `skip` aside, each as
    /// `key = self's value (other: other's value)`, with `other` naming the second config.
    pub fn differences(&self, other: &Config, skip: &[&str], label: &str) -> Vec<String> {
        differences(
            (Some(self.seed), &self.result_settings()),
            (Some(other.seed), &other.result_settings()),
            skip,
            label,
        )
    }

    /// Every key of the config, dotted, with its value (tables flattened, arrays kept whole).
    pub fn settings(&self) -> std::collections::BTreeMap<String, serde_json::Value> {
        fn walk(
            prefix: &str,
            v: serde_json::Value,
            out: &mut std::collections::BTreeMap<String, serde_json::Value>,
        ) {
            match v {
                serde_json::Value::Object(m) => {
                    for (k, v) in m {
                        let key = match prefix {
                            "" => k,
                            p => format!("{p}.{k}"),
                        };
                        walk(&key, v, out);
                    }
                }
                other => {
                    out.insert(prefix.to_string(), other);
                }
            }
        }
        let mut out = std::collections::BTreeMap::new();
        walk(
            "",
            serde_json::to_value(self).expect("a config serialises"),
            &mut out,
        );
        out
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }
}

/// The keys that cannot change what a run learns: where it runs and how its work is split, how often
/// it logs, evaluates (on its own random stream) or checkpoints, and what DEER writes to its priority
/// logs. `deer report` groups runs by every other key (`Config::result_settings`).
pub const RESULT_NEUTRAL_KEYS: &[&str] = &[
    "env.threads",
    "train.device",
    "train.priority_backend",
    "train.log_every",
    "train.eval_every",
    "train.eval_episodes",
    "train.eval_video",
    "train.checkpoint_every",
    "train.log_rewards",
    "replay.deer.refresh_chunk",
    "replay.deer.priority_log_steps",
    "replay.deer.priority_log_after_change",
    "replay.deer.priority_log_fresh",
];

/// `[replay]` holds the sampler's keys and `deer`; anything else is an error naming the valid keys.
fn refuse_unknown_replay_keys(value: &toml::Table) -> Result<()> {
    let Some(toml::Value::Table(replay)) = value.get("replay") else {
        return Ok(());
    };
    // every optional section present, so its key is known
    let mut all = ReplaySection::default();
    all.sampling.sections = crate::replay::Sections::all_defaults();
    let known = toml::Table::try_from(all).expect("the defaults serialise");
    if let Some(k) = replay.keys().find(|k| !known.contains_key(*k)) {
        let valid: Vec<&str> = known.keys().map(String::as_str).collect();
        bail!(
            "unknown field `{k}` in [replay], expected one of `{}`",
            valid.join("`, `")
        );
    }
    Ok(())
}

/// Digits only (with a sign): a number TOML could not read as an integer is out of its range.
fn looks_like_an_integer(s: &str) -> bool {
    let d = s.strip_prefix(['-', '+']).unwrap_or(s);
    !d.is_empty() && d.chars().all(|c| c.is_ascii_digit())
}

/// Set `a.b.c = value` in a TOML table; the value is parsed as TOML, else taken as a string; a
/// whole table is refused (it would reset the table's other keys).
fn apply_override(table: &mut toml::Table, kv: &str) -> Result<()> {
    let Some((key, raw)) = kv.split_once('=') else {
        bail!("--set '{kv}': expected key=value (e.g. env.num_envs=8)");
    };
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t.remove("v").expect("parsed key"),
        Err(_) if looks_like_an_integer(raw.trim()) => bail!(
            "--set '{kv}': {} is out of range for an integer (at most {}, TOML's largest)",
            raw.trim(),
            i64::MAX
        ),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    if value.is_table() {
        bail!(
            "--set '{kv}': a table would replace every key of [{}] (the others back to their defaults); \
             set its keys one by one, e.g. --set {}.KEY=VALUE",
            key.trim(),
            key.trim()
        );
    }
    let parts: Vec<&str> = key.trim().split('.').collect();
    let mut cur = table;
    for p in &parts[..parts.len() - 1] {
        cur = match cur
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        {
            toml::Value::Table(t) => t,
            _ => bail!("--set '{kv}': '{p}' is not a table"),
        };
    }
    cur.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = "total_steps = 1000\n[env]\ntask = \"hopper-v4\"\nnum_envs = 2\n";

    #[test]
    fn parses_and_overrides() {
        let c = Config::parse(BASE, &["env.num_envs=8".into(), "seed=3".into()]).unwrap();
        assert_eq!(c.env.num_envs, 8);
        assert_eq!(c.seed, 3);
        assert_eq!(c.env.task, Task::Hopper);
        let again = Config::parse(&c.to_toml(), &[]).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn the_refresh_chunks_old_name_is_refused_naming_the_key() {
        // `replay.deer.sweep_chunk` was the key's name before 0.1; no alias is carried
        let e = Config::parse(&format!("{BASE}[replay.deer]\nsweep_chunk = 77\n"), &[]).unwrap_err();
        let e = format!("{e:#}");
        assert!(e.contains("sweep_chunk") && e.contains("refresh_chunk"), "{e}");
    }

    #[test]
    fn unknown_keys_and_tasks_list_valid_ones() {
        let e = format!(
            "{:#}",
            Config::parse(&BASE.replace("num_envs", "num_env"), &[]).unwrap_err()
        );
        assert!(
            e.contains("num_env") && e.contains("num_envs") && e.contains("threads"),
            "{e}"
        );
        let e = format!(
            "{:#}",
            Config::parse(&BASE.replace("hopper-v4", "hoper"), &[]).unwrap_err()
        );
        assert!(e.contains("hopper-v4") && e.contains("ant-v4"), "{e}");
    }

    #[test]
    fn unknown_replay_keys_are_refused_with_the_valid_ones() {
        // [replay] is flattened for serde, which then ignores unknown keys: parse must refuse them
        let e = format!(
            "{:#}",
            Config::parse(BASE, &["replay.sampelr=\"per\"".into()]).unwrap_err()
        );
        assert!(
            e.contains("sampelr") && e.contains("`sampler`") && e.contains("`deer`"),
            "{e}"
        );
        let e = format!(
            "{:#}",
            Config::parse(BASE, &["replay.deer.windw=3".into()]).unwrap_err()
        );
        assert!(e.contains("windw"), "{e}");
        let c = Config::parse(
            BASE,
            &["replay.sampler=\"deer\"".into(), "replay.capacity=1000".into()],
        )
        .unwrap();
        assert_eq!(
            (c.replay.sampler, c.replay.capacity),
            (crate::replay::SamplerKind::Deer, 1000)
        );
        assert_eq!(Config::parse(&c.to_toml(), &[]).unwrap(), c);
    }

    #[test]
    fn bad_values_name_the_field() {
        let e = format!(
            "{:#}",
            Config::parse(BASE, &["env.num_envs=0".into()]).unwrap_err()
        );
        assert!(e.contains("env.num_envs"), "{e}");
        let late = format!("{BASE}[[env.changes]]\nat_step = 5000\nfriction_scale = 2.0\n");
        let e = format!("{:#}", Config::parse(&late, &[]).unwrap_err());
        assert!(e.contains("env.changes[0].at_step"), "{e}");
        let bad = format!("{BASE}apply = \"later\"\n");
        let e = format!("{:#}", Config::parse(&bad, &[]).unwrap_err());
        assert!(e.contains("boundary") && e.contains("immediate"), "{e}");
    }
}
