//! `deer sweep`: run a grid's runs into `OUT/<grid name>/<run id>/`, J at a time as child
//! processes (`deer sweep ... --only I`, the same command a Slurm array task runs), skipping finished
//! runs and resuming interrupted ones from their checkpoints.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};

use super::grid::{Grid, RunSpec};
use crate::run_dir::CHECKPOINT;
use crate::train::start::{Start, StartFlags, start};

/// Where a run stands on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    /// summary.json says it reached total_steps without interruption.
    Done,
    /// A checkpoint to continue from.
    Resumable,
    /// Nothing usable (no directory, or one without a checkpoint).
    Fresh,
}

pub fn run_dir(out: &Path, grid: &Grid, spec: &RunSpec) -> PathBuf {
    out.join(&grid.name).join(&spec.id)
}

/// Read a run directory's state, refusing one that holds another experiment.
pub fn state(dir: &Path, spec: &RunSpec) -> Result<RunState> {
    let cfg_path = dir.join(crate::run_dir::CONFIG);
    if cfg_path.exists() {
        let text = crate::csvio::read_text(&cfg_path, &format!("run {}: config", spec.id))?;
        let stored = crate::config::Config::parse(&text, &[])
            .with_context(|| format!("run {}: {}", spec.id, cfg_path.display()))?;
        // every result setting but total_steps, which a grid may raise to extend its runs
        let differ = stored.differences(&spec.config, &["total_steps"], "the grid");
        if !differ.is_empty() {
            bail!(
                "run {}: {} holds another experiment than the grid now describes ({}); move it away or \
                 rename the grid",
                spec.id,
                dir.display(),
                differ.join(", ")
            );
        }
    }
    if let Ok(s) = crate::train::summary::Summary::read(dir)
        && s.finished()
        && s.env_steps >= spec.config.total_steps
    {
        return Ok(RunState::Done);
    }
    let ckpt = dir.join(CHECKPOINT);
    Ok(
        if ckpt.is_file() || crate::checkpoint::previous(&ckpt).is_file() {
            RunState::Resumable
        } else {
            RunState::Fresh
        },
    )
}

/// Run one grid run in this process: skip it if done, resume it if it has a checkpoint, else start
/// it afresh (clearing a directory left without one). Returns the state it was found in.
pub fn run_one(out: &Path, grid: &Grid, spec: &RunSpec) -> Result<(RunState, bool)> {
    let dir = run_dir(out, grid, spec);
    let st = state(&dir, spec)?;
    let outcome = match st {
        RunState::Done => {
            crate::train::log::progress_line(&format!("{}: finished already, skipped", spec.id));
            return Ok((st, false));
        }
        RunState::Resumable => {
            crate::train::log::progress_line(&format!(
                "{}: resuming from {}",
                spec.id,
                dir.join(CHECKPOINT).display()
            ));
            let total = format!("total_steps={}", spec.config.total_steps);
            let resume = Start::Resume {
                dir: dir.clone(),
                set: vec![total],
            };
            start(resume, StartFlags::default())?
        }
        RunState::Fresh => {
            // a branch's trunk must have finished: checked before its directory is touched
            let trunk = (spec.branch.as_ref())
                .map(|b| Ok::<_, anyhow::Error>((finished_trunk(out, grid, spec, b.trunk)?, b.set.clone())))
                .transpose()?;
            // take the directory's lock before clearing it: a live writer keeps it
            let lock = crate::lock::DirLock::acquire(&dir, "run directory")?;
            clear_except_lock(&dir)?;
            let dir = dir.clone();
            let how = match trunk {
                Some((trunk, set)) => Start::BranchInto {
                    trunk,
                    set,
                    dir,
                    lock,
                },
                None => Start::Into {
                    cfg: spec.config.clone(),
                    dir,
                    lock,
                },
            };
            start(how, StartFlags::default())?
        }
    };
    Ok((st, outcome.interrupted))
}

