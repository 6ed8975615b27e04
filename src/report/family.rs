//! `deer family REPORTS... --out DIR`: one pre-registered family spread over several reports (the
//! stages of a study, each reported on its own): the Table 4 rows each report gave a Holm p (its
//! part of the family), Holm-adjusted again over all of them together.

use std::path::{Path, PathBuf};

use super::table4::PairedCsv;
use super::tables::Table;
use anyhow::{Context, Result, bail};

/// One hypothesis of the family, with the report it came from.
struct Member {
    report: PathBuf,
    row: PairedCsv,
    p: f64,
}

/// The family table of `reports` (report folders, each with table4_paired_differences.csv).
pub fn family(reports: &[PathBuf]) -> Result<Table> {
    let mut members = Vec::new();
    let mut seen: Vec<(PathBuf, &PathBuf)> = Vec::new();
    for dir in reports {
        // one report named twice (or through a link) would count its hypotheses twice
        let real = std::fs::canonicalize(dir)
            .with_context(|| format!("{}: no such report folder (a `deer report --holm ...` output, holding table4_paired_differences.csv)", dir.display()))?;
        if let Some((_, first)) = seen.iter().find(|(r, _)| *r == real) {
            bail!(
                "{} is the report {} again: each stage's report counts once in a family",
                dir.display(),
                first.display()
            );
        }
        seen.push((real, dir));
        let of = members_of(dir)?;
        if of.is_empty() {
            bail!(
                "{}: its Table 4 has no Holm family (made without `deer report --holm ...`)",
                dir.display()
            );
        }
        members.extend(of);
    }
    let adjusted = super::stats::holm(&members.iter().map(|m| m.p).collect::<Vec<_>>());
    Ok(layout(&members, &adjusted))
}

/// The rows of one report's Table 4 that carry a Holm p.
fn members_of(dir: &Path) -> Result<Vec<Member>> {
    let path = dir.join("table4_paired_differences.csv");
    let text = crate::csvio::read_log(&path, "Table 4")?;
    let mut out = Vec::new();
    for (i, row) in csv::Reader::from_reader(text.as_bytes())
        .deserialize::<PairedCsv>()
        .enumerate()
    {
        let row = row.with_context(|| format!("{}, row {}", path.display(), i + 2))?;
        if row.holm_p.is_none() {
            continue;
        }
        let p = row
            .after_p
            .with_context(|| format!("{}, row {}: a family row without a p", path.display(), i + 2))?;
        for (what, v) in [("after_p", Some(p)), ("holm_p", row.holm_p)] {
            if let Some(v) = v.filter(|v| !(0.0..=1.0).contains(v)) {
                bail!(
                    "{}, row {}: {what} = {v} is not a p-value in [0, 1]",
                    path.display(),
                    i + 2
                );
            }
        }
        out.push(Member {
            report: dir.to_path_buf(),
            row,
            p,
        });
    }
    Ok(out)
}

