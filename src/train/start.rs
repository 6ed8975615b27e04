//! How a run begins, in one path for every kind of start: a fresh run from a config, a resumed one
//! from its checkpoint, and a branch from another run's checkpoint. Each resolves its config (the
//! command line's flags applied to every kind), checks the memory budget once, holds the run
//! directory's lock before writing anything into it, records the device, opens the logs at the
//! right place and builds the trainer; a resumed run's checkpoint must be the run's own.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::logs::{LogBytes, LogMarks, Logs};
use super::rows::RewardRow;
use super::run::{Outcome, Trainer};
use super::state::{Header, next_checkpoint};
use crate::agent::device::{self, DeviceChoice};
use crate::checkpoint;
use crate::config::Config;
use crate::gpu::{GpuContext, PriorityBackend};
use crate::lock::DirLock;
use crate::run_dir::{BRANCH, CHECKPOINT, CONFIG, DEVICE, EPISODES, EVAL, METRICS, REWARDS, RUN_ID};

/// How a run begins.
pub enum Start {
    /// A new run from a config, in a new directory under `out`.
    Fresh { cfg: Config, out: PathBuf },
    /// A new run from a config in `dir` (a sweep's run directory), whose lock the caller holds.
    Into {
        cfg: Config,
        dir: PathBuf,
        lock: DirLock,
    },
    /// Continue the run in `dir` from its checkpoint; `set` may change total_steps and train.*.
    Resume { dir: PathBuf, set: Vec<String> },
    /// A new run under `out` from `trunk`'s checkpoint, `set` applied to the trunk's config.
    Branch {
        trunk: PathBuf,
        set: Vec<String>,
        out: PathBuf,
    },
    /// A branch from `trunk`'s checkpoint in `dir` (a sweep's run directory), whose lock the caller holds.
    BranchInto {
        trunk: PathBuf,
        set: Vec<String>,
        dir: PathBuf,
        lock: DirLock,
    },
}

/// Where a branch's directory comes from: a new one under a folder, or one the caller locked.
enum Place {
    Under(PathBuf),
    Into(PathBuf, DirLock),
}

/// What the command line sets for every kind of start (over the config's `train.*`).
#[derive(Clone, Copy, Debug, Default)]
pub struct StartFlags {
    pub device: Option<DeviceChoice>,
    pub priority_backend: Option<PriorityBackend>,
}

impl StartFlags {
    fn apply(&self, cfg: &mut Config) {
        if let Some(d) = self.device {
            cfg.train.device = d;
        }
        if let Some(p) = self.priority_backend {
            cfg.train.priority_backend = p;
        }
    }
}

/// Where the run's state comes from.
enum Origin {
    Fresh,
    /// The run's checkpoint and header, and whether `--set` changed its config.
    Resume(checkpoint::Reader, Header, bool),
    /// The trunk's checkpoint and header, its reward stream (DEER), the branch point.
    Branch(checkpoint::Reader, Header, Vec<f64>, u64),
}

/// A run directory, locked, with its resolved config and where its state comes from.
struct Opened {
    cfg: Config,
    dir: PathBuf,
    lock: DirLock,
    origin: Origin,
}

/// Start a run and train it to its end (or a stop signal).
pub fn start(s: Start, flags: StartFlags) -> Result<Outcome> {
    let o = match s {
        Start::Fresh { mut cfg, out } => {
            flags.apply(&mut cfg);
            check_fresh(&cfg)?;
            let share = ShareStart::check(&cfg, &out, None)?;
            let (dir, lock) = new_run_dir(&out, &cfg, "")?;
            fresh(cfg, dir, lock, share)?
        }
        Start::Into { mut cfg, dir, lock } => {
            flags.apply(&mut cfg);
            check_fresh(&cfg)?;
            let share = ShareStart::check(&cfg, parent_of(&dir), None)?;
            fresh(cfg, dir, lock, share)?
        }
        Start::Resume { dir, set } => resume(&dir, &set, flags)?,
        Start::Branch { trunk, set, out } => branch(&trunk, &set, Place::Under(out), flags)?,
        Start::BranchInto {
            trunk,
            set,
            dir,
            lock,
        } => branch(&trunk, &set, Place::Into(dir, lock), flags)?,
    };
    let branch = matches!(o.origin, Origin::Branch(..)).then(|| o.dir.clone());
    let mut t = build(o).map_err(|e| match &branch {
        Some(dir) => discard(dir, e),
        None => e,
    })?;
    t.run()
}

