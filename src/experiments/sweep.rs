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
            // take the directory's lock before clearing it: a live writer keeps it
            let lock = crate::lock::DirLock::acquire(&dir, "run directory")?;
            clear_except_lock(&dir)?;
            let into = Start::Into {
                cfg: spec.config.clone(),
                dir: dir.clone(),
                lock,
            };
            start(into, StartFlags::default())?
        }
    };
    Ok((st, outcome.interrupted))
}

/// Remove everything in a run directory but its lock file (a run left without a checkpoint).
fn clear_except_lock(dir: &Path) -> Result<()> {
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = e?.path();
        if p.file_name().is_some_and(|n| n == ".lock") {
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
}

/// Run every unfinished run of the grid, `jobs` at a time, each as `deer sweep GRID --seeds S --out
/// OUT --only I` with its output appended to `<run dir>/sweep.log`.
pub fn sweep_local(grid: &Grid, seeds: &str, out: &Path, jobs: usize) -> Result<SweepSummary> {
    if jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let _lock = crate::lock::DirLock::acquire(&out.join(&grid.name), "sweep folder")?;
    write_manifest(out, grid)?;
    let exe = std::env::current_exe().context("finding the deer executable")?;
    let mut summary = SweepSummary::default();
    let pending = pending_runs(grid, out, &mut summary)?;
    crate::train::log::progress_line(&format!(
        "sweep {}: {} runs, {} finished already, {} to run ({} to resume), {} at a time",
        grid.name,
        grid.runs.len(),
        summary.skipped.len(),
        pending.len(),
        pending.iter().filter(|p| p.2 == RunState::Resumable).count(),
        jobs
    ));
    let bar = progress_bar(pending.len());
    let mut queue = pending.into_iter();
    let mut running: Vec<Running> = Vec::new();
    loop {
        while running.len() < jobs && !crate::signals::stop_requested() {
            let Some((i, spec, st)) = queue.next() else { break };
            running.push((spawn_run(&exe, grid, seeds, out, i, spec, st)?, spec, st));
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        if crate::signals::stop_requested() && !summary.interrupted {
            summary.interrupted = true;
            pass_stop_on(&running);
        }
        running = reap(running, &mut summary, &bar, out, grid)?;
    }
    bar.finish_and_clear();
    Ok(summary)
}

/// A started run: its process, its spec, and whether it was resumed.
type Running<'g> = (Child, &'g RunSpec, RunState);

/// The runs still to do, with their index in the grid and their state; finished ones go to `skipped`.
fn pending_runs<'g>(
    grid: &'g Grid,
    out: &Path,
    summary: &mut SweepSummary,
) -> Result<Vec<(usize, &'g RunSpec, RunState)>> {
    let mut pending = Vec::new();
    for (i, spec) in grid.runs.iter().enumerate() {
        match state(&run_dir(out, grid, spec), spec)? {
            RunState::Done => summary.skipped.push(spec.id.clone()),
            st => pending.push((i, spec, st)),
        }
    }
    Ok(pending)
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

/// Start run `i` of the grid as a child `deer sweep --only i`, its output appended to its log.
fn spawn_run(
    exe: &Path,
    grid: &Grid,
    seeds: &str,
    out: &Path,
    i: usize,
    spec: &RunSpec,
    st: RunState,
) -> Result<Child> {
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
        .args(["--only", &i.to_string()])
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting run {}", spec.id))?;
    let how = if st == RunState::Resumable {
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
    for (c, _, _) in running {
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

/// Record the runs that ended (finished, resumed, interrupted or failed) and return the others.
fn reap<'g>(
    running: Vec<Running<'g>>,
    summary: &mut SweepSummary,
    bar: &indicatif::ProgressBar,
    out: &Path,
    grid: &Grid,
) -> Result<Vec<Running<'g>>> {
    let mut still = Vec::new();
    for (mut c, spec, st) in running {
        let Some(status) = c.try_wait()? else {
            still.push((c, spec, st));
            continue;
        };
        bar.inc(1);
        bar.set_message(spec.id.clone());
        match status.code() {
            Some(0) if st == RunState::Resumable => summary.resumed.push(spec.id.clone()),
            Some(0) => summary.finished.push(spec.id.clone()),
            Some(130) => summary.interrupted = true,
            _ => {
                let log = out.join(&grid.name).join(format!("{}.log", spec.id));
                crate::train::log::progress_line(&format!(
                    "{}: FAILED ({status}); see {}",
                    spec.id,
                    log.display()
                ));
                summary.failed.push((spec.id.clone(), status.to_string()));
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

pub fn slurm_script(grid: &Grid, seeds: &str, out: &Path, opts: &SlurmOptions) -> Result<PathBuf> {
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
    let n = grid.runs.len();
    let q = shell_quote;
    let script = format!(
        "#!/bin/bash\n\
         # deer sweep {name}: {n} runs (index -> run: runs.tsv). Submit with: sbatch {sb}\n\
         #SBATCH --job-name=deer-{name}\n\
         #SBATCH --array=0-{last}\n\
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
        sb = q(&dir.join("sweep.sbatch")),
        last = n - 1,
        dir = dir.display(),
        exe = q(&exe),
        grid = q(&grid_abs),
        out = q(&out_abs),
    );
    let path = dir.join("sweep.sbatch");
    crate::checkpoint::write_atomic(&path, script.as_bytes())?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))?;
    }
    Ok(path)
}
