//! Table 1 (convergence: the average return of the last 100 training episodes, mean +- std over
//! seeds) and Table 2 (wall time per env step by component), as Markdown and CSV.

use std::path::Path;

use anyhow::Result;

use super::{GroupKey, Groups, RunData, mean_std};
use crate::train::summary::{Summary, TimeSplit};

/// A table: Markdown cells and the CSV rows behind them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
    pub csv_header: String,
    pub csv: Vec<String>,
    pub notes: Vec<String>,
}

impl Table {
    pub fn markdown(&self) -> String {
        if self.rows.is_empty() {
            return "(no finished runs)\n".into();
        }
        let mut s = format!(
            "| {} |\n|{}\n",
            self.header.join(" | "),
            "---|".repeat(self.header.len())
        );
        for r in &self.rows {
            s.push_str(&format!("| {} |\n", r.join(" | ")));
        }
        for n in &self.notes {
            s.push_str(&format!("\n{n}\n"));
        }
        s
    }
}

/// One CSV line from its fields, quoted where a field needs it (a comma, a quote, a line break: a
/// list-valued setting such as `agent.hidden=[64,64]`), as the csv crate writes; the fields of the
/// study's reports need none, so their bytes are what they were.
pub fn csv_line<S: AsRef<str>>(fields: impl IntoIterator<Item = S>) -> String {
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    let fields: Vec<String> = fields.into_iter().map(|f| f.as_ref().to_string()).collect();
    w.write_record(&fields).expect("an in-memory writer");
    let bytes = w.into_inner().expect("an in-memory writer");
    String::from_utf8(bytes)
        .expect("UTF-8 fields")
        .trim_end_matches('\n')
        .to_string()
}

pub fn write(out: &Path, name: &str, t: &Table) -> Result<()> {
    std::fs::write(out.join(format!("{name}.md")), t.markdown())?;
    let mut csv = format!("{}\n", t.csv_header);
    for l in &t.csv {
        csv.push_str(l);
        csv.push('\n');
    }
    std::fs::write(out.join(format!("{name}.csv")), csv)?;
    Ok(())
}

/// Column order: the baselines, DEER, its ablations (then by window, then knob variants).
pub(crate) fn label_rank(k: &GroupKey) -> (usize, Option<usize>, String) {
    let all = crate::replay::SamplerKind::ALL;
    (
        all.iter()
            .position(|o| o.name() == k.sampler)
            .unwrap_or(all.len()),
        k.window,
        k.variant.clone(),
    )
}

/// The average return of a run's last `n` training episodes (all of them if it has fewer).
pub(crate) fn last_mean(r: &RunData, n: usize) -> f64 {
    let k = r.episodes.len().min(n);
    r.episodes[r.episodes.len() - k..]
        .iter()
        .map(|e| e.1)
        .sum::<f64>()
        / k as f64
}

/// A row of a wide table: the task and algorithm, plus the budget and schedule when one
/// (task, algo) has several.
fn row_name(k: &GroupKey, rows: &[GroupKey]) -> String {
    if rows
        .iter()
        .filter(|o| o.task == k.task && o.algo == k.algo)
        .count()
        > 1
    {
        format!(
            "{} / {} (T={}, changes {})",
            k.task, k.algo, k.total_steps, k.schedule
        )
    } else {
        format!("{} / {}", k.task, k.algo)
    }
}

/// Table 1: rows task / algorithm, columns samplers; mean +- sample std over seeds of each seed's
/// average return over its last 100 training episodes; the best mean of a row in bold.
pub fn convergence(groups: &Groups) -> Table {
    let show = super::show_window(groups);
    let mut rows: Vec<GroupKey> = groups.keys().map(GroupKey::setting).collect();
    rows.sort();
    rows.dedup();
    // columns: (sampler, window) in rank order
    let mut cols: Vec<GroupKey> = groups
        .keys()
        .map(|k| GroupKey {
            sampler: k.sampler.clone(),
            window: k.window,
            variant: k.variant.clone(),
            named: k.named.clone(),
            ..GroupKey::default()
        })
        .collect();
    cols.sort_by_key(label_rank);
    cols.dedup();
    let mut t = Table {
        header: std::iter::once("task / algo".to_string())
            .chain(cols.iter().map(|c| c.label(show)))
            .collect(),
        csv_header: "task,algo,total_steps,changes,sampler,window,variant,seeds,mean,std,per_seed".into(),
        ..Table::default()
    };
    let mut short = false;
    for r in &rows {
        let mut cells = vec![row_name(r, &rows)];
        let mut stats = Vec::new();
        for c in &cols {
            let key = GroupKey {
                sampler: c.sampler.clone(),
                window: c.window,
                variant: c.variant.clone(),
                named: c.named.clone(),
                ..r.clone()
            };
            match groups.get(&key) {
                Some(runs) => {
                    let per: Vec<f64> = runs.iter().map(|x| last_mean(x, 100)).collect();
                    let few = runs.iter().any(|x| x.episodes.len() < 100);
                    short |= few;
                    let (m, s) = mean_std(&per);
                    t.csv.push(csv_line([
                        r.task.clone(),
                        r.algo.clone(),
                        r.total_steps.to_string(),
                        r.schedule.clone(),
                        c.sampler.clone(),
                        c.window.map_or(String::new(), |w| w.to_string()),
                        c.variant.clone(),
                        runs.len().to_string(),
                        m.to_string(),
                        s.to_string(),
                        per.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(";"),
                    ]));
                    stats.push(Some((m, s, runs.len(), few)));
                }
                None => stats.push(None),
            }
        }
        let best = stats
            .iter()
            .flatten()
            .map(|s| s.0)
            .fold(f64::NEG_INFINITY, f64::max);
        for s in &stats {
            cells.push(match s {
                Some((m, sd, n, few)) => {
                    let body = format!("{m:.1} ± {sd:.1} (n={n}){}", if *few { "†" } else { "" });
                    if *m == best && stats.iter().flatten().count() > 1 {
                        format!("**{body}**")
                    } else {
                        body
                    }
                }
                None => "-".into(),
            });
        }
        t.rows.push(cells);
    }
    if short {
        t.notes
            .push("† a seed had fewer than 100 training episodes: its average is over all of them.".into());
    }
    t.notes.push(
        "n = seeds; std is the sample standard deviation over seeds; bold: the best mean of the row.".into(),
    );
    t
}