/// A fresh run from `cfg` under `out`, with the config's own device settings (library users, tests).
pub fn train(cfg: &Config, out: &Path) -> Result<Outcome> {
    let fresh = Start::Fresh {
        cfg: cfg.clone(),
        out: out.to_path_buf(),
    };
    start(fresh, StartFlags::default())
}

/// A new run's config, checked before its directory exists: valid, and within the memory budget.
fn check_fresh(cfg: &Config) -> Result<()> {
    cfg.validate()?;
    super::budget::check(cfg)
}

/// The folder holding a run directory.
fn parent_of(dir: &Path) -> &Path {
    dir.parent().unwrap_or(Path::new("."))
}

/// The share trace of a run at its start (`train::share`): checked before anything is written (the
/// timing control's paired DEER run and its identity), written with the run's first files.
struct ShareStart {
    id: super::share::ShareIdentity,
    /// The timing control's DEER run.
    from: Option<PathBuf>,
    writes: bool,
}

impl ShareStart {
    /// `parent`: the folder the run directory is (or will be) in; `trunk`: its trunk's run id and
    /// the branch point.
    fn check(cfg: &Config, parent: &Path, trunk: Option<(&str, u64)>) -> Result<ShareStart> {
        let id = super::share::ShareIdentity::of(cfg, trunk);
        let from = match cfg.replay.sampler == crate::replay::SamplerKind::DeerShare {
            true => Some(super::share::check_source(cfg, parent, &id)?),
            false => None,
        };
        Ok(ShareStart {
            id,
            from,
            writes: super::share::writes_share(cfg),
        })
    }

    fn write(&self, dir: &Path) -> Result<()> {
        if let Some(from) = &self.from {
            super::share::attach(from, dir)?;
        }
        match self.writes {
            true => super::share::write_identity(dir, &self.id),
            false => Ok(()),
        }
    }
}

/// A new run in a locked, empty directory: its identity and config written.
fn fresh(cfg: Config, dir: PathBuf, lock: DirLock, share: ShareStart) -> Result<Opened> {
    write_identity(&dir)?;
    share.write(&dir)?;
    write(&dir.join(CONFIG), &cfg.to_toml())?;
    Ok(Opened {
        cfg,
        dir,
        lock,
        origin: Origin::Fresh,
    })
}

/// `out/<task>__<algo>__<sampler>[suffix]__s<seed>__<unix time>[-k]`, created and locked.
fn new_run_dir(out: &Path, cfg: &Config, suffix: &str) -> Result<(PathBuf, DirLock)> {
    let label = format!("{}__{}{suffix}", cfg.agent.algo.name(), cfg.replay.sampler.name());
    crate::run_dir::create(out, &cfg.env.task.to_string(), cfg.seed, &label)
}

/// A new run's identity: an id no other run has (time, process, a counter), in `run_id`.
fn write_identity(dir: &Path) -> Result<String> {
    static COUNT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?;
    let k = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let id = format!(
        "{:x}-{:08x}-{:x}-{k}",
        t.as_secs(),
        t.subsec_nanos(),
        std::process::id()
    );
    write(&dir.join(RUN_ID), &format!("{id}\n"))?;
    Ok(id)
}

/// A run directory's id.
pub(crate) fn read_identity(dir: &Path) -> Result<String> {
    let p = dir.join(RUN_ID);
    match std::fs::read_to_string(&p) {
        Ok(s) => Ok(s.trim().to_string()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
            "{}: no {RUN_ID} file: a run directory from before runs had ids, which this build does \
             not continue (its logs still report)",
            dir.display()
        ),
        Err(e) => Err(e).with_context(|| format!("reading {}", p.display())),
    }
}

/// A run directory's small file, written whole: atomically (a link at `path` is replaced, never
/// written through).
fn write(path: &Path, text: &str) -> Result<()> {
    checkpoint::write_atomic(path, text.as_bytes())
}

