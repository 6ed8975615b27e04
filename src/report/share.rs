//! The realised post-change share of each batch, from `share.csv` (DEER, its variants and the
//! timing control, under a schedule of changes): per group, the mean over seeds of the share of
//! draws that fell on transitions inserted after the true change step, in six equal windows of the
//! steps after the change (the check that the timing control got DEER's share: the two rows must
//! agree within the binomial noise of the draws).

use super::tables::{Table, csv_line};
use super::{Groups, RunData, show_window};
use crate::replay::ShareRow;

/// The windows after the change.
const WINDOWS: usize = 6;

/// Per window j of the run's steps after its first change, the share of its batches' draws after
/// the boundary (None for a window without rows).
pub(crate) fn shares(r: &RunData) -> Option<Vec<Option<f64>>> {
    let t = r.config.env.changes.first()?.at_step;
    let end = r.summary.env_steps;
    if r.share.is_empty() || end <= t {
        return None;
    }
    let w = (end - t).div_ceil(WINDOWS as u64).max(1);
    let mut sums = [(0u64, 0u64); WINDOWS];
    for row in r.share.iter().filter(|row| row.step > t) {
        let j = (((row.step - t - 1) / w) as usize).min(WINDOWS - 1);
        sums[j].0 += row.post as u64;
        sums[j].1 += row.batch as u64;
    }
    Some(
        sums.iter()
            .map(|&(p, n)| (n > 0).then(|| p as f64 / n as f64))
            .collect(),
    )
}

/// The table, or None when no run has a share log (a report of runs from before it existed stays
/// as it was).
pub fn table(groups: &Groups) -> Option<Table> {
    let show = show_window(groups);
    let mut t = Table {
        csv_header: "task,algo,group,seeds,window,share".into(),
        ..Table::default()
    };
    let mut header_windows: Option<u64> = None;
    for (k, runs) in groups {
        let per_run: Vec<Vec<Option<f64>>> = runs.iter().filter_map(shares).collect();
        if per_run.is_empty() {
            continue;
        }
        if header_windows.is_none() {
            let r = runs.iter().find(|r| !r.share.is_empty())?;
            let t0 = r.config.env.changes.first()?.at_step;
            header_windows = Some((r.summary.env_steps - t0).div_ceil(WINDOWS as u64));
        }
        let mut cells = vec![
            format!("{} / {}", k.task, k.algo),
            k.label(show),
            per_run.len().to_string(),
        ];
        for j in 0..WINDOWS {
            let v: Vec<f64> = per_run.iter().filter_map(|s| s[j]).collect();
            let mean = (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            cells.push(mean.map_or("-".into(), |m| format!("{:.1} %", 100.0 * m)));
            if let Some(m) = mean {
                let f = [
                    k.task.clone(),
                    k.algo.clone(),
                    k.label(show),
                    v.len().to_string(),
                    (j + 1).to_string(),
                ];
                let mut f = f.to_vec();
                f.push(format!("{m:.6}"));
                t.csv.push(csv_line(f));
            }
        }
        t.rows.push(cells);
    }
    let w = header_windows?;
    t.header = ["task / algo", "group", "seeds"].map(String::from).to_vec();
    let at = |n: u64| match n % 1000 {
        0 => format!("+{}k", n / 1000),
        _ => format!("+{n}"),
    };
    t.header.extend((1..=WINDOWS).map(|j| at(j as u64 * w)));
    t.notes.push(format!(
        "Share of each batch's draws on transitions inserted after the scheduled change step, mean over \
         seeds, in windows of {w} steps after the change (`share.csv`); the timing control replays \
         DEER's tree mass q as round(n q) draws, so its row and DEER's agree up to the rounding."
    ));
    Some(t)
}

/// A run's share log (empty when it has none).
pub(crate) fn read(dir: &std::path::Path) -> anyhow::Result<Vec<ShareRow>> {
    let p = dir.join(crate::run_dir::SHARE);
    match p.exists() {
        true => crate::csvio::read_rows(&p),
        false => Ok(Vec::new()),
    }
}
