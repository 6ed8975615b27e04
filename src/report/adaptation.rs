//! Adaptation after a physics change (Tables 3 and 4): the paper's question is how fast an agent
//! recovers once the dynamics change, so these measure the return around the first change of each
//! run rather than at the end.
//!
//! The return curve is per step: each env step counts the return of the episode it belongs to, so
//! a window's mean is the episodes' returns weighted by how many of their steps fall in it (many
//! short failing episodes weigh what their steps weigh, not one each). With T the change step, E the
//! run's end and W = (E - T) / 4: `before` is the mean over (T - W, T] of the episodes that ended by
//! T (the one running at the change is partly the new physics'), `early` over (T, T + W],
//! `after` over (T, E], `final` over (E - W, E]; `recovery` is the steps from T to the end of the
//! first episode that began after T and whose return reaches 90 % of `before` (censored at E - T
//! when none does).
//! Intervals are 95 % percentile bootstraps over seeds (10 000 resamples, fixed seed); the IQM is
//! the mean of the middle half of the seeds. Table 4 pairs runs of one setting by seed (branches of
//! one trunk share everything before the change) and bootstraps the mean difference.

use super::tables::{Table, label_rank};
use super::{GroupKey, Groups, RunData};
use crate::replay::SamplerKind;
use crate::rng::Rng;

/// What one run did around its first physics change.
#[derive(Clone, Debug, PartialEq)]
pub struct RunAdaptation {
    pub seed: u64,
    pub before: f64,
    pub early: f64,
    pub after: f64,
    pub last: f64,
    /// Steps from the change to the end of the first episode begun after it at 90 % of `before`.
    pub recovery: Option<u64>,
    /// E - T, the recovery's censoring point.
    pub horizon: u64,
    /// DEER runs: the first declared change point in [T - m, T + 2m], minus T.
    pub declared: Option<i64>,
}

/// The per-step mean return over the global steps (a, b]: episode i spans (end - length x copies,
/// end] and weighs by its overlap with the window; with `ended_by`, only episodes that ended by
/// then count. None when no episode overlaps it.
pub(crate) fn window_mean(r: &RunData, a: u64, b: u64, ended_by: Option<u64>) -> Option<f64> {
    let copies = r.config.env.num_envs as u64;
    let (mut sum, mut weight) = (0.0, 0.0);
    for (&(end, ret), &len) in r.episodes.iter().zip(&r.lengths) {
        if ended_by.is_some_and(|t| end > t) {
            continue;
        }
        let start = end.saturating_sub(len * copies);
        let overlap = end.min(b).saturating_sub(start.max(a));
        if overlap > 0 {
            sum += ret * overlap as f64;
            weight += overlap as f64;
        }
    }
    (weight > 0.0).then(|| sum / weight)
}

/// The run's adaptation around its first scheduled change (None without one, or when a window
/// holds no episode).
pub(crate) fn of_run(r: &RunData) -> Option<RunAdaptation> {
    // T: where the physics actually switched (the summary's first transition under the new phase),
    // which with apply = boundary is later than the scheduled step
    let scheduled = r.config.env.changes.first()?.at_step;
    let t = r
        .summary
        .physics_switches
        .first()
        .map_or(scheduled, |s| s.first.saturating_sub(1).max(scheduled));
    let end = r.summary.env_steps;
    if end <= t {
        return None;
    }
    let w = ((end - t) / 4).max(1);
    // the episode running at the change is partly the new physics': not part of `before`
    let before = window_mean(r, t.saturating_sub(w), t, Some(t))?;
    // only an episode lived wholly under the new physics counts: the one running at the change
    // carries the old physics' return
    let copies = r.config.env.num_envs as u64;
    let recovery = r
        .episodes
        .iter()
        .zip(&r.lengths)
        .find(|&(&(end, ret), &len)| end.saturating_sub(len * copies) >= t && ret >= 0.9 * before)
        .map(|(e, _)| e.0 - t);
    Some(RunAdaptation {
        seed: r.seed,
        before,
        early: window_mean(r, t, t + w, None)?,
        after: window_mean(r, t, end, None)?,
        last: window_mean(r, end - w, end, None)?,
        recovery,
        horizon: end - t,
        declared: r.config.replay.sampler.is_deer().then_some(()).and_then(|_| {
            let m = r.config.replay.deer.detector.window as u64;
            let c = *r.declared.iter().find(|&&c| c + m >= t && c <= t + 2 * m)?;
            Some(c as i64 - t as i64)
        }),
    })
}