/// A branch run's trunk directory, which must hold a finished run of the trunk grid.
fn finished_trunk(out: &Path, grid: &Grid, spec: &RunSpec, t: usize) -> Result<PathBuf> {
    let tg = grid
        .trunk
        .as_deref()
        .context("a branch run in a grid without a trunk grid")?;
    let tspec = &tg.runs[t];
    let dir = run_dir(out, tg, tspec);
    if state(&dir, tspec)? != RunState::Done {
        bail!(
            "run {}: its trunk {} is not finished (run `deer sweep {} --seeds {} --out {}` first, or \
             sweep this grid without --only, which runs the trunks first)",
            spec.id,
            dir.display(),
            tg.path.display(),
            tspec.config.seed,
            out.display()
        );
    }
    Ok(dir)
}

/// Remove everything in a run directory but its lock file (a run left without a checkpoint).
fn clear_except_lock(dir: &Path) -> Result<()> {
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = e?.path();
        if p.file_name().is_some_and(|n| n == crate::run_dir::LOCK) {
            continue;
        }
        let r = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        r.with_context(|| format!("clearing {} (no checkpoint in it)", p.display()))?;
    }
    Ok(())
}

/// Pick a run by index (a Slurm array task id) or by id.
pub fn find<'g>(grid: &'g Grid, only: &str) -> Result<&'g RunSpec> {
    if let Ok(i) = only.parse::<usize>() {
        return grid.runs.get(i).with_context(|| {
            format!(
                "--only {i}: the grid has {} runs (0-{})",
                grid.runs.len(),
                grid.runs.len().saturating_sub(1)
            )
        });
    }
    grid.runs.iter().find(|r| r.id == only).with_context(|| {
        format!(
            "--only {only:?}: no such run in grid {} (ids look like {})",
            grid.name, grid.runs[0].id
        )
    })
}

/// Write `OUT/<name>/runs.tsv`: each run's index (the Slurm array task id) and id.
fn write_manifest(out: &Path, grid: &Grid) -> Result<()> {
    let dir = out.join(&grid.name);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut text = String::from("index\trun\n");
    for (i, r) in grid.runs.iter().enumerate() {
        text.push_str(&format!("{i}\t{}\n", r.id));
    }
    crate::checkpoint::write_atomic(&dir.join("runs.tsv"), text.as_bytes())
}

/// What a local sweep did.
#[derive(Debug, Default)]
pub struct SweepSummary {
    pub skipped: Vec<String>,
    pub finished: Vec<String>,
    pub resumed: Vec<String>,
    pub failed: Vec<(String, String)>,
    pub interrupted: bool,
    /// Trunks this sweep ran (or waited for) before their branches.
    pub trunks: usize,
}

