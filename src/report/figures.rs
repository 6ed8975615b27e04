//! The paper's figures as PNG (plotters): learning curves (Fig. 3), ablations (Fig. 4), the detector's
//! score trace (Fig. 5), window sizes (Fig. 6) and pre/post-change priority histograms (Fig. 7).

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::tables::label_rank;
use super::{GroupKey, Groups, RunData, mean_std};
use crate::replay::{Family, SamplerKind};

/// Learning-curve resolution: returns are averaged in this many equal bins of env steps.
pub const BINS: usize = 40;

/// What was drawn: (file, title, note), and what was not, with why.
#[derive(Debug, Default)]
pub struct Drawn {
    pub drawn: Vec<(String, String, String)>,
    pub not_drawn: Vec<String>,
    /// Runs a drawn figure could not use, each with why (the report names them, never drops them).
    pub left_out: Vec<String>,
}

/// Register a TrueType font for plotters (ab_glyph needs one): `DEER_FONT`, else DejaVu Sans from
/// Debian's fonts-dejavu-core.
fn font() -> Result<()> {
    static DONE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let candidates: Vec<std::path::PathBuf> = std::env::var_os("DEER_FONT")
            .map(Into::into)
            .into_iter()
            .chain(
                [
                    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                    "/usr/share/fonts/TTF/DejaVuSans.ttf",
                    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                ]
                .map(Into::into),
            )
            .collect();
        let path = candidates.iter().find(|p| p.is_file()).ok_or_else(|| {
            "no TrueType font for the figures: install Debian's fonts-dejavu-core or set DEER_FONT to a .ttf"
                .to_string()
        })?;
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            Box::leak(bytes.into_boxed_slice()),
        )
        .map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// Write `text` into the top left of an RGB frame (`width` x `height`), white on a dark band.
pub(crate) fn label_frame(rgb: &mut [u8], width: usize, height: usize, text: &str) -> Result<()> {
    font()?;
    let root = BitMapBackend::with_buffer(rgb, (width as u32, height as u32)).into_drawing_area();
    let band = (width as i32, 22.min(height as i32));
    root.draw(&Rectangle::new(
        [(0, 0), band],
        RGBColor(20, 20, 20).mix(0.7).filled(),
    ))
    .map_err(|e| anyhow!("{e:?}"))?;
    root.draw(&Text::new(
        text.to_string(),
        (6, 4),
        ("sans-serif", 14).into_font().color(&WHITE),
    ))
    .map_err(|e| anyhow!("{e:?}"))?;
    root.present().map_err(|e| anyhow!("{e:?}"))
}

/// Each sampler's colour, the same in every figure (matplotlib's tab10, grey for uniform); a
/// sampler not listed takes tab10's remaining colour (olive is the control's).
const COLOURS: &[(&str, (u8, u8, u8))] = &[
    ("uniform", (120, 120, 120)),
    ("per", (31, 119, 180)),
    ("cer", (44, 160, 44)),
    ("la3p", (255, 127, 14)),
    ("deer", (214, 39, 40)),
    ("deer-no-dw", (148, 103, 189)),
    ("deer-td-only", (140, 86, 75)),
    ("deer-doe-only", (227, 119, 194)),
    ("deer-flat", (188, 189, 34)),
];

/// A group's sampler colour (`COLOURS`); windows of one sampler get lighter shades.
fn colour(k: &GroupKey) -> RGBColor {
    let (r, g, b) = COLOURS
        .iter()
        .find(|c| c.0 == k.sampler)
        .map_or((23, 190, 207), |c| c.1);
    RGBColor(r, g, b)
}

/// Colours for a few series of one sampler (window sizes): dark to light.
fn shade(base: RGBColor, i: usize) -> RGBColor {
    let f = [0.0, 0.4, 0.65, 0.8][i.min(3)];
    let mix = |c: u8| (c as f64 + (255.0 - c as f64) * f) as u8;
    RGBColor(mix(base.0), mix(base.1), mix(base.2))
}

