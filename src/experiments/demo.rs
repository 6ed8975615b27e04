//! `deer demo`: what DEER is for, in a few minutes. One trunk run learns the task without a change;
//! three branches continue it from the same checkpoint (same networks, buffer and random streams)
//! through the same physics change: PER, DEER at the paper's reading, and DEER at the evidence
//! study's importance-sampling setting (the `deer-study` preset). The demo prints the change step,
//! what DEER's detector declared, and each branch's return after the change. One seed is a
//! demonstration, not evidence: the study (docs/study.md) is where the samplers are compared.

use crate::config::Config;
use crate::env::PhysicsScale;
use crate::train::summary::Summary;
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What the demo runs: the trunk's config, the change at its end and how long the branches go on.
pub struct DemoPlan {
    pub trunk: Config,
    pub change: PhysicsScale,
    pub steps_after: u64,
    pub out: PathBuf,
}

/// One branch's result around the change: `deer report`'s adaptation measures (Table 3,
/// `report::adaptation`), so the demo and the study read a run the same way.
#[derive(Debug, Serialize)]
pub struct BranchResult {
    /// The branch: `per`, `deer` (the paper's reading) or `deer-study`.
    pub arm: String,
    pub sampler: String,
    pub run_dir: String,
    /// Per-step returns: before (T - W, T], early (T, T + W], after (T, E], final (E - W, E].
    pub before: f64,
    pub early: f64,
    pub after: f64,
    #[serde(rename = "final")]
    pub last: f64,
    /// Env steps from the change to the end of the first episode at 90 % of `before`.
    pub steps_to_90_percent: Option<u64>,
    /// DEER: the declared change points (steps t - m).
    pub change_points: Option<Vec<u64>>,
}

/// The demo's outcome, also written to `OUT/demo.json`.
#[derive(Debug, Serialize)]
pub struct DemoResult {
    pub task: String,
    pub algo: String,
    pub change_step: u64,
    pub change: PhysicsScale,
    pub trunk_dir: String,
    pub per: BranchResult,
    pub deer: BranchResult,
    /// DEER at the study's setting (the `deer-study` preset).
    pub deer_study: BranchResult,
    /// DEER's minus PER's `after`, at the paper's reading and at the study's setting.
    pub deer_minus_per: f64,
    pub deer_study_minus_per: f64,
    /// The side-by-side clip (`OUT/demo.png`), or why there is none (no offscreen renderer).
    pub clip: Result<String, String>,
}

impl DemoPlan {
    fn check(&self) -> Result<()> {
        if self.steps_after == 0 {
            bail!("--steps-after must be at least 1");
        }
        if !self.trunk.env.changes.is_empty() {
            bail!("the demo's trunk config must have no env.changes (the demo adds the change at its end)");
        }
        if !self.trunk.train.log_rewards {
            bail!(
                "the demo's trunk config needs train.log_rewards = true (DEER's detector starts warm from it)"
            );
        }
        self.change.check_for(self.trunk.env.task, "--change")
    }

    /// The `--set` overrides of one branch (an arm of `ARMS`).
    fn branch_overrides(&self, arm: &str) -> Result<Vec<String>> {
        let at = self.trunk.total_steps;
        let mut sets = match arm {
            "deer-study" => crate::config::with_preset(Some("deer-study"), &[])?,
            sampler => vec![format!("replay.sampler={sampler}")],
        };
        sets.push(format!("total_steps={}", at + self.steps_after));
        sets.push(format!(
            "env.changes=[{{at_step = {at}, friction_scale = {:?}, damping_scale = {:?}}}]",
            self.change.friction, self.change.damping
        ));
        Ok(sets)
    }
}

/// The branches, in order: PER, DEER at the paper's reading, DEER at the study's setting.
const ARMS: [&str; 3] = ["per", "deer", "deer-study"];