/// Run every unfinished run of the grid, `jobs` at a time, each as `deer sweep GRID --seeds S --out
/// OUT --only I` with its output appended to `<run dir>.log`. In a grid of branches each seed's
/// trunk runs first (as a run of the trunk grid), and its branches start once it has finished.
pub fn sweep_local(grid: &Grid, seeds: &str, out: &Path, jobs: usize) -> Result<SweepSummary> {
    if jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let _lock = crate::lock::DirLock::acquire(&out.join(&grid.name), "sweep folder")?;
    write_manifest(out, grid)?;
    if let Some(t) = &grid.trunk {
        write_manifest(out, t)?;
    }
    let exe = std::env::current_exe().context("finding the deer executable")?;
    let mut summary = SweepSummary::default();
    let mut queue = pending_jobs(grid, out, &mut summary)?;
    // a trunk is done unless it is queued (one no branch waits for is never asked about); so is a run
    let mut done = Done {
        trunks: vec![true; grid.trunk.as_ref().map_or(0, |t| t.runs.len())],
        runs: vec![true; grid.runs.len()],
    };
    for j in &queue {
        match j.trunk {
            true => done.trunks[j.index] = false,
            false => done.runs[j.index] = false,
        }
    }
    crate::train::log::progress_line(&format!(
        "sweep {}: {} runs, {} finished already, {} to run ({} to resume; {} trunks first), {} at a time",
        grid.name,
        grid.runs.len(),
        summary.skipped.len(),
        queue.iter().filter(|j| !j.trunk).count(),
        queue.iter().filter(|j| j.state == RunState::Resumable).count(),
        queue.iter().filter(|j| j.trunk).count(),
        jobs
    ));
    summary.trunks = queue.iter().filter(|j| j.trunk).count();
    let bar = progress_bar(queue.iter().filter(|j| !j.trunk).count());
    let mut running: Vec<Running> = Vec::new();
    let mut said_waiting = std::collections::BTreeSet::new();
    loop {
        while running.len() < jobs && !crate::signals::stop_requested() {
            let ready =
                |j: &Job| j.waits_for.is_none_or(|t| done.trunks[t]) && j.after.is_none_or(|r| done.runs[r]);
            let free = |j: &Job| !crate::lock::held_elsewhere(&run_dir(out, j.grid, j.spec));
            let Some(pos) = queue.iter().position(|j| ready(j) && free(j)) else {
                break;
            };
            let mut job = queue.remove(pos);
            // another process may have run it while this one waited (a second sweep over one trunk)
            job.state = match state(&run_dir(out, job.grid, job.spec), job.spec) {
                Ok(st) => st,
                Err(e) => {
                    // the runs already started go on; this one is reported, not the sweep ended
                    summary.failed.push((job.spec.id.clone(), format!("{e:#}")));
                    continue;
                }
            };
            if job.trunk && job.state == RunState::Done {
                done.trunks[job.index] = true;
                continue;
            }
            running.push((spawn_run(&exe, seeds, out, &job)?, job));
        }
        let held: Vec<&Job> = queue
            .iter()
            .filter(|j| crate::lock::held_elsewhere(&run_dir(out, j.grid, j.spec)))
            .collect();
        for j in &held {
            if said_waiting.insert(j.spec.id.clone()) {
                crate::train::log::progress_line(&format!(
                    "sweep {}: waiting for {}, which another deer process is running",
                    grid.name, j.spec.id
                ));
            }
        }
        if running.is_empty() && (held.is_empty() || crate::signals::stop_requested()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        if crate::signals::stop_requested() && !summary.interrupted {
            summary.interrupted = true;
            pass_stop_on(&running);
        }
        running = reap(running, &mut summary, &bar, out, &mut done)?;
    }
    bar.finish_and_clear();
    if !summary.interrupted {
        for j in queue {
            let why = "not started: its trunk or the DEER run it replays did not finish".to_string();
            summary.failed.push((j.spec.id.clone(), why));
        }
    }
    Ok(summary)
}

/// One run a sweep starts: run `index` of `grid` (the swept grid or its trunk grid), in the state
/// it was found in, and the trunk (its index in the trunk grid) it waits for.
struct Job<'g> {
    grid: &'g Grid,
    index: usize,
    spec: &'g RunSpec,
    state: RunState,
    waits_for: Option<usize>,
    /// A timing control: the grid run (its index) whose trace it replays, which must finish first.
    after: Option<usize>,
    /// Whether this is a run of the trunk grid (its index, when it finishes, releases branches).
    trunk: bool,
}

/// Which trunks and which grid runs have finished (what a waiting job needs).
struct Done {
    trunks: Vec<bool>,
    runs: Vec<bool>,
}

/// A timing control's paired run in its own grid: the run whose id is its `replay.share.from`
/// with `{seed}` filled in, when that names a sibling run directory (None otherwise).
pub fn pairs_with(grid: &Grid, spec: &RunSpec) -> Option<usize> {
    let c = &spec.config;
    if c.replay.sampler != crate::replay::SamplerKind::DeerShare {
        return None;
    }
    let id = c
        .replay
        .section::<crate::replay::sampler::share::ShareConfig>()
        .from
        .replace("{seed}", &c.seed.to_string());
    grid.runs.iter().position(|r| r.id == id)
}

/// A started run: its process and its job.
type Running<'g> = (Child, Job<'g>);