/// A group's learning curve: per seed, the mean return of the episodes ending in each of `BINS`
/// equal step bins (an empty bin repeats the previous one); then mean and sample std over seeds.
/// Points are (bin centre, mean, std).
pub fn curve(runs: &[RunData], total_steps: u64) -> Vec<(f64, f64, f64)> {
    curve_between(runs, 0, total_steps)
}

/// `curve` over the steps (from, to] only (episodes ending outside are left out).
pub fn curve_between(runs: &[RunData], from: u64, to: u64) -> Vec<(f64, f64, f64)> {
    let w = to.saturating_sub(from).max(1) as f64 / BINS as f64;
    let per_seed: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|r| {
            let mut sums = vec![(0.0, 0usize); BINS];
            for &(step, ret) in r.episodes.iter().filter(|e| e.0 > from && e.0 <= to) {
                let b = (((step - from) as f64 / w) as usize).min(BINS - 1);
                sums[b].0 += ret;
                sums[b].1 += 1;
            }
            let mut last = None;
            sums.iter()
                .map(|&(s, n)| {
                    if n > 0 {
                        last = Some(s / n as f64);
                    }
                    last
                })
                .collect()
        })
        .collect();
    (0..BINS)
        .filter_map(|b| {
            let v: Vec<f64> = per_seed.iter().filter_map(|s| s[b]).collect();
            (!v.is_empty()).then(|| {
                let (m, s) = mean_std(&v);
                (from as f64 + (b as f64 + 0.5) * w, m, s)
            })
        })
        .collect()
}

/// One line: (legend, colour, points (x, mean, std)).
type Series = (String, RGBColor, Vec<(f64, f64, f64)>);

