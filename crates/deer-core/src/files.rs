//! The one way deer reads a file whole: regular files only (a FIFO, device or socket is refused
//! naming the path, before anything can block on it), at most a cap per kind of file (an error
//! that says the cap, before anything is allocated for it).

use std::fs::File;
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;

use anyhow::{Context, Result, bail};

/// What a file is read as, with the most bytes deer reads of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Configs, grids, run configs, provenance and summaries: 64 MiB.
    Text,
    /// Logs (CSV, TensorBoard events), reward streams, policies: 4 GiB.
    Log,
    /// Checkpoints: 256 GiB (a replay buffer of many millions of transitions).
    Checkpoint,
}

impl Kind {
    pub fn cap(self) -> u64 {
        match self {
            Kind::Text => 64 << 20,
            Kind::Log => 4 << 30,
            Kind::Checkpoint => 256 << 30,
        }
    }
}

fn file_type_name(t: std::fs::FileType) -> &'static str {
    if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Open `path` for reading if it is a regular file: opened without blocking (a FIFO's open would
/// wait for a writer), then checked on the open descriptor; returns it with its length.
pub fn open_regular(path: &Path, what: &str) -> Result<(File, u64)> {
    let f = match std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            bail!("{what} {}: missing", path.display())
        }
        Err(e) => return Err(e).with_context(|| format!("{what} {}: cannot read it", path.display())),
    };
    let len = regular_len(&f, path, what, "reads")?;
    Ok((f, len))
}

/// The length of the open file `f` (opened from `path`), or an error naming what it is when it is
/// not a regular file (`verb`: what deer does with files, "reads" or "writes").
fn regular_len(f: &File, path: &Path, what: &str, verb: &str) -> Result<u64> {
    let meta = f
        .metadata()
        .with_context(|| format!("{what} {}: cannot inspect it", path.display()))?;
    if !meta.file_type().is_file() {
        bail!(
            "{what} {}: is {}; deer {verb} only regular files",
            path.display(),
            file_type_name(meta.file_type())
        );
    }
    Ok(meta.len())
}

/// Open `path` to write in place (`options`: append, or write without truncating), refusing a
/// symbolic link there (O_NOFOLLOW: a run directory copied with `cp -s` would otherwise be written
/// through, into the run it points at) and anything but a regular file.
pub fn open_for_writing(path: &Path, options: &mut std::fs::OpenOptions, what: &str) -> Result<File> {
    let f = match options
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => bail!(
            "{what} {}: is a symbolic link; deer writes only the files of its own directories \
             (was the directory copied with `cp -s`?)",
            path.display()
        ),
        Err(e) => {
            return Err(e).with_context(|| format!("{what} {}: cannot open it to write", path.display()));
        }
    };
    regular_len(&f, path, what, "writes")?;
    Ok(f)
}

/// Read a regular file whole, refusing one over `kind`'s cap.
pub fn read(path: &Path, what: &str, kind: Kind) -> Result<Vec<u8>> {
    let (f, len) = open_regular(path, what)?;
    let cap = kind.cap();
    if len > cap {
        bail!(
            "{what} {}: {len} bytes, over the {} MiB deer reads of such a file",
            path.display(),
            cap >> 20
        );
    }
    let mut data = Vec::with_capacity(len as usize);
    // take: a file that grows while it is read stops at the cap all the same
    f.take(cap + 1)
        .read_to_end(&mut data)
        .with_context(|| format!("{what} {}: cannot read it", path.display()))?;
    if data.len() as u64 > cap {
        bail!(
            "{what} {}: grew past the {} MiB deer reads of such a file",
            path.display(),
            cap >> 20
        );
    }
    Ok(data)
}

/// Read a regular UTF-8 text file whole (`read`, then a UTF-8 check naming the first bad byte).
pub fn read_text(path: &Path, what: &str, kind: Kind) -> Result<String> {
    String::from_utf8(read(path, what, kind)?).map_err(|e| {
        anyhow::anyhow!(
            "{what} {}: not UTF-8 text (byte {} is not valid UTF-8): is it the right file?",
            path.display(),
            e.utf8_error().valid_up_to()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_and_a_device_are_refused_without_blocking() {
        let dir = std::env::temp_dir().join(format!("deer-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path; mkfifo only creates the node
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read(&fifo, "config", Kind::Text).unwrap_err().to_string();
        assert!(e.contains("is a FIFO; deer reads only regular files"), "{e}");
        let e = read(Path::new("/dev/zero"), "config", Kind::Text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("/dev/zero: is a character device"), "{e}");
        let e = read(&dir, "config", Kind::Text).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_over_its_cap_is_refused_saying_the_cap() {
        let dir = std::env::temp_dir().join(format!("deer-files-cap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("big.toml");
        let f = File::create(&p).unwrap();
        f.set_len(Kind::Text.cap() + 1).unwrap(); // sparse: no disk used
        let e = read(&p, "config", Kind::Text).unwrap_err().to_string();
        assert!(e.contains("67108865 bytes, over the 64 MiB"), "{e}");
        f.set_len(5).unwrap();
        assert_eq!(read(&p, "config", Kind::Text).unwrap(), vec![0; 5]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
