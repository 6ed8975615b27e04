//! One writer per run directory (and per sweep folder): an exclusive lock (std's `File::try_lock`,
//! a `flock`) on `<dir>/.lock` held for the writer's lifetime, with the holder's PID inside for the
//! message a second writer gets.
//! The kernel drops the lock when its process ends in any way (kill -9 included), so a lock left by
//! a dead process is simply taken over. A new run directory is created under a name no other run
//! holds (`create_dir`, with a suffix when the name is taken) and locked before anything is written
//! into it.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};

/// An exclusive lock on a directory, released when dropped (or when the process ends).
#[derive(Debug)]
pub struct DirLock {
    file: File,
}

/// A new directory `parent/<name>` (or `<name>-2`, `-3`, ... when taken: two runs started in the
/// same second), created atomically and locked before the caller writes into it.
pub(crate) fn create_unique(parent: &Path, name: &str) -> Result<(std::path::PathBuf, DirLock)> {
    fits(parent, name)?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    for k in 1..10_000u32 {
        let dir = match k {
            1 => parent.join(name),
            k => parent.join(format!("{name}-{k}")),
        };
        match std::fs::create_dir(&dir) {
            Ok(()) => {
                let lock = DirLock::acquire(&dir, "run directory")?;
                return Ok((dir, lock));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating run directory {}", dir.display())),
        }
    }
    bail!(
        "{}: 10 000 run directories named {name}-*: choose another --out",
        parent.display()
    )
}

/// The deepest file a run directory holds (a priority log), below its name with the longest suffix
/// `create_unique` gives it.
const DEEPEST: &str = "-9999/priorities/step_18446744073709551615.csv.tmp";

/// Whether a run directory `name` under `parent` can hold every file a run writes: each part of the
/// path at most 255 bytes and the whole under the 4096 a path may have, checked before anything is
/// created (a refused start leaves no folder behind).
fn fits(parent: &Path, name: &str) -> Result<()> {
    let abs = std::path::absolute(parent).unwrap_or_else(|_| parent.to_path_buf());
    let deepest = abs.join(format!("{name}{DEEPEST}"));
    let long_part = deepest.components().any(|c| c.as_os_str().len() > 255);
    if long_part || deepest.as_os_str().len() >= 4096 {
        bail!(
            "--out {}: too long for a run directory under it ({} bytes with the run's name and files; a path \
             may have 4095, and each part of it 255)",
            parent.display(),
            deepest.as_os_str().len()
        );
    }
    Ok(())
}

/// Whether another process holds `dir`'s lock now (a directory with no lock file is held by none);
/// nothing is created or written.
pub(crate) fn held_elsewhere(dir: &Path) -> bool {
    let Ok(f) = File::open(dir.join(crate::run_dir::LOCK)) else {
        return false;
    };
    matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock))
}

impl DirLock {
    /// Take the lock on `dir` (created if needed) and record this process as its holder, or fail
    /// naming the process that holds it.
    pub(crate) fn acquire(dir: &Path, what: &str) -> Result<DirLock> {
        let mut lock = DirLock::take(dir, what)?;
        lock.record_holder()?;
        Ok(lock)
    }

    /// Take the lock without writing anything (a start that may still be refused leaves the
    /// directory byte for byte as it was); `record_holder` names this process once it writes.
    pub(crate) fn take(dir: &Path, what: &str) -> Result<DirLock> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join(crate::run_dir::LOCK);
        let mut f = crate::files::open_for_writing(
            &path,
            std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false),
            "lock file",
        )?;
        // std's exclusive, non-blocking lock: flock(LOCK_EX | LOCK_NB) on Linux
        match f.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = f.read_to_string(&mut holder);
                bail!(
                    "{what} {} is in use by another deer process (PID {}): wait for it to finish or stop it",
                    dir.display(),
                    holder.trim().lines().next().unwrap_or("unknown")
                );
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("locking {}", path.display()));
            }
        }
        Ok(DirLock { file: f })
    }

    /// Write this process's PID into the lock file (what a second writer's refusal names).
    pub(crate) fn record_holder(&mut self) -> Result<()> {
        let f = &mut self.file;
        f.set_len(0)?;
        f.rewind()?;
        writeln!(f, "{}", std::process::id())?;
        f.flush()?;
        Ok(())
    }
}