/// One panel of lines with optional bands, vertical change lines and an optional horizontal line.
struct Panel {
    title: String,
    /// The x axis (env steps, or steps since the change).
    x_min: f64,
    x_max: f64,
    x_desc: &'static str,
    y_desc: String,
    series: Vec<Series>,
    /// Dashed red: the physics changes.
    changes: Vec<u64>,
    /// Dotted blue: declared change points.
    declared: Vec<u64>,
    /// A dashed black horizontal line (the detector threshold).
    hline: Option<f64>,
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// A white PNG canvas of `n` panels, two per row, 640 x 420 pixels each.
fn canvas(path: &Path, n: usize) -> Result<(Area<'_>, Vec<Area<'_>>)> {
    let cols = n.clamp(1, 2);
    let rows = n.div_ceil(cols);
    let root = BitMapBackend::new(path, (640 * cols as u32, 420 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let areas = root.split_evenly((rows, cols));
    Ok((root, areas))
}

type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The series' legend box, in one style for every figure.
fn legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, pos: SeriesLabelPosition) -> Result<()> {
    chart
        .configure_series_labels()
        .position(pos)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e:?}"))
}

/// A panel's legend stays inside its plot up to this many series; with more (a grid's 20-odd
/// settings would cover the plot), every legend moves to one panel of its own after the others.
const LEGEND_INSIDE_MAX: usize = 8;

fn panels_png(path: &Path, panels: &[Panel]) -> Result<()> {
    font()?;
    let apart = panels.iter().any(|p| p.series.len() > LEGEND_INSIDE_MAX);
    let (root, areas) = canvas(path, panels.len() + apart as usize)?;
    for (p, area) in panels.iter().zip(&areas) {
        draw_panel(area, p, !apart)?;
    }
    if apart {
        legend_panel(&areas[panels.len()], panels)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Every panel's series labels (each once, in order) with their colours, in columns.
fn legend_panel(area: &Area, panels: &[Panel]) -> Result<()> {
    let mut seen = std::collections::HashSet::new();
    let items: Vec<(&str, RGBColor)> = panels
        .iter()
        .flat_map(|p| p.series.iter())
        .filter(|s| seen.insert(s.0.as_str()))
        .map(|s| (s.0.as_str(), s.1))
        .collect();
    let (w, h) = area.dim_in_pixel();
    let per_col = ((h as usize).saturating_sub(20) / 17).max(1);
    let col_w = (w as usize / items.len().div_ceil(per_col)) as i32;
    for (k, (label, c)) in items.iter().enumerate() {
        let (x, y) = (10 + (k / per_col) as i32 * col_w, 20 + (k % per_col) as i32 * 17);
        area.draw(&PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)))
            .map_err(|e| anyhow!("{e:?}"))?;
        area.draw(&Text::new(
            label.to_string(),
            (x + 26, y - 7),
            ("sans-serif", 13).into_font(),
        ))
        .map_err(|e| anyhow!("{e:?}"))?;
    }
    Ok(())
}

/// The y range that holds every band and the threshold line, with a 5 % margin.
fn y_range(p: &Panel) -> (f64, f64) {
    let pts = p.series.iter().flat_map(|s| s.2.iter());
    let (mut lo, mut hi) = pts.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, m, s)| {
        (lo.min(m - s), hi.max(m + s))
    });
    if let Some(h) = p.hline {
        (lo, hi) = (lo.min(h), hi.max(h));
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

/// Env steps as 500, 20k or 1.5M.
fn steps_label(x: &f64) -> String {
    if *x >= 1e6 {
        format!("{:.1}M", x / 1e6)
    } else if *x >= 1e3 {
        format!("{:.0}k", x / 1e3)
    } else {
        format!("{x:.0}")
    }
}

/// One panel: axes, each series' band and line, the change, declaration and threshold lines, and
/// with `legend_inside` the legend.
fn draw_panel(area: &Area, p: &Panel, legend_inside: bool) -> Result<()> {
    let (lo, hi) = y_range(p);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(p.x_min..p.x_max, lo..hi)
        .map_err(|e| anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc(p.x_desc)
        .y_desc(&p.y_desc)
        .x_labels(6)
        .x_label_formatter(&steps_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    for s in &p.series {
        draw_series(&mut chart, s, &p.y_desc)?;
    }
    let dashed = |chart: &mut Chart, a: (f64, f64), b: (f64, f64), dash: (u32, u32), c: RGBColor| {
        chart
            .draw_series(DashedLineSeries::new(
                vec![a, b],
                dash.0,
                dash.1,
                c.stroke_width(1),
            ))
            .map(|_| ())
            .map_err(|e| anyhow!("{e:?}"))
    };
    for &s in &p.changes {
        dashed(&mut chart, (s as f64, lo), (s as f64, hi), (6, 4), RED)?;
    }
    for &s in &p.declared {
        dashed(&mut chart, (s as f64, lo), (s as f64, hi), (2, 3), BLUE)?;
    }
    if let Some(h) = p.hline {
        dashed(&mut chart, (p.x_min, h), (p.x_max, h), (6, 4), BLACK)?;
    }
    if legend_inside && !p.series.is_empty() {
        let pos = if p.y_desc == "episode return" {
            SeriesLabelPosition::UpperLeft
        } else {
            SeriesLabelPosition::LowerRight
        };
        legend(&mut chart, pos)?;
    }
    Ok(())
}

/// One series: its sample-std band (where there is one) and its mean line, labelled for the legend.
fn draw_series(chart: &mut Chart, (label, c, pts): &Series, y_desc: &str) -> Result<()> {
    let c = *c;
    if pts.iter().any(|p| p.2 > 0.0) {
        let band: Vec<(f64, f64)> = pts
            .iter()
            .map(|p| (p.0, p.1 + p.2))
            .chain(pts.iter().rev().map(|p| (p.0, p.1 - p.2)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.15).filled())))
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    // thick lines get miter spikes at the sharp turns of a noisy trace: 1 px for those
    let width = if y_desc == "episode return" { 2 } else { 1 };
    chart
        .draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            c.stroke_width(width),
        ))
        .map_err(|e| anyhow!("{e:?}"))?
        .label(label.as_str())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    Ok(())
}