/// Run the trunk, then the three branches, and compare them after the change.
pub fn run(plan: &DemoPlan) -> Result<DemoResult> {
    plan.check()?;
    crate::train::log::progress_line(&format!(
        "demo 1/4: the trunk, {} steps of {} on {} without a change",
        plan.trunk.total_steps,
        plan.trunk.agent.algo.name(),
        plan.trunk.env.task.spec().gymnasium_id
    ));
    use crate::train::start::{Start, StartFlags, start};
    let fresh = Start::Fresh {
        cfg: plan.trunk.clone(),
        out: plan.out.join("trunk"),
    };
    let trunk = finished(start(fresh, StartFlags::default())?.summary)?;
    let trunk_dir = PathBuf::from(&trunk.run_dir);
    let mut branches = Vec::new();
    for (i, arm) in ARMS.into_iter().enumerate() {
        crate::train::log::progress_line(&format!(
            "demo {}/4: {arm} from the trunk's checkpoint, friction x{} damping x{} from step {}",
            i + 2,
            plan.change.friction,
            plan.change.damping,
            plan.trunk.total_steps
        ));
        let b = Start::Branch {
            trunk: trunk_dir.clone(),
            set: plan.branch_overrides(arm)?,
            out: plan.out.join(arm),
        };
        let o = start(b, StartFlags::default())?;
        branches.push(branch_result(arm, &finished(o.summary)?)?);
    }
    let [per, deer, deer_study]: [BranchResult; 3] = branches
        .try_into()
        .map_err(|_| anyhow::anyhow!("three branches"))?;
    let clip = write_clip(
        plan,
        &trunk_dir,
        [&per.run_dir, &deer.run_dir, &deer_study.run_dir],
    )
    .map(|p| p.display().to_string())
    .map_err(|e| format!("{e:#}"));
    let result = DemoResult {
        task: plan.trunk.env.task.spec().gymnasium_id.to_string(),
        algo: plan.trunk.agent.algo.name().to_string(),
        change_step: plan.trunk.total_steps,
        change: plan.change,
        trunk_dir: trunk.run_dir.clone(),
        deer_minus_per: deer.after - per.after,
        deer_study_minus_per: deer_study.after - per.after,
        per,
        deer,
        deer_study,
        clip,
    };
    crate::checkpoint::write_atomic(
        &plan.out.join("demo.json"),
        serde_json::to_string_pretty(&result)?.as_bytes(),
    )?;
    Ok(result)
}

/// The clip's panels: each a square of this many pixels, for this many env steps (IDP: 10 s), every
/// `CLIP_STRIDE`-th step a frame.
const CLIP_SIZE: usize = 160;
const CLIP_STEPS: usize = 200;
const CLIP_STRIDE: usize = 2;

/// `OUT/demo.png`: the trunk's policy under the old physics, then each branch's at its end under
/// the new physics (PER, DEER, DEER at the study's setting), side by side and labelled, at the
/// env's real-time rate.
fn write_clip(plan: &DemoPlan, trunk: &Path, branches: [&str; 3]) -> Result<PathBuf> {
    use crate::eval::{Which, clip};
    let c = plan.change;
    let mut new = Vec::new();
    if c.friction != 1.0 {
        new.push(format!("friction x{}", c.friction));
    }
    if c.damping != 1.0 {
        new.push(format!("damping x{}", c.damping));
    }
    let new = new.join(" ");
    let mut panels = vec![(
        trunk.to_path_buf(),
        PhysicsScale::DEFAULT,
        "before (trunk)".to_string(),
    )];
    for (dir, name) in branches.iter().zip(["PER", "DEER", "DEER study"]) {
        panels.push((PathBuf::from(dir), c, format!("{name}, {new}")));
    }
    let size = (CLIP_SIZE, CLIP_SIZE);
    let mut clips = Vec::new();
    for (dir, scale, label) in &panels {
        let all = clip(dir, Which::Last, *scale, CLIP_STEPS, size, plan.trunk.seed)?;
        let mut frames: Vec<Vec<u8>> = all.into_iter().step_by(CLIP_STRIDE).collect();
        for f in &mut frames {
            crate::report::figures::label_frame(f, CLIP_SIZE, CLIP_SIZE, label)?;
        }
        clips.push(frames);
    }
    let fps = crate::env::Env::new(plan.trunk.env.task)?.real_time_fps() / CLIP_STRIDE as f64;
    let path = plan.out.join("demo.png");
    let widths = vec![CLIP_SIZE; panels.len()];
    let n = clips[0].len();
    let mut w = crate::video::VideoWriter::create(&path, panels.len() * CLIP_SIZE, CLIP_SIZE, n, fps)?;
    for k in 0..n {
        let row: Vec<&[u8]> = clips.iter().map(|c| c[k].as_slice()).collect();
        w.push(&crate::video::side_by_side(&row, &widths, CLIP_SIZE))?;
    }
    w.finish()
}