/// Mean and 95 % percentile bootstrap interval of the mean (10 000 resamples).
pub(crate) fn bootstrap_mean(v: &[f64], seed: u64) -> (f64, f64, f64) {
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, mean, mean);
    }
    let mut rng = Rng::new(seed, 0xB007);
    let mut means: Vec<f64> = (0..10_000)
        .map(|_| (0..n).map(|_| v[rng.below(n as u64) as usize]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    (mean, means[249], means[9749])
}

/// Interquartile mean: the mean of the middle half (the lowest and highest n / 4 left out).
pub(crate) fn iqm(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = s.len() / 4;
    let mid = &s[k..s.len() - k];
    mid.iter().sum::<f64>() / mid.len() as f64
}

fn median(v: &mut [u64]) -> f64 {
    v.sort_unstable();
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2] as f64
    } else {
        (v[n / 2 - 1] + v[n / 2]) as f64 / 2.0
    }
}

fn groups_with_changes(groups: &Groups) -> Vec<(&GroupKey, Vec<RunAdaptation>)> {
    let mut out: Vec<(&GroupKey, Vec<RunAdaptation>)> = groups
        .iter()
        .filter(|(k, _)| !k.schedule.is_empty())
        .map(|(k, runs)| (k, runs.iter().filter_map(of_run).collect::<Vec<_>>()))
        .filter(|(_, a)| !a.is_empty())
        .collect();
    out.sort_by_key(|(k, _)| (k.setting(), label_rank(k)));
    out
}

fn declared_cell(k: &GroupKey, runs: &[RunAdaptation]) -> String {
    if k.window.is_none() {
        return "-".into();
    }
    let mut d: Vec<i64> = runs.iter().filter_map(|a| a.declared).collect();
    d.sort_unstable();
    match d.len() {
        0 => format!("0/{}", runs.len()),
        n => format!("{n}/{} ({:+})", runs.len(), d[n / 2]),
    }
}

fn ci(m: (f64, f64, f64)) -> String {
    format!("{:.0} [{:.0}, {:.0}]", m.0, m.1, m.2)
}

/// Table 3: per setting and sampler, the seeds' adaptation figures.
pub fn table(groups: &Groups) -> Table {
    let show = super::show_window(groups);
    let mut t = Table {
        header: [
            "setting", "sampler", "n", "before", "early", "after (mean [95 % CI])", "after IQM", "final",
            "recovered", "median steps to 90 %", "declared within 2m (median change point - T)",
        ]
        .map(String::from)
        .to_vec(),
        csv_header: "task,algo,total_steps,changes,sampler,window,variant,seed,before,early,after,final,recovery_steps,horizon,declared_offset"
            .into(),
        ..Table::default()
    };
    for (k, runs) in groups_with_changes(groups) {
        let col = |f: fn(&RunAdaptation) -> f64| runs.iter().map(f).collect::<Vec<f64>>();
        let after = col(|a| a.after);
        let mut steps: Vec<u64> = runs.iter().map(|a| a.recovery.unwrap_or(a.horizon)).collect();
        let recovered = runs.iter().filter(|a| a.recovery.is_some()).count();
        let med = median(&mut steps);
        t.rows.push(vec![
            format!("{} / {} (changes {})", k.task, k.algo, k.schedule),
            k.label(show),
            runs.len().to_string(),
            ci(bootstrap_mean(&col(|a| a.before), 1)),
            ci(bootstrap_mean(&col(|a| a.early), 2)),
            ci(bootstrap_mean(&after, 3)),
            format!("{:.0}", iqm(&after)),
            ci(bootstrap_mean(&col(|a| a.last), 4)),
            format!("{recovered}/{}", runs.len()),
            if recovered * 2 > runs.len() {
                format!("{med:.0}")
            } else {
                format!("> {med:.0}")
            },
            declared_cell(k, &runs),
        ]);
        for a in &runs {
            t.csv.push(super::tables::csv_line([
                k.task.clone(),
                k.algo.clone(),
                k.total_steps.to_string(),
                k.schedule.clone(),
                k.sampler.clone(),
                k.window.map_or(String::new(), |w| w.to_string()),
                k.variant.clone(),
                a.seed.to_string(),
                a.before.to_string(),
                a.early.to_string(),
                a.after.to_string(),
                a.last.to_string(),
                a.recovery.map_or(String::new(), |r| r.to_string()),
                a.horizon.to_string(),
                a.declared.map_or(String::new(), |d| d.to_string()),
            ]));
        }
    }
    t.notes.push(
        "Per-step returns (each step counts its episode's return). T: the first change, E: the end, \
         W = (E - T) / 4. before: (T - W, T], episodes ended by T; early: (T, T + W]; after: (T, E]; final: (E - W, E]. \
         recovered: seeds with an episode begun after T at 90 % of before; steps to 90 % counts a seed that never \
         recovered at E - T (\"> \" when half or more did not). declared: DEER runs with a change point \
         in [T - m, T + 2m] (T: where the physics switched). Intervals: 95 % bootstrap over seeds."
            .into(),
    );
    t
}

