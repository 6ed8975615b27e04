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

crate::rows!(
    EpisodeRow => [("return", "charts/episodic_return"), ("length", "charts/episodic_length")],
    MetricsRow => [
        ("qf1_loss", "losses/qf1_loss"),
        ("qf2_loss", "losses/qf2_loss"),
        ("qf_loss", "losses/qf_loss"),
        ("qf1_values", "losses/qf1_values"),
        ("qf2_values", "losses/qf2_values"),
        ("actor_loss", "losses/actor_loss"),
        ("alpha", "losses/alpha"),
        ("alpha_loss", "losses/alpha_loss"),
        ("env_steps_per_s", "charts/SPS"),
        ("grad_steps_per_s", "charts/grad_steps_per_s"),
        ("is_ess", "replay/is_ess"),
        ("is_weight_mean", "replay/is_weight_mean"),
        ("is_new_draws", "replay/is_new_draws"),
        ("is_new_weight", "replay/is_new_weight"),
        ("leaf_ratio", "replay/leaf_ratio"),
    ],
    EvalRow => [("mean_return", "eval/episodic_return")],
    RewardRow => [],
    DetectorRow => [("score", "deer/score"), ("change_step", "deer/change_point")],
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csvio::{Csv, Row, read_rows};

    /// Every tag names a field of its row (a renamed field would silently drop its scalar).
    fn tags_name_fields<R: Row>() {
        let fields: Vec<&str> = R::header().split(',').collect();
        for (f, _) in R::TAGS {
            assert!(
                fields.contains(f),
                "tag of a missing field {f} in {}",
                R::header()
            );
        }
    }

    /// Logs are read by their own header's names: a metrics.csv from before the importance-weight
    /// and leaf columns existed, or from a later deer with a column this one does not know, still
    /// reads, the absent columns as absent (once, any other header made the whole file
    /// unreadable and the report dropped its weights without a word). Rows from the demo's PER run.
    #[test]
    fn logs_of_older_and_newer_layouts_read_by_column_name() {
        let dir = std::env::temp_dir().join(format!("deer-rows-layout-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let older = dir.join("older.csv");
        std::fs::write(
            &older,
            "global_step,qf1_loss,qf2_loss,qf_loss,qf1_values,qf2_values,actor_loss,alpha,alpha_loss,env_steps_per_s,grad_steps_per_s\n\
             1000,,,,,,,,,12559.2,0.0\n\
             12000,5.2016726,3.800836,4.501254,234.97708,234.49123,-219.7463,1.0240669,0.17103836,144.2,132.2\n",
        )
        .unwrap();
        let rows = read_rows::<MetricsRow>(&older).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[1].global_step, rows[1].qf1_loss), (12000, Some(5.2016726)));
        assert_eq!((rows[1].is_ess, rows[1].leaf_ratio), (None, None));
        let newer = dir.join("newer.csv");
        std::fs::write(
            &newer,
            format!(
                "{},future_column\n13000,6.8647146,6.888093,6.876404,231.08798,230.76003,-245.2217,1.5110308,0.11211856,74.9,74.9,206.29080263815473,0.2869054348913087,0.08702734375,0.04211359998923362,1272.8842499734274,7\n",
                MetricsRow::header()
            ),
        )
        .unwrap();
        let rows = read_rows::<MetricsRow>(&newer).unwrap();
        assert_eq!(rows[0].is_ess, Some(206.29080263815473));
        assert_eq!(rows[0].leaf_ratio, Some(1272.8842499734274));
        // a required column that is missing is named
        let broken = dir.join("broken.csv");
        std::fs::write(&broken, "qf1_loss\n1.0\n").unwrap();
        let e = read_rows::<MetricsRow>(&broken).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("global_step"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn each_row_writes_its_header_and_reads_back_as_written() {
        // the logs' layouts as deer report and older run directories read them
        assert_eq!(EpisodeRow::header(), "global_step,env_id,return,length,phase");
        assert_eq!(
            DetectorRow::header(),
            "global_step,stream_t,score,weight,detected,change_step"
        );
        tags_name_fields::<EpisodeRow>();
        tags_name_fields::<MetricsRow>();
        tags_name_fields::<EvalRow>();
        tags_name_fields::<DetectorRow>();
        // every metrics field but the step is a scalar, under CleanRL's tag where it has one
        assert_eq!(
            MetricsRow::TAGS.len(),
            MetricsRow::header().split(',').count() - 1
        );
        let row = MetricsRow {
            qf1_loss: Some(2.0),
            env_steps_per_s: 10.0,
            ..MetricsRow::default()
        };
        assert_eq!(
            row.scalars(),
            [
                ("losses/qf1_loss", 2.0),
                ("charts/SPS", 10.0),
                ("charts/grad_steps_per_s", 0.0)
            ]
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
        let mut w = Csv::create(&p, DetectorRow::header()).unwrap();
        for r in &rows {
            w.put(r).unwrap();
        }
        w.flush().unwrap();
        assert_eq!(w.bytes(), std::fs::metadata(&p).unwrap().len());
        assert_eq!(read_rows::<DetectorRow>(&p).unwrap(), rows);
        std::fs::write(&p, format!("{}\n1,2,x,0,0,\n", DetectorRow::header())).unwrap();
        let e = format!("{:#}", read_rows::<DetectorRow>(&p).unwrap_err());
        assert!(e.contains("line 2") && e.contains("score"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