fn finished(s: Summary) -> Result<Summary> {
    if !s.finished() {
        bail!("demo: {} was interrupted; rerun the demo", s.run_dir);
    }
    Ok(s)
}

fn branch_result(arm: &str, s: &Summary) -> Result<BranchResult> {
    let run = crate::report::load_run(Path::new(&s.run_dir))?;
    let Some(a) = crate::report::adaptation::of_run(&run) else {
        bail!("demo: {}: no episode around the change to measure", s.run_dir);
    };
    Ok(BranchResult {
        arm: arm.to_string(),
        sampler: s.sampler.clone(),
        run_dir: s.run_dir.clone(),
        before: a.before,
        early: a.early,
        after: a.after,
        last: a.last,
        steps_to_90_percent: a.recovery,
        change_points: s.change_points.clone(),
    })
}

/// The lines the demo ends with.
pub fn describe(r: &DemoResult) -> String {
    let declared = |b: &BranchResult| match b.change_points.as_deref() {
        None | Some([]) => "none (the detector did not fire)".to_string(),
        Some(cps) => cps
            .iter()
            .map(|&c| {
                format!(
                    "{c} ({:+} steps from the true change)",
                    c as i64 - r.change_step as i64
                )
            })
            .collect::<Vec<_>>()
            .join(", "),
    };
    let mut s = format!(
        "\n{} {} - return before the change: {:.1}\n\
         physics change: friction x{} damping x{} at step {}\n\
         DEER declared change points: {} (deer), {} (deer-study)\n\n\
         {:<12}{:>14}{:>14}{:>14}{:>16}\n",
        r.algo,
        r.task,
        r.per.before,
        r.change.friction,
        r.change.damping,
        r.change_step,
        declared(&r.deer),
        declared(&r.deer_study),
        "branch",
        "early",
        "after",
        "final",
        "steps to 90 %",
    );
    for b in [&r.per, &r.deer, &r.deer_study] {
        let steps = b
            .steps_to_90_percent
            .map_or("not reached".to_string(), |n| n.to_string());
        s += &format!(
            "{:<12}{:>14.1}{:>14.1}{:>14.1}{steps:>16}\n",
            b.arm, b.early, b.after, b.last
        );
    }
    s += &format!(
        "\nPer-step return (each step counts its episode's return); T the change, E the end, W = (E - T) / 4:\n\
         early (T, T + W], after (T, E], final (E - W, E], as deer report's Table 3.\n\
         deer: the paper's reading (alpha 0.6, beta annealed 0.4 -> 1); deer-study: alpha 0.4, beta fixed 0.4\n\
         (the setting the evidence study chose: `--preset deer-study`, docs/deer.md).\n\
         DEER - PER, after the change: {:+.1} (paper's reading), {:+.1} (study's setting)\n\
         One seed and one change: a demonstration, not evidence. The study's answer, DEER - PER on `after`\n\
         over seeds (95 % bootstrap interval; docs/study.md):\n{}\n",
        r.deer_minus_per,
        r.deer_study_minus_per,
        answers(&r.task, &r.algo).join("\n")
    );
    match &r.clip {
        Ok(p) => {
            s += &format!(
                "The trunk before the change, then PER, DEER and DEER at the study's setting after it, side by side: {p}\n"
            )
        }
        Err(e) => s += &format!("No clip: {e}\n"),
    }
    s
}

/// (what, Table 4's CSV, DEER's group, the baseline's group, (task, algorithm) or None).
type Answer = (
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    Option<(&'static str, &'static str)>,
);