/// Panels of learning curves, one per (task, algo, budget, schedule), for the groups `keep`
/// accepts; only panels with at least `min_series` of them. With `zoom`, each panel with a change
/// is followed by one over the steps after it (from W before the first change to the end, W a
/// quarter of what follows the change, as Table 3's windows).
fn curve_panels(
    groups: &Groups,
    keep: &dyn Fn(&GroupKey) -> bool,
    min_series: usize,
    zoom: bool,
) -> Vec<Panel> {
    let show = super::show_window(groups);
    type Setting<'a> = (GroupKey, Vec<(&'a GroupKey, &'a Vec<RunData>)>);
    let mut panels: Vec<Setting> = Vec::new();
    for (k, runs) in groups {
        if !keep(k) {
            continue;
        }
        match panels.iter_mut().find(|(p, _)| *p == k.setting()) {
            Some(p) => p.1.push((k, runs)),
            None => panels.push((k.setting(), vec![(k, runs)])),
        }
    }
    let mut out = Vec::new();
    for (pk, mut g) in panels.into_iter().filter(|(_, g)| g.len() >= min_series) {
        g.sort_by_key(|(k, _)| label_rank(k));
        let end = pk.total_steps;
        out.push(curve_panel(&pk, &g, show, 0, end, ""));
        match pk.change_steps().first() {
            Some(&t) if zoom && t < end => {
                let from = t.saturating_sub((end - t) / 4);
                out.push(curve_panel(&pk, &g, show, from, end, " (after the change)"));
            }
            _ => {}
        }
    }
    out
}

/// One learning-curve panel over the steps (from, to] of a setting's groups.
fn curve_panel(
    pk: &GroupKey,
    g: &[(&GroupKey, &Vec<RunData>)],
    show: bool,
    from: u64,
    to: u64,
    title: &str,
) -> Panel {
    let mut series = Vec::new();
    for (i, (k, runs)) in g.iter().enumerate() {
        let same = g[..i].iter().filter(|(o, _)| o.sampler == k.sampler).count();
        series.push((
            format!("{} (n={})", k.label(show), runs.len()),
            shade(colour(k), same),
            curve_between(runs, from, to),
        ));
    }
    Panel {
        title: format!("{} / {}{title}", pk.task, pk.algo),
        x_min: from as f64,
        x_max: to as f64,
        x_desc: "env steps",
        y_desc: "episode return".into(),
        series,
        changes: pk.change_steps(),
        declared: Vec::new(),
        hline: None,
    }
}

/// One histogram panel: its title, the priorities of transitions made before the physics change
/// and of those made after it.
type Histogram = (String, Vec<f64>, Vec<f64>);

/// Histograms of two samples on one axis (normalised to densities), as a PNG panel per entry.
fn histograms_png(path: &Path, panels: &[Histogram]) -> Result<()> {
    font()?;
    const NB: usize = 30;
    let (root, areas) = canvas(path, panels.len())?;
    for ((title, pre, post), area) in panels.iter().zip(areas) {
        let all = pre.iter().chain(post);
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
        let hi = if hi > lo { hi } else { lo + 1.0 };
        let w = (hi - lo) / NB as f64;
        let dens = |v: &[f64]| -> Vec<f64> {
            let mut c = vec![0.0; NB];
            for &x in v {
                c[(((x - lo) / w) as usize).min(NB - 1)] += 1.0;
            }
            c.iter().map(|n| n / (v.len().max(1) as f64 * w)).collect()
        };
        let (dp, dq) = (dens(pre), dens(post));
        let top = dp.iter().chain(&dq).cloned().fold(0.0, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(&area)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(lo..hi, 0.0..top.max(1e-9))
            .map_err(|e| anyhow!("{e:?}"))?;
        chart
            .configure_mesh()
            .x_desc("priority p (before alpha)")
            .y_desc("density")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
        for (d, c, name, n) in [
            (&dp, BLUE, "old physics", pre.len()),
            (&dq, RED, "new physics", post.len()),
        ] {
            chart
                .draw_series(d.iter().enumerate().map(|(i, &h)| {
                    let x0 = lo + i as f64 * w;
                    Rectangle::new([(x0, 0.0), (x0 + w, h)], c.mix(0.4).filled())
                }))
                .map_err(|e| anyhow!("{e:?}"))?
                .label(format!("{name} (n={n})"))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], c.mix(0.4).filled()));
        }
        legend(&mut chart, SeriesLabelPosition::MiddleRight)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// A priority log's (pre-change, post-change) priorities.