/// `--resume DIR`: lock the directory first, then read and check its checkpoint and config; nothing
/// in it is written here (`build` writes once every check has passed).
fn resume(dir: &Path, set: &[String], flags: StartFlags) -> Result<Opened> {
    if !dir.is_dir() {
        bail!("--resume {}: no such run directory", dir.display());
    }
    // a copy made of links would be written through, into the run it points at: refused before
    // even the lock file is opened
    refuse_links(dir)?;
    // the lock is taken before anything is read, and the holder written only once every check passed
    let lock = DirLock::take(dir, "run directory")?;
    check_provenance(dir, "--resume")?;
    let reader = open_checkpoint(dir, "--resume")?;
    let path = dir.join(CONFIG);
    let text = crate::csvio::read_text(&path, "config")?;
    let what = || format!("config {}", path.display());
    let stored = Config::parse(&text, &[]).with_context(what)?;
    let mut cfg = Config::parse(&text, set).with_context(what)?;
    flags.apply(&mut cfg);
    if !cfg.same_experiment(&stored) {
        bail!("--set on --resume may change only total_steps and train.* keys");
    }
    let header = checked_header(&reader)?;
    check_identity(dir, &reader, &header, &stored)?;
    let at = env_step_of(&reader)?;
    if at > cfg.total_steps {
        bail!(
            "--resume {}: the run is at step {at} already; total_steps = {} would end it before that",
            dir.display(),
            cfg.total_steps
        );
    }
    super::budget::check(&cfg)?;
    let changed = cfg != stored;
    Ok(Opened {
        cfg,
        dir: dir.to_path_buf(),
        lock,
        origin: Origin::Resume(reader, header, changed),
    })
}

/// No entry of a run directory (nor of its priorities/) is a symbolic link.
fn refuse_links(dir: &Path) -> Result<()> {
    for d in [dir.to_path_buf(), dir.join(crate::run_dir::PRIORITIES)] {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_symlink()) {
                bail!(
                    "{}: {} is a symbolic link; deer continues only runs whose files are their own \
                     (was the directory copied with `cp -s`? copy it with `cp -r`)",
                    dir.display(),
                    e.path().display()
                );
            }
        }
    }
    Ok(())
}

/// A run's provenance must read (a run that cannot be reported is not continued: its compute would
/// be lost) and, where it exists, must record the start that made its checkpoint.
fn check_provenance(dir: &Path, what: &str) -> Result<()> {
    let segments = crate::provenance::read(dir).with_context(|| {
        format!(
            "{what} {}: its provenance.jsonl does not read (the run could not be reported)",
            dir.display()
        )
    })?;
    // (a run from before provenance was kept has no file at all)
    if segments.is_empty() && dir.join(crate::run_dir::PROVENANCE).exists() {
        bail!(
            "{what} {}: its provenance.jsonl records no start, but the run has a checkpoint (the file was \
             emptied)",
            dir.display()
        );
    }
    Ok(())
}

/// A checkpoint to resume must be this run's: the run id it records is the directory's, and it was
/// written under the directory's experiment (seed, env, agent, replay).
fn check_identity(dir: &Path, r: &checkpoint::Reader, h: &Header, stored: &Config) -> Result<()> {
    let mine = read_identity(dir)?;
    if mine != h.run_id {
        bail!(
            "--resume {}: the checkpoint belongs to another run (run id {}, this directory's is {mine}): \
             was {CHECKPOINT} copied in from another run directory?",
            dir.display(),
            h.run_id
        );
    }
    if !checkpoint_config(r)?.same_experiment(stored) {
        bail!(
            "--resume {}: the checkpoint was written under another config (env, agent, replay or seed \
             differ from config.toml)",
            dir.display()
        );
    }
    Ok(())
}

