//! The training loop's small state (counters, the latest losses) and the checkpoint's header: the
//! counters plus what is known only when a checkpoint is written (wall time, log lengths and
//! checksums, random stream states) and the run's identity.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::is_weights::IsWeightSums;
use super::logs::{LogBytes, LogCrcs};
use super::summary::{PhysicsSwitch, TimeSplit};
use crate::checkpoint;

/// The latest update's figures, as logged in metrics.csv and under CleanRL's TensorBoard tags
/// (only logged: a checkpoint from an older deer without some of them reads them as 0).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub(crate) struct LastStats {
    pub qf1_loss: f32,
    pub qf2_loss: f32,
    pub qf1_values: f32,
    pub qf2_values: f32,
    pub actor_loss: Option<f32>,
    pub alpha: f32,
    pub alpha_loss: Option<f32>,
}

impl LastStats {
    /// The figures of update `s`, the actor's and the temperature's losses kept from `before` when
    /// this update did not train them (they train every policy_frequency updates).
    pub fn of(s: &crate::agent::UpdateStats, before: Option<&LastStats>) -> LastStats {
        LastStats {
            qf1_loss: s.qf1_loss,
            qf2_loss: s.qf2_loss,
            qf1_values: s.qf1_values,
            qf2_values: s.qf2_values,
            actor_loss: s.actor_loss.or(before.and_then(|l| l.actor_loss)),
            alpha: s.alpha,
            alpha_loss: s.alpha_loss.or(before.and_then(|l| l.alpha_loss)),
        }
    }

    /// CleanRL's `losses/qf_loss`, as `UpdateStats::qf_loss`.
    pub fn qf_loss(&self) -> f32 {
        0.5 * (self.qf1_loss + self.qf2_loss)
    }
}

/// The states of the run's random streams (see `rng::streams`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub(crate) struct RngStates {
    pub act: [u64; 4],
    pub sample: [u64; 4],
    pub update: [u64; 4],
}

/// The loop's counters and small state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Counters {
    pub episodes: u64,
    pub grad_steps: u64,
    /// Gradient steps owed (fractional replay ratios accumulate).
    #[serde(with = "checkpoint::bits")]
    pub owed: f64,
    pub next_log: u64,
    pub next_eval: u64,
    pub next_checkpoint: u64,
    /// The last 20 episode returns.
    #[serde(with = "checkpoint::bits::seq")]
    pub recent: VecDeque<f64>,
    pub last: Option<LastStats>,
    /// When each scheduled physics change reached the copies.
    pub switches: Vec<PhysicsSwitch>,
    /// The best evaluation return so far as f64 bits (its policy is `best_policy.safetensors`).
    #[serde(default)]
    pub best_eval: Option<u64>,
    /// PER and DEER: the importance weights drawn since the last metrics row.
    #[serde(default)]
    pub is_weights: IsWeightSums,
    /// The largest `train.replay_ratio` any segment of the run trained under, as f64 bits: what
    /// bounds its gradient steps (absent in older checkpoints: their own config's ratio then).
    #[serde(default)]
    pub ratio_bound: Option<u64>,
}

impl Counters {
    /// A new run's counters under the loop's schedule.
    pub fn new(t: &crate::config::TrainConfig) -> Counters {
        Counters {
            episodes: 0,
            grad_steps: 0,
            owed: 0.0,
            next_log: t.log_every,
            next_eval: t.eval_every,
            next_checkpoint: next_checkpoint(t.checkpoint_every, 0, None),
            recent: VecDeque::new(),
            last: None,
            switches: Vec::new(),
            best_eval: None,
            is_weights: IsWeightSums::default(),
            ratio_bound: Some(t.replay_ratio.to_bits()),
        }
    }
}

/// The first checkpoint step of a segment that starts at `step`: none with `every` = 0, the one a
/// resumed checkpoint had scheduled (`stored`), else `every` steps from here.
pub(crate) fn next_checkpoint(every: u64, step: u64, stored: Option<u64>) -> u64 {
    match (every, stored) {
        (0, _) => u64::MAX,
        (_, Some(n)) if n != u64::MAX => n,
        (e, _) => step + e,
    }
}

/// The next due step of a schedule every `every` steps that was due at `next` and is served at
/// `step` (>= `next`): the first point of the schedule past `step`, so a schedule left behind (a
/// resume raising `train.eval_every` from 0, copies stepping past several points at once) is
/// served once, not once per missed point.
pub(crate) fn next_due(next: u64, step: u64, every: u64) -> u64 {
    let every = every.max(1);
    next + (step.saturating_sub(next) / every + 1) * every
}