/// Table 2: per group, the mean over seeds of each component's wall time per env step (ms), from
/// summary.json's `time_s` and `wall_s` (every segment of a resumed run) over its env steps.
pub(crate) fn time_per_step(groups: &Groups) -> Table {
    type Part = fn(&TimeSplit) -> f64;
    const PARTS: [(&str, &str, Part); 7] = [
        ("env", "env", |t| t.env),
        ("sample_and_priorities", "sample + priorities", |t| {
            t.sample_and_priorities
        }),
        ("update", "update", |t| t.update),
        ("deer_detector", "detector", |t| t.deer_detector),
        ("deer_batch_priorities", "DEER batch priorities", |t| {
            t.deer_batch_priorities
        }),
        ("deer_sweeps", "DEER sweeps", |t| t.deer_sweeps),
        ("deer_leaves", "DEER leaf updates", |t| t.deer_leaves),
    ];
    let mut t = Table {
        header: ["task / algo", "sampler"]
            .iter()
            .map(|s| s.to_string())
            .chain(PARTS.iter().map(|p| p.1.to_string()))
            .chain(["total wall".to_string(), "DEER share".to_string()])
            .collect(),
        csv_header: format!(
            "task,algo,total_steps,changes,sampler,window,variant,seeds,{},wall",
            PARTS
                .iter()
                .map(|p| format!("{}_ms", p.0))
                .collect::<Vec<_>>()
                .join(",")
        ),
        ..Table::default()
    };
    let show = super::show_window(groups);
    let mut keys: Vec<&GroupKey> = groups.keys().collect();
    keys.sort_by_key(|k| (k.task.clone(), k.algo.clone(), label_rank(k)));
    let settings: Vec<GroupKey> = keys.iter().map(|k| k.setting()).collect();
    for k in keys {
        let runs = &groups[k];
        let per_step = |r: &RunData, f: &dyn Fn(&Summary) -> f64| -> Option<f64> {
            let steps = Some(r.summary.env_steps as f64).filter(|s| *s > 0.0)?;
            Some(f(&r.summary) / steps * 1e3)
        };
        let mean_of = |f: &dyn Fn(&Summary) -> f64| -> Option<f64> {
            let v: Option<Vec<f64>> = runs.iter().map(|r| per_step(r, f)).collect();
            v.map(|v| mean_std(&v).0)
        };
        let parts: Vec<Option<f64>> = PARTS
            .iter()
            .map(|(_, _, part)| mean_of(&|s: &Summary| part(&s.time_s)))
            .collect();
        let wall = mean_of(&|s: &Summary| s.wall_s);
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let deer = parts[3..].iter().flatten().sum::<f64>();
        let share = match (k.window.is_some(), wall) {
            (true, Some(w)) if w > 0.0 => format!("{:.1} %", 100.0 * deer / w),
            _ => "-".into(),
        };
        let mut cells = vec![row_name(k, &settings), k.label(show)];
        cells.extend(parts.iter().map(|v| fmt(*v)));
        cells.push(fmt(wall));
        cells.push(share);
        t.rows.push(cells);
        let mut f = vec![
            k.task.clone(),
            k.algo.clone(),
            k.total_steps.to_string(),
            k.schedule.clone(),
            k.sampler.clone(),
            k.window.map_or(String::new(), |w| w.to_string()),
            k.variant.clone(),
            runs.len().to_string(),
        ];
        f.extend(parts.iter().map(|v| v.map_or(String::new(), |v| v.to_string())));
        f.push(wall.map_or(String::new(), |v| v.to_string()));
        t.csv.push(csv_line(f));
    }
    t.notes.push(
        "ms per env step over the whole run (every segment of a resumed run); DEER share = (detector + \
         batch priorities + sweeps + leaf updates) / wall."
            .into(),
    );
    t
}