/// `--branch TRUNK`: the trunk's checkpoint and config, the branch's checks, then a new directory
/// holding the trunk's logs up to the checkpoint.
fn branch(trunk: &Path, set: &[String], place: Place, flags: StartFlags) -> Result<Opened> {
    check_provenance(trunk, "--branch")?;
    let reader = open_checkpoint(trunk, "--branch")?;
    let trunk_cfg = checkpoint_config(&reader)?;
    let mut cfg = Config::parse(&trunk_cfg.to_toml(), set).context("--branch: the branch's config")?;
    flags.apply(&mut cfg);
    let header = checked_header(&reader)?;
    let at = env_step_of(&reader)?;
    check_branch(&trunk_cfg, &cfg, at)?;
    super::budget::check(&cfg)?;
    let rewards = match cfg.replay.sampler.is_deer() {
        true => trunk_rewards(trunk, &cfg, at)?,
        false => Vec::new(),
    };
    let parent = match &place {
        Place::Under(out) => out.clone(),
        Place::Into(dir, _) => parent_of(dir).to_path_buf(),
    };
    let share = ShareStart::check(&cfg, &parent, Some((&header.run_id, at)))?;
    let (dir, lock) = match place {
        Place::Under(out) => new_run_dir(&out, &cfg, "__branch")?,
        Place::Into(dir, lock) => (dir, lock),
    };
    let filled = (|| {
        write_identity(&dir)?;
        share.write(&dir)?;
        copy_trunk_logs(trunk, &dir, &header)?;
        write(&dir.join(CONFIG), &cfg.to_toml())?;
        write(
            &dir.join(BRANCH),
            &format!("trunk {}\nstep {at}\n", trunk.display()),
        )
    })();
    if let Err(e) = filled {
        return Err(discard(&dir, e));
    }
    Ok(Opened {
        cfg,
        dir,
        lock,
        origin: Origin::Branch(reader, header, rewards, at),
    })
}

/// A refused branch leaves no folder behind: its half-built directory is removed.
fn discard(dir: &Path, e: anyhow::Error) -> anyhow::Error {
    match std::fs::remove_dir_all(dir) {
        Ok(()) => e,
        Err(r) => e.context(format!(
            "(and removing the half-built branch {} failed: {r})",
            dir.display()
        )),
    }
}

/// A checkpoint's header, its counters checked against what the checkpoint itself records (the env
/// step, the buffer's count, the largest replay ratio the run trained under: a later `--set` of
/// the ratio changes only what comes after), with that ratio bound filled in.
fn checked_header(r: &checkpoint::Reader) -> Result<Header> {
    let mut h: Header = r.json("counters").context(
        "the checkpoint's header (one from before runs had ids lacks `run_id` and is not read by this build)",
    )?;
    let [inserted] = r.fixed::<u64, 1>("buffer.inserted")?;
    let bound = h.ratio_bound(checkpoint_config(r)?.train.replay_ratio);
    h.check(env_step_of(r)?, inserted, bound)?;
    h.counters.ratio_bound = Some(bound.to_bits());
    Ok(h)
}

/// The trunk's reward stream from learning's start to the branch point (a DEER branch warms its
/// detector with it).
fn trunk_rewards(trunk: &Path, cfg: &Config, at: u64) -> Result<Vec<f64>> {
    let path = trunk.join(REWARDS);
    let rows: Vec<RewardRow> = crate::csvio::read_rows(&path).with_context(|| {
        "--branch: a DEER branch warms its detector with the trunk's rewards.csv (train.log_rewards = true)"
    })?;
    let learning = |r: &&RewardRow| r.global_step > cfg.train.learning_starts && r.global_step <= at;
    Ok(rows.iter().filter(learning).map(|r| r.reward).collect())
}

fn copy_trunk_logs(trunk: &Path, dir: &Path, h: &Header) -> Result<()> {
    let b = h.log_bytes;
    for (name, bytes) in [
        (EPISODES, b.episodes),
        (METRICS, b.metrics),
        (EVAL, b.eval),
        (REWARDS, b.rewards),
    ] {
        copy_log(&trunk.join(name), &dir.join(name), bytes)?;
    }
    super::tensorboard::copy_events(trunk, dir, b.tensorboard)
}

