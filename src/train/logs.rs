//! A run directory's logs (episodes.csv, metrics.csv, eval.csv, the TensorBoard event file, and for
//! DEER detector.csv, with `train.log_rewards` rewards.csv, and share.csv for DEER and its timing
//! control under a schedule of changes), opened together: created for a new run, or reopened at the
//! lengths and checksums a checkpoint recorded.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::log::Csv;
use super::rows::{DetectorRow, EpisodeRow, EvalRow, MetricsRow, RewardRow};
use super::tensorboard::EventWriter;
use crate::adapt::PriorityRow;
use crate::config::Config;
use crate::csvio::Row;
use crate::replay::ShareRow;
use crate::run_dir::{DETECTOR, EPISODES, EVAL, METRICS, PRIORITIES, REWARDS, SHARE};

/// Each log's length in bytes at a checkpoint (0: the log is not written by this run).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct LogBytes {
    pub episodes: u64,
    pub metrics: u64,
    pub eval: u64,
    pub tensorboard: u64,
    pub detector: u64,
    pub rewards: u64,
    /// share.csv (absent in checkpoints written before it existed: 0).
    #[serde(default)]
    pub share: u64,
}

/// Each log's CRC-32C over those bytes (checkpoints since the run identity was added record them).
pub(crate) type LogCrcs = LogBytes;

/// Where a log is reopened: its length and, when known, the CRC of that much of it.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct LogMarks {
    pub bytes: LogBytes,
    pub crcs: Option<LogCrcs>,
}

/// Which log a row goes to.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Log {
    Episodes,
    Metrics,
    Eval,
    Detector,
    Rewards,
    Share,
}

/// A CSV log: its file, its header, its length in `LogBytes`, whether this run writes it.
type CsvLog = (&'static str, &'static str, fn(&LogBytes) -> u64, bool);

/// The CSV logs a run under `cfg` may write, in `Logs`' order (detector.csv for DEER samplers,
/// rewards.csv with `train.log_rewards`, share.csv for DEER and its timing control under changes).
fn csv_logs(cfg: &Config) -> [CsvLog; 6] {
    [
        (EPISODES, EpisodeRow::header(), |b| b.episodes, true),
        (METRICS, MetricsRow::header(), |b| b.metrics, true),
        (EVAL, EvalRow::header(), |b| b.eval, true),
        (
            DETECTOR,
            DetectorRow::header(),
            |b| b.detector,
            cfg.replay.sampler.is_deer(),
        ),
        (REWARDS, RewardRow::header(), |b| b.rewards, cfg.train.log_rewards),
        (
            SHARE,
            ShareRow::header(),
            |b| b.share,
            super::share::writes_share(cfg),
        ),
    ]
}

/// Where a log is reopened (its length and CRC at the marks), or None: it starts afresh (no
/// marks, or a log the checkpoint did not know, length 0).
fn reopened(at: Option<LogMarks>, pick: fn(&LogBytes) -> u64) -> Option<(u64, Option<u32>)> {
    let m = at?;
    let n = pick(&m.bytes);
    (n > 0).then(|| (n, m.crcs.as_ref().map(|c| pick(c) as u32)))
}

pub(crate) struct Logs {
    pub episodes: Csv,
    pub metrics: Csv,
    pub evals: Csv,
    /// The same figures as TensorBoard scalars under CleanRL's tags.
    pub tb: EventWriter,
    /// DEER samplers: every score of the change detector.
    pub detector: Option<Csv>,
    /// `train.log_rewards`: the per-vector-step mean reward (the detector's input stream).
    pub rewards: Option<Csv>,
    /// DEER and its timing control under changes: each batch's post-change share.
    pub share: Option<Csv>,
    /// The run directory (DEER's priority logs are written into its `priorities/`).
    dir: PathBuf,
}

impl Logs {
    /// Create a run's logs in `dir`, or, given their marks at a checkpoint, reopen them cut back to
    /// those lengths after checking they hold what the checkpoint recorded (a log the checkpoint
    /// did not know, length 0, starts afresh). Bytes cut off (rows written after the checkpoint)
    /// are reported on stderr.
    pub fn open(dir: &Path, cfg: &Config, at: Option<LogMarks>) -> Result<Logs> {
        let mut cut = Vec::new();
        let mut csv = |(name, header, pick, _): CsvLog| -> Result<Csv> {
            match reopened(at, pick) {
                Some((n, crc)) => {
                    let (log, c) = Csv::resume(&dir.join(name), n, header, crc)?;
                    cut.push((name, c.0));
                    Ok(log)
                }
                None => Csv::create(&dir.join(name), header),
            }
        };
        let [e, m, v, d, r, sh] = csv_logs(cfg);
        let (episodes, metrics, evals) = (csv(e)?, csv(m)?, csv(v)?);
        let detector = d.3.then(|| csv(d)).transpose()?;
        let rewards = r.3.then(|| csv(r)).transpose()?;
        let share = sh.3.then(|| csv(sh)).transpose()?;
        let tb = match at {
            Some(m) => {
                let crc = m.crcs.map(|c| c.tensorboard as u32);
                let (tb, c) = EventWriter::resume(dir, m.bytes.tensorboard, crc)?;
                cut.push(("the TensorBoard event file", c.0));
                tb
            }
            None => {
                let mut tb = EventWriter::create(dir)?;
                tb.text("hyperparameters", &hyperparameters(cfg), 0)?;
                tb
            }
        };
        let cut: Vec<String> = cut
            .into_iter()
            .filter(|c| c.1 > 0)
            .map(|(name, n)| format!("{name} ({n} bytes)"))
            .collect();
        if !cut.is_empty() {
            crate::train::log::progress_line(&format!(
                "cut back to the checkpoint (rows written after it): {}",
                cut.join(", ")
            ));
        }
        Ok(Logs {
            episodes,
            metrics,
            evals,
            tb,
            detector,
            rewards,
            share,
            dir: dir.to_path_buf(),
        })
    }

