//! Table 4's CSV (`table4_paired_differences.csv`): one type for its columns, written by the report
//! (`adaptation::paired_table`) and read back by `deer family`, so the schema is in one place. Numbers
//! are written as Rust prints them (`Display`, as the report always has), an absent one as an empty
//! field; the tail columns (the t interval, p, the pairs for 80 % power, Holm's p) are optional,
//! so the older reports that have none still read.

use serde::{Deserialize, Serialize, Serializer};

/// One row of Table 4's CSV, its columns in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct PairedCsv {
    pub task: String,
    pub algo: String,
    pub total_steps: u64,
    pub changes: String,
    pub sampler: String,
    pub baseline: String,
    pub seeds: usize,
    #[serde(serialize_with = "shown")]
    pub after_mean: f64,
    #[serde(serialize_with = "shown")]
    pub after_lo: f64,
    #[serde(serialize_with = "shown")]
    pub after_hi: f64,
    #[serde(serialize_with = "shown")]
    pub early_mean: f64,
    #[serde(serialize_with = "shown")]
    pub early_lo: f64,
    #[serde(serialize_with = "shown")]
    pub early_hi: f64,
    pub better: usize,
    #[serde(default, serialize_with = "shown_opt")]
    pub after_t_lo: Option<f64>,
    #[serde(default, serialize_with = "shown_opt")]
    pub after_t_hi: Option<f64>,
    #[serde(default, serialize_with = "shown_opt")]
    pub after_p: Option<f64>,
    #[serde(default)]
    pub pairs_80: Option<u64>,
    #[serde(default, serialize_with = "shown_opt")]
    pub holm_p: Option<f64>,
}

fn shown<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

fn shown_opt<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => s.collect_str(v),
        None => s.serialize_str(""),
    }
}

/// The CSV header and one line per row, as the csv crate writes them (quoting included).
pub(crate) fn lines(rows: &[PairedCsv]) -> (String, Vec<String>) {
    if rows.is_empty() {
        // the header alone: the csv crate writes it before the first record only
        return (HEADER.to_string(), Vec::new());
    }
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    for r in rows {
        w.serialize(r).expect("an in-memory writer");
    }
    let text = String::from_utf8(w.into_inner().expect("an in-memory writer")).expect("UTF-8 fields");
    let mut it = text.lines().map(str::to_string);
    let header = it.next().expect("a header line");
    (header, it.collect())
}

/// The header, for a table with no rows.
const HEADER: &str = "task,algo,total_steps,changes,sampler,baseline,seeds,after_mean,after_lo,after_hi,\
early_mean,early_lo,early_hi,better,after_t_lo,after_t_hi,after_p,pairs_80,holm_p";

#[cfg(test)]
mod tests {
    use super::*;

    fn row() -> PairedCsv {
        PairedCsv {
            task: "hopper-v4".into(),
            algo: "sac".into(),
            total_steps: 30000,
            changes: "225000:0.6:1".into(),
            sampler: "deer [alpha=0.4;hidden=[64,64]]".into(),
            baseline: "per".into(),
            seeds: 10,
            after_mean: 100.0,
            after_lo: -0.5,
            after_hi: 1e-7,
            early_mean: 3.25,
            early_lo: 1.0,
            early_hi: 5.0,
            better: 7,
            after_t_lo: Some(-1.5),
            after_t_hi: None,
            after_p: Some(0.0123),
            pairs_80: Some(9),
            holm_p: None,
        }
    }

    #[test]
    fn the_header_is_the_fields_and_numbers_print_as_rust_prints_them() {
        let (h, l) = lines(&[row()]);
        assert_eq!(h, HEADER);
        assert_eq!(
            l,
            [
                "hopper-v4,sac,30000,225000:0.6:1,\"deer [alpha=0.4;hidden=[64,64]]\",per,10,100,-0.5,0.0000001,3.25,1,5,7,-1.5,,0.0123,9,"
            ]
        );
        assert_eq!(lines(&[]).0, HEADER);
    }

    #[test]
    fn a_row_reads_back_as_written_and_an_older_short_row_reads_too() {
        let (h, l) = lines(&[row()]);
        let text = format!("{h}\n{}\n", l[0]);
        let back: Vec<PairedCsv> = csv::Reader::from_reader(text.as_bytes())
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(back, [row()]);
        let short = "task,algo,total_steps,changes,sampler,baseline,seeds,after_mean,after_lo,after_hi,early_mean,early_lo,early_hi,better\n\
                     ant-v4,td3,10,-,uniform,per,3,1,0,2,1,0,2,2\n";
        let back: PairedCsv = csv::Reader::from_reader(short.as_bytes())
            .deserialize()
            .next()
            .unwrap()
            .unwrap();
        assert_eq!((back.after_p, back.holm_p, back.pairs_80), (None, None, None));
    }
}