/// The checkpoint's JSON section "counters": the counters (at its top level, as checkpoints have
/// always stored them) and what only the checkpoint knows.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Header {
    #[serde(flatten)]
    pub counters: Counters,
    /// Wall seconds of the run up to this checkpoint.
    #[serde(with = "checkpoint::bits")]
    pub elapsed_s: f64,
    /// The time split up to it.
    pub earlier: TimeSplit,
    pub log_bytes: LogBytes,
    /// The logs' CRC-32C over those lengths (absent in checkpoints written before they were kept).
    #[serde(default)]
    pub log_crcs: Option<LogCrcs>,
    pub rngs: RngStates,
    /// The run this checkpoint belongs to (its directory's `run_id`).
    pub run_id: String,
}

impl Header {
    /// The largest replay ratio the run's steps so far ran under; `own` is the ratio in the
    /// checkpoint's own config (the bound of a checkpoint that records none).
    pub fn ratio_bound(&self, own: f64) -> f64 {
        self.counters.ratio_bound.map_or(own, f64::from_bits)
    }

    /// What a checkpoint's counters must satisfy at env step `step` with `inserted` transitions
    /// stored: one transition per env step, episodes and gradient steps within what that many steps
    /// allow at the run's largest ratio `ratio`, a finite wall time.
    pub fn check(&self, step: u64, inserted: u64, ratio: f64) -> anyhow::Result<()> {
        let c = &self.counters;
        let bad = |what: String| anyhow::anyhow!("checkpoint counters are inconsistent: {what}");
        if inserted != step {
            return Err(bad(format!(
                "env.global_step = {step} but buffer.inserted = {inserted} (one transition per env step)"
            )));
        }
        if c.episodes > step {
            return Err(bad(format!("{} episodes in {step} env steps", c.episodes)));
        }
        let most_grad = (step as f64 * ratio).ceil() as u64 + 1;
        if c.grad_steps > most_grad {
            return Err(bad(format!(
                "{} gradient steps in {step} env steps, more than the run's largest replay ratio {ratio} allows",
                c.grad_steps
            )));
        }
        let elapsed = self.elapsed_s;
        if !(elapsed.is_finite() && elapsed >= 0.0 && c.owed.is_finite() && c.owed >= 0.0) {
            return Err(bad(format!("elapsed {elapsed} s, owed {}", c.owed)));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_next_checkpoint_follows_one_rule() {
        assert_eq!(next_checkpoint(0, 500, Some(1000)), u64::MAX);
        assert_eq!(next_checkpoint(200, 0, None), 200);
        assert_eq!(next_checkpoint(200, 12_000, None), 12_200);
        assert_eq!(next_checkpoint(200, 700, Some(800)), 800);
        // a run written with checkpoint_every = 0, resumed with 200
        assert_eq!(next_checkpoint(200, 700, Some(u64::MAX)), 900);
    }

    #[test]
    fn a_schedule_left_behind_is_served_once() {
        assert_eq!(next_due(1000, 1000, 1000), 2000);
        assert_eq!(next_due(1000, 1002, 1000), 2000);
        // eval_every raised from 0 on resume at step 2193: one evaluation, then every 500
        assert_eq!(next_due(0, 2193, 500), 2500);
        assert_eq!(next_due(100, 300, 100), 400);
    }

    #[test]
    fn a_header_reads_the_counters_of_an_older_checkpoint() {
        let h = Header {
            counters: Counters::new(&Default::default()),
            elapsed_s: 1.5,
            earlier: TimeSplit::default(),
            log_bytes: LogBytes::default(),
            log_crcs: None,
            rngs: RngStates::default(),
            run_id: "r1".into(),
        };
        let mut v = serde_json::to_value(&h).unwrap();
        // the counters sit at the top level, as before the header had its own type
        assert!(
            v.get("grad_steps").is_some() && v.get("elapsed_s").is_some(),
            "{v}"
        );
        v.as_object_mut().unwrap().remove("log_crcs");
        let back: Header = serde_json::from_value(v.clone()).unwrap();
        assert_eq!((back.elapsed_s, back.run_id.as_str()), (1.5, "r1"));
        // a header without a run id (from before runs had ids) is not read
        v.as_object_mut().unwrap().remove("run_id");
        let e = serde_json::from_value::<Header>(v).unwrap_err().to_string();
        assert!(e.contains("run_id"), "{e}");
    }
}