/// The device, the refresh backend, the logs and the trainer, then the state the origin holds.
/// Every check comes before the first byte written into an existing run directory (the device, the
/// logs a resume continues); then the logs are reopened, the trainer restored, and the config, the
/// device and the provenance recorded.
fn build(o: Opened) -> Result<Trainer> {
    let Opened {
        cfg,
        dir,
        mut lock,
        origin,
    } = o;
    let chosen = device::choose(cfg.train.device)?;
    crate::train::log::progress_line(&format!("device: {} ({})", chosen.kind, chosen.reason));
    let refresh = RefreshChoice::choose(&cfg)?;
    let marks = log_marks(&origin, &cfg);
    if let Some(m) = marks {
        Logs::verify(&dir, &cfg, m)?;
    }
    lock.record_holder()?;
    remove_scratch(&dir)?;
    let logs = Logs::open(&dir, &cfg, marks)?;
    let run_id = read_identity(&dir)?;
    let every = cfg.train.checkpoint_every;
    let mut t = Trainer::build(&cfg, &dir, &chosen, refresh.context, logs, lock, run_id)?;
    let (start, rewrite) = match &origin {
        Origin::Fresh => ("fresh", false),
        Origin::Resume(.., changed) => ("resume", *changed),
        Origin::Branch(..) => ("branch", false),
    };
    match origin {
        Origin::Fresh => {}
        Origin::Resume(r, h, _) => {
            t.restore(&r, h)?;
            let (step, stored) = (t.global_step(), t.c.next_checkpoint);
            t.c.next_checkpoint = next_checkpoint(every, step, Some(stored));
            crate::train::log::progress_line(&format!("resuming {} at step {step}", dir.display()));
        }
        Origin::Branch(r, h, rewards, at) => {
            t.restore_branch(&r, h, &rewards)?;
            t.c.next_checkpoint = next_checkpoint(every, at, None);
            crate::train::log::progress_line(&format!("branching at step {at} into {}", dir.display()));
        }
    }
    if rewrite {
        write(&dir.join(CONFIG), &cfg.to_toml())?;
    }
    record_device(&dir, &chosen, &refresh.reason)?;
    crate::provenance::append(&dir, start, t.global_step())?;
    Ok(t)
}

/// Remove the scratch files an atomic write left when its process was killed mid-write (every
/// `*.tmp` in the run directory: checkpoint.bin.tmp, policy.safetensors.<pid>-<n>.tmp from burn's
/// store, a video's); the lock is held, so no writer of this run is alive to finish them.
fn remove_scratch(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))?;
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "tmp") && p.is_file() {
            std::fs::remove_file(&p)
                .with_context(|| format!("removing the stale scratch file {}", p.display()))?;
        }
    }
    Ok(())
}

/// Where the origin's logs are reopened: none for a fresh run; a resume's at its checkpoint; a
/// branch's copies of the trunk's logs (rewards.csv only when the branch logs it too), DEER's
/// detector.csv afresh.
fn log_marks(origin: &Origin, cfg: &Config) -> Option<LogMarks> {
    match origin {
        Origin::Fresh => None,
        Origin::Resume(_, h, _) => Some(LogMarks {
            bytes: h.log_bytes,
            crcs: h.log_crcs,
        }),
        Origin::Branch(_, h, _, _) => Some(LogMarks {
            bytes: LogBytes {
                detector: 0,
                share: 0,
                rewards: if cfg.train.log_rewards {
                    h.log_bytes.rewards
                } else {
                    0
                },
                ..h.log_bytes
            },
            crcs: h.log_crcs.map(|c| LogBytes {
                detector: 0,
                share: 0,
                ..c
            }),
        }),
    }
}

/// Where DEER's refreshes run: a GPU context or the CPU path, and why.
struct RefreshChoice {
    context: Option<GpuContext>,
    reason: String,
}

impl RefreshChoice {
    /// Open a device only for DEER samplers (the others never refresh).
    fn choose(cfg: &Config) -> Result<RefreshChoice> {
        if !cfg.replay.sampler.is_deer() {
            return Ok(RefreshChoice {
                context: None,
                reason: "no refreshes (not a DEER sampler)".into(),
            });
        }
        let (context, reason) = GpuContext::for_backend(cfg.train.priority_backend)?;
        crate::train::log::progress_line(&format!("priority refresh: {reason}"));
        Ok(RefreshChoice { context, reason })
    }
}

fn record_device(dir: &Path, chosen: &device::Chosen, reason: &str) -> Result<()> {
    write(
        &dir.join(DEVICE),
        &format!("{}\n{}\npriority refresh: {reason}\n", chosen.kind, chosen.reason),
    )
}