fn read_priorities(path: &Path) -> Result<(Vec<f64>, Vec<f64>)> {
    use crate::adapt::PriorityRow;
    let (mut pre, mut post) = (Vec::new(), Vec::new());
    for r in crate::csvio::read_rows::<PriorityRow>(path)? {
        // split by the physics that made the transition (phase 0: before the first change)
        match r.phase {
            0 => pre.push(r.priority),
            _ => post.push(r.priority),
        }
    }
    Ok((pre, post))
}

/// A run's detector trace as a series.
fn trace(r: &RunData, colour: RGBColor) -> (String, RGBColor, Vec<(f64, f64, f64)>) {
    (
        format!("m={}", r.config.replay.deer.detector.window),
        colour,
        r.scores.iter().map(|&(s, v)| (s as f64, v, 0.0)).collect(),
    )
}

impl Drawn {
    /// Draw a figure when there is something to draw (`empty` false), else record why not.
    fn figure(
        &mut self,
        empty: bool,
        why_not: &str,
        draw: impl FnOnce() -> Result<()>,
        file: &str,
        title: &str,
        note: &str,
    ) -> Result<()> {
        if empty {
            self.not_drawn.push(why_not.into());
        } else {
            draw()?;
            self.drawn.push((file.into(), title.into(), note.into()));
        }
        Ok(())
    }
}

pub(crate) fn draw_all(groups: &Groups, out: &Path) -> Result<Drawn> {
    let mut d = Drawn::default();
    let main_window = main_window(groups);
    let main = |k: &GroupKey| match k.kind().family() {
        Family::Baseline => true,
        Family::Deer | Family::Control | Family::Timing => k.window == main_window,
        Family::DeerAblation => false,
    };
    let p = curve_panels(groups, &main, 1, true);
    d.figure(p.is_empty(), "Fig. 3: no runs with the uniform, per, cer, la3p or deer samplers", || panels_png(&out.join("fig3_learning_curves.png"), &p), "fig3_learning_curves.png", "Fig. 3: learning curves", &format!("Episode return, mean (line) and sample std (band) over seeds of each seed's mean in {BINS} equal step bins; dashed red: the physics change."))?;
    let ablation = |k: &GroupKey| k.kind().is_deer() && k.window == main_window;
    let p = curve_panels(groups, &ablation, 2, false);
    d.figure(
        p.is_empty(),
        "Fig. 4: no task with two or more of deer, deer-no-dw, deer-td-only, deer-doe-only",
        || panels_png(&out.join("fig4_ablation.png"), &p),
        "fig4_ablation.png",
        "Fig. 4: ablations",
        "DEER against its ablations (as Fig. 3).",
    )?;
    let traces = score_traces(groups, main_window);
    d.figure(traces.is_empty(), "Fig. 5: no deer runs with a detector trace", || panels_png(&out.join("fig5_score_trace.png"), &traces), "fig5_score_trace.png", "Fig. 5: detector score", "The score S of Eq. 14 at every scoring step; dashed black: the threshold mu; dashed red: the physics change; dotted blue: declared change points.")?;
    let p = window_panels(groups);
    d.figure(
        p.is_empty(),
        "Fig. 6: no task with deer runs at two or more window sizes",
        || panels_png(&out.join("fig6_window_traces.png"), &p),
        "fig6_window_traces.png",
        "Fig. 6: window sizes",
        "The detector score at each window size m (first seed); dashed red: the physics change.",
    )?;
    let p = is_weight_panels(groups);
    d.figure(p.is_empty(), "Fig. 8: no per or deer run after a change logs importance weights (metrics.csv's is_* columns)", || panels_png(&out.join("fig8_is_weights.png"), &p), "fig8_is_weights.png", "Fig. 8: importance weights after the change", "Per metrics row, over the batches drawn since the previous one (mean over seeds, sample std band): the effective sample size (sum w)^2 / sum w^2 of the critic's batch, and the share of its draws and of its summed weight on post-change transitions (DEER: after its declared change point; PER: under the new physics), against env steps since the first physics change.")?;
    d.left_out.extend(lacking_is_weights(groups));
    let hists = priority_histograms(groups, main_window)?;
    d.figure(hists.is_empty(), "Fig. 7: no deer run has a priority log holding transitions of both physics (set replay.deer.priority_log_steps or priority_log_after_change)", || histograms_png(&out.join("fig7_priority_histograms.png"), &hists), "fig7_priority_histograms.png", "Fig. 7: priorities before and after the change point", "The priority each stored transition holds in the sampler at each logged step (up to four) of the first seed with a log holding transitions of both physics: blue, made before the physics change; red, after it. After a declaration DEER gives the first Eq. 15, the second Eq. 16.")?;
    Ok(d)
}

