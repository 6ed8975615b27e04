//! The rows of a run directory's logs, one struct per log: the trainer writes them (`Csv::put`) and
//! `deer report` and `--branch` read them back by their header's names (`csvio::read_rows`).

use serde::{Deserialize, Serialize};

/// episodes.csv: one finished episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    /// The global env step at which the episode ended.
    pub global_step: u64,
    pub env_id: usize,
    #[serde(rename = "return")]
    pub ret: f64,
    pub length: u64,
    /// The physics phase the episode ended in (0: before the first change).
    pub phase: u32,
}

/// metrics.csv: the latest update's losses and values (empty before learning starts; TD3 has no
/// temperature), the throughput, and for PER and DEER the importance weights of the batches since
/// the previous row (`train::is_weights`) and the largest leaf over the smallest.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    pub global_step: u64,
    pub qf1_loss: Option<f32>,
    pub qf2_loss: Option<f32>,
    pub qf_loss: Option<f32>,
    pub qf1_values: Option<f32>,
    pub qf2_values: Option<f32>,
    pub actor_loss: Option<f32>,
    pub alpha: Option<f32>,
    pub alpha_loss: Option<f32>,
    pub env_steps_per_s: f64,
    pub grad_steps_per_s: f64,
    pub is_ess: Option<f64>,
    pub is_weight_mean: Option<f64>,
    pub is_new_draws: Option<f64>,
    pub is_new_weight: Option<f64>,
    pub leaf_ratio: Option<f64>,
}

/// eval.csv: one periodic evaluation (deterministic policy).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    pub global_step: u64,
    pub mean_return: f64,
    pub episodes: usize,
    pub phase: usize,
}

/// rewards.csv: the mean reward of the copies at one vector step (the detector's input).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardRow {
    pub global_step: u64,
    pub reward: f64,
}

/// detector.csv: one score of DEER's detector, and the change point it declared if any.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectorRow {
    pub global_step: u64,
    pub stream_t: u64,
    pub score: f64,
    /// Eq. 16's weight from this score.
    pub weight: f64,
    /// 1 when this score declared a change.
    pub detected: u8,
    pub change_step: Option<u64>,
}

pub const EPISODES_HEADER: &str = "global_step,env_id,return,length,phase";
pub const METRICS_HEADER: &str = "global_step,qf1_loss,qf2_loss,qf_loss,qf1_values,qf2_values,actor_loss,\
                                  alpha,alpha_loss,env_steps_per_s,grad_steps_per_s,is_ess,is_weight_mean,\
                                  is_new_draws,is_new_weight,leaf_ratio";
pub const EVAL_HEADER: &str = "global_step,mean_return,episodes,phase";
pub const REWARDS_HEADER: &str = "global_step,reward";
pub const DETECTOR_HEADER: &str = "global_step,stream_t,score,weight,detected,change_step";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csvio::{Csv, header_of, read_rows};

    #[test]
    fn each_row_writes_its_header_and_reads_back_as_written() {
        assert_eq!(header_of::<EpisodeRow>(), EPISODES_HEADER);
        assert_eq!(header_of::<MetricsRow>(), METRICS_HEADER);
        assert_eq!(header_of::<EvalRow>(), EVAL_HEADER);
        assert_eq!(header_of::<RewardRow>(), REWARDS_HEADER);
        assert_eq!(header_of::<DetectorRow>(), DETECTOR_HEADER);
        assert_eq!(
            header_of::<crate::adapt::PriorityRow>(),
            crate::adapt::PRIORITIES_HEADER
        );
        let dir = std::env::temp_dir().join(format!("deer-rows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("detector.csv");
        let rows = vec![
            DetectorRow {
                global_step: 7,
                stream_t: 3,
                score: 0.125,
                weight: 0.5,
                detected: 0,
                change_step: None,
            },
            DetectorRow {
                global_step: 9,
                stream_t: 5,
                score: -1e-7,
                weight: 1.0 / 3.0,
                detected: 1,
                change_step: Some(4),
            },
        ];
        let mut w = Csv::create(&p, DETECTOR_HEADER).unwrap();
        for r in &rows {
            w.put(r).unwrap();
        }
        w.flush().unwrap();
        assert_eq!(w.bytes(), std::fs::metadata(&p).unwrap().len());
        assert_eq!(read_rows::<DetectorRow>(&p, DETECTOR_HEADER).unwrap(), rows);
        std::fs::write(&p, format!("{DETECTOR_HEADER}\n1,2,x,0,0,\n")).unwrap();
        let e = format!("{:#}", read_rows::<DetectorRow>(&p, DETECTOR_HEADER).unwrap_err());
        assert!(e.contains("line 2") && e.contains("score"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