    /// What `open` checks of the logs it would reopen at `at`, without changing a byte of them (a
    /// refused resume leaves the run directory as it was).
    pub fn verify(dir: &Path, cfg: &Config, at: LogMarks) -> Result<()> {
        for (name, header, pick, on) in csv_logs(cfg) {
            if let Some((n, crc)) = reopened(Some(at), pick).filter(|_| on) {
                crate::csvio::verify(&dir.join(name), n, Some(header), crc)?;
            }
        }
        let crc = at.crcs.map(|c| c.tensorboard as u32);
        EventWriter::verify(dir, at.bytes.tensorboard, crc)
    }

    /// One of DEER's priority logs, `priorities/step_<step>.csv`, written whole (a log of one
    /// moment: a resume never appends to it).
    pub fn priority_log(&self, step: u64, rows: impl Iterator<Item = PriorityRow>) -> Result<()> {
        let dir = self.dir.join(PRIORITIES);
        std::fs::create_dir_all(&dir)?;
        let mut w = Csv::create(
            &dir.join(crate::run_dir::priority_log(step)),
            PriorityRow::header(),
        )?;
        for r in rows {
            w.put(&r)?;
        }
        w.flush()
    }

    /// Write one row to its log and its tagged fields (`Row::TAGS`) to TensorBoard at `step`.
    pub fn put<R: Row>(&mut self, log: Log, row: &R, step: u64) -> Result<()> {
        let csv = match log {
            Log::Episodes => Some(&mut self.episodes),
            Log::Metrics => Some(&mut self.metrics),
            Log::Eval => Some(&mut self.evals),
            Log::Detector => self.detector.as_mut(),
            Log::Rewards => self.rewards.as_mut(),
            Log::Share => self.share.as_mut(),
        };
        if let Some(c) = csv {
            c.put(row)?;
        }
        for (tag, v) in row.scalars() {
            self.tb.scalar(tag, v, step)?;
        }
        Ok(())
    }

    fn csvs(&mut self) -> impl Iterator<Item = &mut Csv> {
        [
            Some(&mut self.episodes),
            Some(&mut self.metrics),
            Some(&mut self.evals),
        ]
        .into_iter()
        .chain([self.detector.as_mut(), self.rewards.as_mut(), self.share.as_mut()])
        .flatten()
    }

    pub fn flush(&mut self) -> Result<()> {
        for l in self.csvs() {
            l.flush()?;
        }
        self.tb.flush()
    }

    /// Each log's length and CRC now (after `flush`: what is on disk).
    pub fn marks(&self) -> (LogBytes, LogCrcs) {
        let of = |f: &dyn Fn(&Csv) -> u64| LogBytes {
            episodes: f(&self.episodes),
            metrics: f(&self.metrics),
            eval: f(&self.evals),
            tensorboard: 0,
            detector: self.detector.as_ref().map_or(0, f),
            rewards: self.rewards.as_ref().map_or(0, f),
            share: self.share.as_ref().map_or(0, f),
        };
        let bytes = LogBytes {
            tensorboard: self.tb.bytes(),
            ..of(&|c| c.bytes())
        };
        let crcs = LogCrcs {
            tensorboard: self.tb.crc() as u64,
            ..of(&|c| c.crc() as u64)
        };
        (bytes, crcs)
    }
}

/// The config as CleanRL's hyperparameter table: `|param|value|` rows of every key, dotted.
fn hyperparameters(cfg: &Config) -> String {
    fn walk(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }
            }
            toml::Value::String(s) => out.push(format!("|{prefix}|{s}|")),
            other => out.push(format!("|{prefix}|{other}|")),
        }
    }
    let table: toml::Value = toml::from_str(&cfg.to_toml()).expect("a config serialises to TOML");
    let mut rows = vec!["|param|value|".to_string(), "|-|-|".to_string()];
    walk("", &table, &mut rows);
    rows.join("\n")
}