/// With several windows, Figs. 3, 4, 5 and 7 show DEER at its most common window (the default on
/// a tie).
fn main_window(groups: &Groups) -> Option<usize> {
    let mut counts = std::collections::BTreeMap::new();
    for k in groups.keys().filter(|k| k.window.is_some()) {
        *counts.entry(k.window).or_insert(0usize) += 1;
    }
    let default = Some(crate::adapt::detector::DetectorConfig::default().window);
    counts
        .into_iter()
        .max_by_key(|&(w, n)| (n, w == default))
        .and_then(|c| c.0)
}

/// Fig. 5: each DEER group's first seed at the main window.
fn score_traces(groups: &Groups, main_window: Option<usize>) -> Vec<Panel> {
    let mut traces = Vec::new();
    for (k, runs) in groups {
        if k.kind() == SamplerKind::Deer && k.window == main_window && !runs[0].scores.is_empty() {
            let r = &runs[0];
            traces.push(Panel {
                title: format!("{} / {} (seed {})", k.task, k.algo, r.seed),
                x_min: 0.0,
                x_max: k.total_steps as f64,
                x_desc: "env steps",
                y_desc: "score S".into(),
                series: vec![trace(r, colour(k))],
                changes: k.change_steps(),
                declared: r.declared.clone(),
                hline: Some(r.config.replay.deer.detector.threshold),
            });
        }
    }
    traces
}

/// Fig. 6: the deer sampler at several windows, per setting (first seed of each).
fn window_panels(groups: &Groups) -> Vec<Panel> {
    let mut by_setting: Vec<(GroupKey, Vec<&RunData>)> = Vec::new();
    for (k, runs) in groups {
        if k.kind() != SamplerKind::Deer || runs[0].scores.is_empty() {
            continue;
        }
        match by_setting.iter_mut().find(|t| t.0 == k.setting()) {
            Some(t) => t.1.push(&runs[0]),
            None => by_setting.push((k.setting(), vec![&runs[0]])),
        }
    }
    by_setting
        .into_iter()
        .filter(|t| t.1.len() >= 2)
        .map(|(pk, mut rs)| {
            rs.sort_by_key(|r| r.config.replay.deer.detector.window);
            // distinct hues per window (shades of one are hard to tell apart in a noisy trace)
            const HUES: [RGBColor; 4] = [
                RGBColor(214, 39, 40),
                RGBColor(31, 119, 180),
                RGBColor(44, 160, 44),
                RGBColor(148, 103, 189),
            ];
            Panel {
                title: format!("{} / {}", pk.task, pk.algo),
                x_min: 0.0,
                x_max: pk.total_steps as f64,
                x_desc: "env steps",
                y_desc: "score S".into(),
                series: rs
                    .iter()
                    .enumerate()
                    .map(|(i, r)| trace(r, HUES[i % 4]))
                    .collect(),
                changes: pk.change_steps(),
                declared: Vec::new(),
                hline: None,
            }
        })
        .collect()
}

/// The runs Fig. 8 averages without: a PER or DEER run through a change whose metrics.csv has no
/// importance weights after it (a run directory from before deer logged the is_* columns).
fn lacking_is_weights(groups: &Groups) -> Vec<String> {
    let mut v = Vec::new();
    for (k, runs) in groups.iter().filter(|(k, _)| k.kind().is_weighted()) {
        let Some(&t) = k.change_steps().first() else {
            continue;
        };
        for r in runs.iter().filter(|r| !weights_after(r, t)) {
            v.push(format!(
                "Fig. 8 leaves out {}: its metrics.csv logs no importance weights after the change (no is_* \
                 columns: a run from before deer logged them)",
                r.dir.display()
            ));
        }
    }
    v
}