/// The runs still to do, in order: each seed's trunk (if not finished, and only when a branch of
/// it is still to do) before its branches; the grid's finished runs go to `skipped`.
fn pending_jobs<'g>(grid: &'g Grid, out: &Path, summary: &mut SweepSummary) -> Result<Vec<Job<'g>>> {
    let mut jobs = Vec::new();
    for (i, spec) in grid.runs.iter().enumerate() {
        match state(&run_dir(out, grid, spec), spec)? {
            RunState::Done => summary.skipped.push(spec.id.clone()),
            st => {
                let waits_for = spec.branch.as_ref().map(|b| b.trunk);
                jobs.push(Job {
                    grid,
                    index: i,
                    spec,
                    state: st,
                    waits_for,
                    after: pairs_with(grid, spec),
                    trunk: false,
                });
            }
        }
    }
    if let Some(tg) = grid.trunk.as_deref() {
        let needed: std::collections::BTreeSet<usize> = jobs.iter().filter_map(|j| j.waits_for).collect();
        for i in needed {
            let spec = &tg.runs[i];
            let st = state(&run_dir(out, tg, spec), spec)?;
            if st != RunState::Done {
                jobs.push(Job {
                    grid: tg,
                    index: i,
                    spec,
                    state: st,
                    waits_for: None,
                    after: None,
                    trunk: true,
                });
            }
        }
    }
    // a seed's trunk, then its branches, then the next seed's (a stable sort keeps the grid's order)
    jobs.sort_by_key(|j| {
        if j.trunk {
            (j.index, 0)
        } else {
            (j.waits_for.unwrap_or(0), 1)
        }
    });
    Ok(jobs)
}

/// A progress bar on a terminal, hidden otherwise (logs and CI).
fn progress_bar(runs: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(runs as u64);
    if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} runs  {elapsed_precise}  {msg}")
                .expect("static template"),
        );
    } else {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar
}

/// Start a job's run as a child `deer sweep GRID --only I`, its output appended to its log.
fn spawn_run(exe: &Path, seeds: &str, out: &Path, job: &Job) -> Result<Child> {
    let (grid, spec) = (job.grid, job.spec);
    let log_path = out.join(&grid.name).join(format!("{}.log", spec.id));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let mut cmd = Command::new(exe);
    // a child stops (with a checkpoint) when the sweep that started it dies, even by kill -9
    // SAFETY: prctl in the forked child before exec touches only that process.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut cmd, || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let child = cmd
        .arg("sweep")
        .arg(&grid.path)
        .args(["--seeds", seeds])
        .arg("--out")
        .arg(out)
        .args(["--only", &job.index.to_string()])
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting run {}", spec.id))?;
    let how = if job.state == RunState::Resumable {
        "resume"
    } else {
        "new"
    };
    crate::train::log::progress_line(&format!(
        "{}: started ({how}; log {})",
        spec.id,
        log_path.display()
    ));
    Ok(child)
}

/// Children started from a terminal got the Ctrl-C themselves; a SIGTERM to this process (Slurm,
/// kill) is passed on so that each writes its checkpoint.
fn pass_stop_on(running: &[Running]) {
    for (c, _) in running {
        // SAFETY: kill() with a child's pid.
        unsafe {
            libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
        }
    }
    crate::train::log::progress_line(&format!(
        "sweep: interrupted; waiting for {} runs to checkpoint",
        running.len()
    ));
}

/// Record the runs that ended (finished, resumed, interrupted or failed) and return the others; a
/// trunk that finished releases its branches.
fn reap<'g>(
    running: Vec<Running<'g>>,
    summary: &mut SweepSummary,
    bar: &indicatif::ProgressBar,
    out: &Path,
    done: &mut Done,
) -> Result<Vec<Running<'g>>> {
    let mut still = Vec::new();
    for (mut c, job) in running {
        let Some(status) = c.try_wait()? else {
            still.push((c, job));
            continue;
        };
        let id = job.spec.id.clone();
        let ended =
            status.code() == Some(0) && state(&run_dir(out, job.grid, job.spec), job.spec)? == RunState::Done;
        if job.trunk {
            done.trunks[job.index] = ended;
        } else {
            done.runs[job.index] = ended;
            bar.inc(1);
            bar.set_message(id.clone());
        }
        match status.code() {
            Some(0) if job.trunk => {}
            Some(0) if job.state == RunState::Resumable => summary.resumed.push(id),
            Some(0) => summary.finished.push(id),
            Some(130) => summary.interrupted = true,
            _ => {
                let log = out.join(&job.grid.name).join(format!("{id}.log"));
                crate::train::log::progress_line(&format!("{id}: FAILED ({status}); see {}", log.display()));
                summary.failed.push((id, status.to_string()));
            }
        }
    }
    Ok(still)
}