fn layout(members: &[Member], adjusted: &[f64]) -> Table {
    let m = members.len();
    let mut t = Table {
        header: [
            "report",
            "setting",
            "difference",
            "seeds",
            "after: mean [95 % bootstrap CI]",
            "after: 95 % t CI",
            "sign-flip p",
            "Holm p (its report)",
            &format!("Holm p (family of {m})"),
            "early: mean [95 % CI]",
            "seeds better",
        ]
        .map(String::from)
        .to_vec(),
        csv_header: "report,task,algo,changes,sampler,baseline,seeds,after_mean,after_lo,after_hi,after_t_lo,after_t_hi,after_p,report_holm_p,family_holm_p,early_mean,early_lo,early_hi,better"
            .into(),
        ..Table::default()
    };
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for (mb, h) in members.iter().zip(adjusted) {
        let r = &mb.row;
        let name = mb
            .report
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        t.rows.push(vec![
            name.clone(),
            format!("{} / {} (changes {})", r.task, r.algo, r.changes),
            format!("{} - {}", r.sampler, r.baseline),
            r.seeds.to_string(),
            format!("{:+.0} [{:+.0}, {:+.0}]", r.after_mean, r.after_lo, r.after_hi),
            match (r.after_t_lo, r.after_t_hi) {
                (Some(lo), Some(hi)) => format!("[{lo:+.0}, {hi:+.0}]"),
                _ => "-".into(),
            },
            format!("{:.4}", mb.p),
            r.holm_p.map_or("-".into(), |h| format!("{h:.4}")),
            format!("{h:.4}"),
            format!("{:+.0} [{:+.0}, {:+.0}]", r.early_mean, r.early_lo, r.early_hi),
            format!("{}/{}", r.better, r.seeds),
        ]);
        t.csv.push(format!(
            "{name},{},{},{},{},{},{},{},{},{},{},{},{},{},{h},{},{},{},{}",
            r.task,
            r.algo,
            r.changes,
            r.sampler,
            r.baseline,
            r.seeds,
            r.after_mean,
            r.after_lo,
            r.after_hi,
            opt(r.after_t_lo),
            opt(r.after_t_hi),
            mb.p,
            opt(r.holm_p),
            r.early_mean,
            r.early_lo,
            r.early_hi,
            r.better
        ));
    }
    t.notes.push(format!(
        "The family: every row of these reports' Table 4 with a Holm p ({m} hypotheses), its sign-flip \
         p adjusted again by Holm's step-down over all of them together."
    ));
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(dir: &Path, rows: &[(&str, f64, Option<f64>)]) {
        std::fs::create_dir_all(dir).unwrap();
        let mut s = String::from(
            "task,algo,total_steps,changes,sampler,baseline,seeds,after_mean,after_lo,after_hi,early_mean,early_lo,early_hi,better,after_t_lo,after_t_hi,after_p,pairs_80,holm_p\n",
        );
        for (base, p, h) in rows {
            s.push_str(&format!(
                "t,sac,10,1:1:2,deer,{base},10,5,1,9,2,1,3,8,0.5,9.5,{p},4,{}\n",
                h.map_or(String::new(), |h| h.to_string())
            ));
        }
        std::fs::write(dir.join("table4_paired_differences.csv"), s).unwrap();
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("deer-family-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn the_family_is_the_rows_with_a_holm_p_adjusted_together() {
        let tmp = scratch("two");
        let (a, b) = (tmp.join("a"), tmp.join("b"));
        report(
            &a,
            &[
                ("per", 0.01, Some(0.02)),
                ("uniform", 0.001, None),
                ("deer-flat", 0.02, Some(0.02)),
            ],
        );
        report(&b, &[("per", 0.04, Some(0.04))]);
        let t = family(&[a, b]).unwrap();
        // three members (uniform is outside the family); Holm over 0.01, 0.02, 0.04:
        // 3 x 0.01 = 0.03, max(0.03, 2 x 0.02) = 0.04, max(0.04, 1 x 0.04) = 0.04
        let got: Vec<(&str, &str)> = t.rows.iter().map(|r| (r[2].as_str(), r[8].as_str())).collect();
        assert_eq!(
            got,
            [
                ("deer - per", "0.0300"),
                ("deer - deer-flat", "0.0400"),
                ("deer - per", "0.0400")
            ]
        );
        assert!(t.header[8].contains("family of 3"));
        let _ = std::fs::remove_dir_all(&tmp);
    }

    #[test]
    fn a_report_without_a_family_is_an_error_naming_the_command() {
        let tmp = scratch("none");
        report(&tmp, &[("uniform", 0.01, None)]);
        let e = family(std::slice::from_ref(&tmp)).unwrap_err().to_string();
        assert!(e.contains("--holm"), "{e}");
        let e = family(&[tmp.join("missing")]).unwrap_err();
        assert!(
            format!("{e:#}").contains("table4_paired_differences.csv"),
            "{e:#}"
        );
        let _ = std::fs::remove_dir_all(&tmp);
    }
}