/// Which differences Table 4 shows: DEER (and each ablation) minus every baseline sampler, DEER minus
/// each ablation, a knob's variant (`GroupKey::variant`) minus the same sampler at the defaults, and
/// a DEER variant minus each baseline with the same knob and at the defaults. A baseline that is the
/// only group of its sampler in the setting (`alone`: one chosen setting per sampler, as in a
/// held-out confirmation) is compared with every DEER group, whatever its variant; and where the
/// setting holds one group of DEER itself (a confirmatory study's arms), DEER minus every other group.
fn compared(k: &GroupKey, b: &GroupKey, alone: bool, lone_deer: bool) -> bool {
    // a confirmation (one DEER group in the setting, every arm at its own setting): DEER minus
    // every other arm, whatever its variant
    if lone_deer && k.kind() == SamplerKind::Deer && b != k {
        return true;
    }
    let deer_vs_alone_baseline = k.window.is_some() && b.window.is_none() && alone;
    if !k.variant.is_empty() {
        let same_sampler = b.sampler == k.sampler && b.window == k.window && b.variant.is_empty();
        // a DEER variant also against each baseline run with the same knob, and as users run it
        let baseline = k.window.is_some() && b.window.is_none();
        let same_knob = baseline && b.variant == k.variant;
        let at_defaults = baseline && b.variant.is_empty();
        return same_sampler || same_knob || at_defaults || deer_vs_alone_baseline;
    }
    deer_vs_alone_baseline
        || (k.window.is_some()
            && b.variant.is_empty()
            && (b.window.is_none() || (k.kind() == SamplerKind::Deer && b.kind() != SamplerKind::Deer)))
}

/// The per-seed differences of `runs` minus `base`, paired by seed (seeds in only one are left out):
/// on `after` and on `early`.
fn paired(runs: &[RunAdaptation], base: &[RunAdaptation]) -> (Vec<f64>, Vec<f64>) {
    runs.iter()
        .filter_map(|a| {
            base.iter()
                .find(|x| x.seed == a.seed)
                .map(|x| (a.after - x.after, a.early - x.early))
        })
        .unzip()
}

/// One row of Table 4 before its Holm p is known.
struct PairedRow {
    cells: Vec<String>,
    /// Its CSV row (the Holm column set by the layout).
    csv: super::table4::PairedCsv,
    p: Option<f64>,
    in_family: bool,
}

/// Table 4: the differences `compared` picks, seed by seed, on `after` (bootstrap and Student's t
/// intervals, the exact sign-flip p) and on `early`; with a family (`holm`: DEER minus every group
/// of these samplers), each of its rows' Holm-adjusted p.
/// `pairs`: further members of the family, each a Table 4 difference as its column prints it
/// (`A - B`, the groups' labels); one that names no row is refused, listing the rows.
pub(crate) fn paired_table(groups: &Groups, holm: &[SamplerKind], pairs: &[String]) -> anyhow::Result<Table> {
    let show = super::show_window(groups);
    let all = groups_with_changes(groups);
    let mut rows = Vec::new();
    for (k, runs) in &all {
        let in_setting = |b: &GroupKey, f: &dyn Fn(&GroupKey) -> bool| {
            all.iter()
                .filter(|(o, _)| o.setting() == b.setting() && f(o))
                .count()
        };
        let alone = |b: &GroupKey| in_setting(b, &|o| o.sampler == b.sampler) == 1;
        let lone_deer = in_setting(k, &|o| o.kind() == SamplerKind::Deer) == 1;
        for (b, base) in all
            .iter()
            .filter(|(b, _)| b.setting() == k.setting() && compared(k, b, alone(b), lone_deer))
        {
            let (d_after, d_early) = paired(runs, base);
            if d_after.is_empty() {
                continue;
            }
            let named = pairs.contains(&format!("{} - {}", k.label(show), b.label(show)));
            let in_family = named || (k.kind() == SamplerKind::Deer && holm.contains(&b.kind()));
            rows.push(paired_row(k, b, show, &d_after, &d_early, in_family));
        }
    }
    if let Some(p) = pairs.iter().find(|p| !rows.iter().any(|r| &r.cells[1] == *p)) {
        let mut have: Vec<&str> = rows.iter().map(|r| r.cells[1].as_str()).collect();
        have.sort();
        have.dedup();
        anyhow::bail!(
            "--pair '{p}': no such difference in Table 4 (its rows: {})",
            have.join("; ")
        );
    }
    let family: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].in_family && rows[i].p.is_some())
        .collect();
    let adjusted = super::stats::holm(&family.iter().map(|&i| rows[i].p.unwrap()).collect::<Vec<_>>());
    let mut holm_of = vec![None; rows.len()];
    for (&i, a) in family.iter().zip(adjusted) {
        holm_of[i] = Some(a);
    }
    Ok(paired_layout(
        rows,
        holm_of,
        !holm.is_empty() || !pairs.is_empty(),
    ))
}