/// What each array task asks Slurm for.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    pub cpus: usize,
    /// `[days-]hours:minutes:seconds`.
    pub time: String,
    /// e.g. `gpu:1` or `gpu:h100:1`.
    pub gres: Option<String>,
    pub partition: Option<String>,
    pub account: Option<String>,
}

impl SlurmOptions {
    fn check(&self) -> Result<()> {
        if self.cpus == 0 {
            bail!("--cpus-per-task must be at least 1");
        }
        let t = &self.time;
        if t.is_empty() || !t.chars().all(|c| c.is_ascii_digit() || c == ':' || c == '-') {
            bail!("--time {t:?}: expected Slurm's [days-]hours:minutes:seconds, e.g. 24:00:00");
        }
        for (flag, v) in [
            ("--gres", &self.gres),
            ("--partition", &self.partition),
            ("--account", &self.account),
        ] {
            if let Some(v) = v
                && (v.is_empty()
                    || !v
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || "_-.:,".contains(c)))
            {
                bail!("{flag} {v:?}: letters, digits and _ - . : , only");
            }
        }
        Ok(())
    }

    /// The `#SBATCH` lines beyond the fixed ones.
    fn lines(&self) -> String {
        let mut s = format!(
            "#SBATCH --cpus-per-task={}\n#SBATCH --time={}\n",
            self.cpus, self.time
        );
        for (flag, v) in [
            ("gres", &self.gres),
            ("partition", &self.partition),
            ("account", &self.account),
        ] {
            if let Some(v) = v {
                s.push_str(&format!("#SBATCH --{flag}={v}\n"));
            }
        }
        s
    }
}

/// An sbatch array script: one array task per run (`--only $SLURM_ARRAY_TASK_ID`); a requeued or
/// restarted task resumes its run from the checkpoint, and Slurm's SIGTERM before the time limit
/// makes the run write one.
/// A path as one shell word (single-quoted).
pub fn shell_quote(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', "'\\''"))
}

/// A path Slurm's `#SBATCH` lines can hold as written: no whitespace, quotes, backslashes, '$',
/// '`' or control characters (sbatch splits and unquotes those lines itself), and no '%' (its
/// filename patterns, `%A`, `%a`, would expand it).
fn slurm_safe(what: &str, p: &Path) -> Result<()> {
    let text = p
        .to_str()
        .with_context(|| format!("{what} {}: not UTF-8", p.display()))?;
    if let Some(c) = text
        .chars()
        .find(|c| c.is_whitespace() || c.is_control() || "\"'\\$`%".contains(*c))
    {
        bail!(
            "{what} {text:?} holds {c:?}, which a Slurm script cannot carry safely (whitespace, quotes, \
             backslashes, '$', '`', control characters and '%' are refused): choose a plain path"
        );
    }
    Ok(())
}