/// The study's answers printed beside the demo's one seed: what each is, the committed Table 4 it
/// comes from (read at build time, so the figures live in the study's records alone), DEER's and
/// the baseline's group names in it, and the task (as the demo prints it) and algorithm it is about
/// (None: always shown).
const ANSWERS: [Answer; 6] = [
    (
        "the paper's reading, 10 seeds",
        include_str!("../../docs/results/idp/table4_paired_differences.csv"),
        "deer",
        "per",
        Some(("InvertedDoublePendulum-v4", "sac")),
    ),
    (
        "the study's setting, 10 held-out seeds",
        include_str!("../../docs/results/idp-heldout/table4_paired_differences.csv"),
        "deer",
        "per [is=mean;beta_end=1.0;alpha=0.6]",
        Some(("InvertedDoublePendulum-v4", "sac")),
    ),
    (
        "HalfCheetah SAC, the best cell: the study's setting, 10 held-out seeds",
        include_str!("../../docs/results/halfcheetah-heldout/table4_paired_differences.csv"),
        "deer",
        "per [is=mean;beta_end=1.0;alpha=0.6]",
        None,
    ),
    (
        "HalfCheetah SAC, the study's setting against ERE recency (no detector), 10 held-out seeds",
        include_str!("../../docs/results/halfcheetah-recency/table4_paired_differences.csv"),
        STAGE4_DEER,
        "ere",
        None,
    ),
    (
        "HalfCheetah SAC, the study's setting against Truncated Geometric recency, 10 held-out seeds",
        include_str!("../../docs/results/halfcheetah-recency/table4_paired_differences.csv"),
        STAGE4_DEER,
        "geom",
        None,
    ),
    (
        "Hopper SAC, DEER told the true change against Truncated Geometric recency, 10 held-out seeds",
        include_str!("../../docs/results/hopper-recency/table4_paired_differences.csv"),
        "deer [is=batch;beta_end=0.4;alpha=0.4]",
        "geom",
        None,
    ),
];

/// DEER's group in stage 4's report (its runs differ from oracle DEER's in `replay.deer.oracle`).
const STAGE4_DEER: &str = "deer [is=batch;beta_end=0.4;alpha=0.4;replay.deer.oracle=false]";

/// One row of a committed Table 4 (read by its schema, `report::table4`): DEER minus the baseline
/// on `after`, its bootstrap interval, the seeds and how many of them DEER was better in.
fn answer(csv_text: &str, sampler: &str, baseline: &str) -> Option<(f64, f64, f64, usize, usize)> {
    let row = csv::Reader::from_reader(csv_text.as_bytes())
        .deserialize::<crate::report::table4::PairedCsv>()
        .flatten()
        .find(|r| r.sampler == sampler && r.baseline == baseline)?;
    Some((row.after_mean, row.after_lo, row.after_hi, row.seeds, row.better))
}

/// The held-out answers for the demo's task and algorithm (where the study has them) and for the
/// best cell, each as one line.
pub fn answers(task: &str, algo: &str) -> Vec<String> {
    ANSWERS
        .iter()
        .filter(|a| a.4.is_none_or(|(t, al)| t == task && al == algo))
        .filter_map(|(what, csv_text, s, b, _)| {
            let (m, lo, hi, n, better) = answer(csv_text, s, b)?;
            Some(format!(
                "  {what}: {m:+.0} [{lo:+.0}, {hi:+.0}], DEER better in {better} of {n}"
            ))
        })
        .collect()
}

/// Load the demo's trunk config (with `--set` overrides).
pub fn load_trunk(path: &Path, set: &[String]) -> Result<Config> {
    Config::load(path, set).with_context(|| format!("the demo's trunk config {}", path.display()))
}

#[cfg(test)]
mod tests {
    /// A group name that no longer matches its committed table would drop its line silently.
    #[test]
    fn every_answer_is_found_in_its_committed_table() {
        for (what, csv_text, s, b, _) in super::ANSWERS {
            assert!(
                super::answer(csv_text, s, b).is_some(),
                "{what}: no row {s} - {b}"
            );
        }
    }
}
