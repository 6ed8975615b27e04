//! `deer detect`: DEER's change detector over a logged reward stream, and its threshold calibrated
//! on a block-bootstrapped null.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};

use deer::adapt::calibration::{NullScores, null_scores};
use deer::adapt::detector::{DetectorConfig, ScorePoint, scan};

use super::flags::ArmArg;

/// The detector's settings, each flag's default the config's (`[replay.deer.detector]`), so a
/// stream scored here is scored as in training.
#[derive(clap::Args)]
pub struct DetectArgs {
    /// One reward per line, or a CSV with a `reward` column
    #[arg(long)]
    rewards: PathBuf,
    /// Window size m (reference and test windows of m rewards each)
    #[arg(long, default_value_t = DetectorConfig::default().window)]
    window: usize,
    /// Segments (samples) per window
    #[arg(long, default_value_t = DetectorConfig::default().segments)]
    segments: usize,
    /// Detection threshold mu on the score (0 < mu < ln 2) [default: the config's 0.25, or with
    /// --null-steps the calibrated one]
    #[arg(long)]
    threshold: Option<f64>,
    /// Score every this many rewards
    #[arg(long, default_value_t = DetectorConfig::default().score_every)]
    score_every: usize,
    /// Classifier learning rate (Adam) and L2 penalty
    #[arg(long, default_value_t = DetectorConfig::default().lr)]
    lr: f64,
    #[arg(long, default_value_t = DetectorConfig::default().l2)]
    l2: f64,
    /// Features per segment: this many empirical quantiles (0 = the raw rewards in time order)
    #[arg(long, default_value_t = DetectorConfig::default().quantiles)]
    quantiles: usize,
    /// When a score over the threshold may declare (replay.deer.detector.arm; `always` is the
    /// paper's rule)
    #[arg(long, value_enum, default_value_t = ArmArg::of(DetectorConfig::default().arm))]
    arm: ArmArg,
    /// --arm after | first: rewards before the first declaration may happen (after: and again
    /// after each)
    #[arg(long, default_value_t = DetectorConfig::default().arm_after)]
    arm_after: u64,
    /// --arm first: re-arm after this many rewards even without a recovery (0: only on recovery)
    #[arg(long, default_value_t = DetectorConfig::default().first_hold)]
    first_hold: u64,
    /// --arm plateau: block length and relative tolerance of the flatness test
    #[arg(long, default_value_t = DetectorConfig::default().plateau_window)]
    plateau_window: usize,
    #[arg(long, default_value_t = DetectorConfig::default().plateau_tolerance)]
    plateau_tolerance: f64,
    /// Calibrate mu: score this many rewards block-bootstrapped from the null source (a stream
    /// without a change) and take mu just above the largest score
    #[arg(long)]
    null_steps: Option<usize>,
    /// The null's source streams (same formats as --rewards; repeatable) [default: --rewards]
    #[arg(long, value_name = "FILE", requires = "null_steps")]
    null_from: Vec<PathBuf>,
    /// The null's block length in rewards [default: m]
    #[arg(long, requires = "null_steps")]
    block: Option<usize>,
    /// Write the score trace (step,score) here
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

impl DetectArgs {
    fn config(&self) -> DetectorConfig {
        DetectorConfig {
            window: self.window,
            segments: self.segments,
            threshold: self.threshold.unwrap_or(DetectorConfig::default().threshold),
            score_every: self.score_every,
            lr: self.lr,
            l2: self.l2,
            quantiles: self.quantiles,
            arm: self.arm.into(),
            arm_after: self.arm_after,
            first_hold: self.first_hold,
            plateau_window: self.plateau_window,
            plateau_tolerance: self.plateau_tolerance,
            ..Default::default()
        }
    }

    /// The null's scores, when asked for: the sources' streams joined end to end.
    fn null(&self, cfg: &DetectorConfig, rewards: &[f64]) -> Result<Option<NullScores>> {
        let Some(steps) = self.null_steps else {
            return Ok(None);
        };
        let mut source = Vec::new();
        for p in &self.null_from {
            source.extend(
                deer::csvio::read_rewards(p).with_context(|| format!("--null-from {}", p.display()))?,
            );
        }
        if self.null_from.is_empty() {
            source.extend_from_slice(rewards);
        }
        let block = self.block.unwrap_or(cfg.window);
        Ok(Some(null_scores(&source, cfg, block, steps, self.seed)?))
    }
}

/// `deer detect`
pub fn detect(a: DetectArgs) -> Result<ExitCode> {
    let mut cfg = a.config();
    cfg.validate("--")?;
    cfg.check_memory("--")?;
    let r = deer::csvio::read_rewards(&a.rewards)?;
    let calibration = a.null(&cfg, &r)?;
    if let (Some(n), None) = (&calibration, a.threshold) {
        cfg.threshold = n.threshold;
    }
    let t = std::time::Instant::now();
    let points = scan(&r, &cfg, a.seed)?;
    let secs = t.elapsed().as_secs_f64();
    if let Some(path) = &a.out {
        write_trace(path, &points)?;
    }
    let change_points: Vec<u64> = points.iter().filter_map(|p| p.change_at).collect();
    let max = points.iter().map(|p| p.score).fold(f64::NEG_INFINITY, f64::max);
    println!(
        "{}",
        serde_json::json!({
            "rewards": r.len(),
            "window": cfg.window,
            "segments": cfg.segments,
            "threshold": cfg.threshold,
            "arm": cfg.arm.name(),
            "scores": points.len(),
            "max_score": max,
            "change_points": change_points,
            "ms_per_score": 1e3 * secs / points.len().max(1) as f64,
            "null": calibration,
        })
    );
    Ok(ExitCode::SUCCESS)
}

fn write_trace(path: &Path, points: &[ScorePoint]) -> Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "step,score")?;
    for p in points {
        writeln!(w, "{},{}", p.t, p.score)?;
    }
    w.flush()?;
    Ok(())
}