/// The Slurm scripts of a grid, and the command that submits them: `sbatch OUT/<name>/sweep.sbatch`,
/// or for a grid of branches or one with timing controls `sh OUT/<name>/submit.sh`, which submits
/// the trunk grid's array, then the branches' with `--dependency=afterok` on it (each branch task
/// needs its seed's trunk), then the timing controls' (`share.sbatch`) with `--dependency=afterok`
/// on the branches' (each replays its seed's DEER branch).
pub fn slurm_scripts(grid: &Grid, seeds: &str, out: &Path, opts: &SlurmOptions) -> Result<(PathBuf, String)> {
    let (plain, share): (Vec<usize>, Vec<usize>) =
        (0..grid.runs.len()).partition(|&i| pairs_with(grid, &grid.runs[i]).is_none());
    let script = slurm_script(grid, seeds, out, opts, &plain, "sweep.sbatch")?;
    if grid.trunk.is_none() && share.is_empty() {
        return Ok((script.clone(), format!("sbatch {}", shell_quote(&script))));
    }
    let mut text = format!(
        "#!/bin/sh\n\
         # deer sweep {name}: the trunks' array, the runs' once it has ended well, the timing controls' last\n\
         set -e\n",
        name = grid.name
    );
    let after = match grid.trunk.as_deref() {
        Some(tg) => {
            let all: Vec<usize> = (0..tg.runs.len()).collect();
            let trunks = slurm_script(tg, seeds, out, opts, &all, "sweep.sbatch")?;
            text.push_str(&format!(
                "trunks=$(sbatch --parsable {t})\necho \"trunks: job ${{trunks%%;*}}\"\n",
                t = shell_quote(&std::path::absolute(&trunks)?)
            ));
            "--dependency=afterok:${trunks%%;*} "
        }
        None => "",
    };
    text.push_str(&format!(
        "runs=$(sbatch --parsable {after}{b})\necho \"runs: job ${{runs%%;*}}\"\n",
        b = shell_quote(&std::path::absolute(&script)?)
    ));
    if !share.is_empty() {
        let controls = slurm_script(grid, seeds, out, opts, &share, "share.sbatch")?;
        text.push_str(&format!(
            "sbatch --dependency=afterok:${{runs%%;*}} {c}\n",
            c = shell_quote(&std::path::absolute(&controls)?)
        ));
    }
    let path = script.with_file_name("submit.sh");
    crate::checkpoint::write_atomic(&path, text.as_bytes())?;
    Ok((path.clone(), format!("sh {}", shell_quote(&path))))
}

/// Slurm's array list of run indices, in ranges (`0-4,6,8-9`).
fn array_spec(indices: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let mut j = i;
        while j + 1 < indices.len() && indices[j + 1] == indices[j] + 1 {
            j += 1;
        }
        parts.push(match i == j {
            true => indices[i].to_string(),
            false => format!("{}-{}", indices[i], indices[j]),
        });
        i = j + 1;
    }
    parts.join(",")
}

fn slurm_script(
    grid: &Grid,
    seeds: &str,
    out: &Path,
    opts: &SlurmOptions,
    indices: &[usize],
    file: &str,
) -> Result<PathBuf> {
    opts.check()?;
    let abs = |p: &Path| -> Result<PathBuf> {
        std::path::absolute(p).with_context(|| format!("making {} absolute", p.display()))
    };
    let exe = std::env::current_exe().context("finding the deer executable")?;
    let (out_abs, grid_abs) = (abs(out)?, abs(&grid.path)?);
    for (what, p) in [
        ("--out", &out_abs),
        ("the grid's path", &grid_abs),
        ("the deer executable's path", &exe),
    ] {
        slurm_safe(what, p)?;
    }
    write_manifest(out, grid)?;
    let dir = out_abs.join(&grid.name);
    let n = indices.len();
    let q = shell_quote;
    let script = format!(
        "#!/bin/bash\n\
         # deer sweep {name}: {n} runs (index -> run: runs.tsv). Submit with: sbatch {sb}\n\
         #SBATCH --job-name=deer-{name}\n\
         #SBATCH --array={array}\n\
         {extra}\
         #SBATCH --requeue\n\
         #SBATCH --open-mode=append\n\
         #SBATCH --output={dir}/slurm-%A_%a.out\n\
         #SBATCH --signal=B:TERM@120\n\
         export RAYON_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-{cpus}}}\"\n\
         exec {exe} sweep {grid} --seeds {seeds} --out {out} --only \"$SLURM_ARRAY_TASK_ID\"\n",
        name = grid.name,
        extra = opts.lines(),
        cpus = opts.cpus,
        sb = q(&dir.join(file)),
        array = array_spec(indices),
        dir = dir.display(),
        exe = q(&exe),
        grid = q(&grid_abs),
        out = q(&out_abs),
    );
    let path = dir.join(file);
    crate::checkpoint::write_atomic(&path, script.as_bytes())?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))?;
    }
    Ok(path)
}