fn paired_row(
    k: &GroupKey,
    b: &GroupKey,
    show: bool,
    d_after: &[f64],
    d_early: &[f64],
    in_family: bool,
) -> PairedRow {
    let (am, al, ah) = bootstrap_mean(d_after, 5);
    let (em, el, eh) = bootstrap_mean(d_early, 6);
    let t = super::stats::paired_t_interval(d_after);
    let p = super::stats::sign_flip_p(d_after);
    let power = super::stats::pairs_for_power(d_after);
    let better = d_after.iter().filter(|d| **d > 0.0).count();
    let n = d_after.len();
    PairedRow {
        cells: vec![
            format!("{} / {} (changes {})", k.task, k.algo, k.schedule),
            format!("{} - {}", k.label(show), b.label(show)),
            n.to_string(),
            format!("{am:+.0} [{al:+.0}, {ah:+.0}]"),
            t.map_or("-".into(), |(lo, hi)| format!("[{lo:+.0}, {hi:+.0}]")),
            p.map_or("-".into(), |p| format!("{p:.4}")),
            power.map_or("-".into(), |n| n.to_string()),
            format!("{em:+.0} [{el:+.0}, {eh:+.0}]"),
            format!("{better}/{n}"),
        ],
        csv: super::table4::PairedCsv {
            task: k.task.clone(),
            algo: k.algo.clone(),
            total_steps: k.total_steps,
            changes: k.schedule.clone(),
            sampler: k.label(show),
            baseline: b.label(show),
            seeds: n,
            after_mean: am,
            after_lo: al,
            after_hi: ah,
            early_mean: em,
            early_lo: el,
            early_hi: eh,
            better,
            after_t_lo: t.map(|t| t.0),
            after_t_hi: t.map(|t| t.1),
            after_p: p,
            pairs_80: power,
            holm_p: None,
        },
        p,
        in_family,
    }
}

/// Table 4's header, rows and notes (a Holm column when a family was asked for).
fn paired_layout(rows: Vec<PairedRow>, holm_of: Vec<Option<f64>>, with_holm: bool) -> Table {
    let mut header: Vec<String> = [
        "setting",
        "difference",
        "seeds",
        "after: mean [95 % bootstrap CI]",
        "after: 95 % t CI",
        "after: sign-flip p",
        "pairs for 80 % power",
        "early: mean [95 % CI]",
        "seeds better (after)",
    ]
    .map(String::from)
    .to_vec();
    if with_holm {
        header.push("Holm p (family)".into());
    }
    let mut t = Table {
        header,
        ..Table::default()
    };
    let mut csv = Vec::new();
    for (mut r, h) in rows.into_iter().zip(holm_of) {
        if with_holm {
            r.cells.push(h.map_or("-".into(), |h| format!("{h:.4}")));
        }
        t.rows.push(r.cells);
        csv.push(super::table4::PairedCsv { holm_p: h, ..r.csv });
    }
    (t.csv_header, t.csv) = super::table4::lines(&csv);
    t.notes.push(
        "Pairs: runs of one setting with the same seed. An interval that excludes 0 is a difference at \
         the 95 % level (bootstrap over seeds, or Student's t on the paired differences); one that \
         contains 0 is no evidence either way. p: the two-sided exact sign-flip test of the paired \
         differences (all 2^n sign assignments). Pairs for 80 % power: the seeds a paired t test would \
         need to find a true difference of the observed size (two-sided 5 %). Holm: the step-down \
         adjustment over the family's rows."
            .into(),
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_drops_the_outer_quarters() {
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0, 100.0, 5.0, 6.0, 7.0]), 4.5);
        assert_eq!(iqm(&[3.0]), 3.0);
    }

    #[test]
    fn bootstrap_interval_holds_the_mean_and_is_exact_for_constants() {
        assert_eq!(bootstrap_mean(&[2.0; 5], 0), (2.0, 2.0, 2.0));
        let v: Vec<f64> = (0..10).map(f64::from).collect();
        let (m, lo, hi) = bootstrap_mean(&v, 0);
        assert_eq!(m, 4.5);
        // the mean of 10 draws from 0..9 has sd 2.87 / sqrt(10) = 0.91: the interval is about +-1.8
        assert!(lo < m && m < hi && (hi - lo - 3.6).abs() < 0.6, "{lo} {hi}");
    }
}