/// A run directory's checkpoint: `checkpoint.bin`, or, when that one is missing or corrupt, the
/// previous one kept beside it (with a warning naming what was wrong). Something at the
/// checkpoint's path that is not a file is an error: the run could not write its checkpoints.
pub(crate) fn open_checkpoint(dir: &Path, what: &str) -> Result<checkpoint::Reader> {
    let main = dir.join(CHECKPOINT);
    let prev = checkpoint::previous(&main);
    for p in [&main, &prev] {
        if p.exists() && !p.is_file() {
            bail!(
                "{what} {}: {} is not a file (a directory?): move it away; checkpoints are written there",
                dir.display(),
                p.display()
            );
        }
    }
    if !main.is_file() && !prev.is_file() {
        bail!(
            "{what} {}: no {CHECKPOINT} in it (checkpoints are written every train.checkpoint_every steps, \
             on a stop signal and at the end)",
            dir.display()
        );
    }
    let first = match main.is_file() {
        true => checkpoint::Reader::open(&main),
        false => Err(anyhow::anyhow!("{} is missing", main.display())),
    };
    match first {
        Ok(r) => Ok(r),
        Err(e) if prev.is_file() => {
            let r = checkpoint::Reader::open(&prev)
                .with_context(|| format!("{what}: {e:#}; the previous checkpoint is not usable either"))?;
            tracing::warn!("{e:#}; using the previous checkpoint {}", prev.display());
            Ok(r)
        }
        Err(e) => Err(e),
    }
}

/// The config a checkpoint was written under.
pub(crate) fn checkpoint_config(r: &checkpoint::Reader) -> Result<Config> {
    let text = std::str::from_utf8(r.bytes(CONFIG)?).context("checkpoint config is not UTF-8")?;
    Config::parse(text, &[]).context("the checkpoint's config")
}

/// What a branch may change against its trunk: the replay sampler and its settings, total_steps,
/// train.*, and physics changes scheduled after the branch point. Everything that made the trunk's
/// history (seed, task, copies, agent, buffer size, earlier changes) must be the trunk's.
fn check_branch(trunk: &Config, branch: &Config, at: u64) -> Result<()> {
    let past = |c: &Config| -> Vec<crate::env::PhysicsChange> {
        c.env
            .changes
            .iter()
            .filter(|ch| ch.at_step < at)
            .cloned()
            .collect()
    };
    let (te, be) = (&trunk.env, &branch.env);
    let differs = [
        ("seed", trunk.seed != branch.seed),
        ("env.task", te.task != be.task),
        ("env.num_envs", te.num_envs != be.num_envs),
        ("env.apply", te.apply != be.apply),
        ("env.changes before the branch point", past(trunk) != past(branch)),
    ];
    if let Some((what, _)) = differs.iter().find(|d| d.1) {
        bail!(
            "--branch: {what} differs from the trunk's; a branch keeps the trunk's history (the seed, \
             env.task, env.num_envs, env.apply and the physics changes before step {at}); changes from \
             step {at} on may differ"
        );
    }
    if trunk.agent != branch.agent || trunk.replay.capacity != branch.replay.capacity {
        bail!(
            "--branch: agent.* and replay.capacity must be the trunk's (the networks and the buffer carry over)"
        );
    }
    if branch.total_steps <= at {
        bail!(
            "--branch: total_steps = {} must be past the branch point (step {at})",
            branch.total_steps
        );
    }
    Ok(())
}

/// Copy a trunk log into the branch's directory, cut to its length at the checkpoint.
fn copy_log(from: &Path, to: &Path, bytes: u64) -> Result<()> {
    if bytes == 0 {
        return Ok(());
    }
    let data = crate::files::read(from, "--branch: log", crate::files::Kind::Log)?;
    if (data.len() as u64) < bytes {
        bail!(
            "--branch: {} is shorter than its checkpoint recorded",
            from.display()
        );
    }
    std::fs::write(to, &data[..bytes as usize]).with_context(|| format!("writing {}", to.display()))
}

/// The global env step a checkpoint was written at.
pub(crate) fn env_step_of(r: &checkpoint::Reader) -> Result<u64> {
    let [step] = r.fixed::<u64, 1>("env.global_step")?;
    Ok(step)
}