/// Whether a run logs importance weights after step `t` (a metrics.csv from before deer logged
/// the is_* columns has none).
fn weights_after(r: &RunData, t: u64) -> bool {
    r.is_weights.iter().any(|p| p.step > t)
}

/// Fig. 8: per setting with a change, three panels (effective sample size, share of draws and of
/// weight on post-change transitions), one line per PER or DEER group: the mean over seeds of each
/// metrics row after the change.
fn is_weight_panels(groups: &Groups) -> Vec<Panel> {
    let show = super::show_window(groups);
    type Pick = fn(&super::IsPoint) -> f64;
    let metrics: [(&str, Pick); 3] = [
        ("effective sample size", |p| p.ess),
        ("share of draws post-change", |p| p.new_draws),
        ("share of weight post-change", |p| p.new_weight),
    ];
    type Setting<'a> = (GroupKey, Vec<(&'a GroupKey, &'a Vec<RunData>)>);
    let mut settings: Vec<Setting> = Vec::new();
    for (k, runs) in groups {
        let Some(&t) = k.change_steps().first() else {
            continue;
        };
        if !runs.iter().any(|r| weights_after(r, t)) {
            continue;
        }
        match settings.iter_mut().find(|(s, _)| *s == k.setting()) {
            Some(s) => s.1.push((k, runs)),
            None => settings.push((k.setting(), vec![(k, runs)])),
        }
    }
    let mut panels = Vec::new();
    for (pk, mut g) in settings {
        g.sort_by_key(|(k, _)| label_rank(k));
        let t = pk.change_steps()[0];
        for (what, pick) in metrics {
            let series = g
                .iter()
                .enumerate()
                .map(|(i, (k, runs))| {
                    let same = g[..i].iter().filter(|(o, _)| o.sampler == k.sampler).count();
                    let mut by_step: std::collections::BTreeMap<u64, Vec<f64>> = Default::default();
                    for p in runs.iter().flat_map(|r| &r.is_weights).filter(|p| p.step > t) {
                        by_step.entry(p.step - t).or_default().push(pick(p));
                    }
                    let pts = by_step
                        .into_iter()
                        .map(|(x, v)| {
                            let (m, s) = mean_std(&v);
                            (x as f64, m, s)
                        })
                        .collect();
                    (
                        format!("{} (n={})", k.label(show), runs.len()),
                        shade(colour(k), same),
                        pts,
                    )
                })
                .collect();
            panels.push(Panel {
                title: format!("{} / {}: {what}", pk.task, pk.algo),
                x_min: 0.0,
                x_max: (pk.total_steps - t) as f64,
                x_desc: "env steps since the change",
                y_desc: what.into(),
                series,
                changes: Vec::new(),
                declared: Vec::new(),
                hline: None,
            });
        }
    }
    panels
}

/// Fig. 7: every priority log (up to four) of each main DEER group's first seed that has one with
/// both regimes: before the change, right after the declaration, later.
fn priority_histograms(groups: &Groups, main_window: Option<usize>) -> Result<Vec<Histogram>> {
    let mut hists = Vec::new();
    for (k, runs) in groups {
        if k.kind() != SamplerKind::Deer || k.window != main_window || !k.variant.is_empty() {
            continue;
        }
        for r in runs {
            let logs = r
                .priority_logs
                .iter()
                .map(|(step, path)| Ok((*step, read_priorities(path)?)))
                .collect::<Result<Vec<_>>>()?;
            if !logs
                .iter()
                .any(|(_, (pre, post))| !pre.is_empty() && !post.is_empty())
            {
                continue;
            }
            for (step, (pre, post)) in logs.into_iter().rev().take(4).rev() {
                hists.push((
                    format!("{} / {} (seed {}, step {step})", k.task, k.algo, r.seed),
                    pre,
                    post,
                ));
            }
            break;
        }
    }
    Ok(hists)
}
