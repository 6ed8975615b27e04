//! The checkpoint file: named sections of raw little-endian arrays and JSON, written to a temporary
//! file, fsynced, then renamed over the old one, so a crash mid-write never corrupts the last good
//! checkpoint.
//!
//! Layout: `DEERCKPT` + u32 version, then sections `(u32 name length, name, u64 payload length,
//! payload, u32 CRC-32C of name and payload)`, then the section count as a u64 trailer: a truncated
//! file is refused, and a section whose bytes changed is refused by name. Each save keeps the
//! previous checkpoint beside the new one (`<name>.prev`), so one bad write loses at most one
//! checkpoint interval.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};

const MAGIC: &[u8; 8] = b"DEERCKPT";
const VERSION: u32 = 2;

/// Collects sections in memory order; `save` writes them atomically.
#[derive(Default)]
pub struct Writer {
    sections: Vec<(String, Vec<u8>)>,
}

/// Plain numbers that are stored as their little-endian bytes.
pub trait Pod: Copy + Default {
    const SIZE: usize;
    fn put(self, out: &mut Vec<u8>);
    fn get(b: &[u8]) -> Self;
}

macro_rules! pod {
    ($($t:ty),*) => {$(
        impl Pod for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            fn put(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn get(b: &[u8]) -> Self {
                <$t>::from_le_bytes(b.try_into().expect("slice of the type's size"))
            }
        }
    )*};
}
pod!(f32, f64, u8, u32, u64);

impl Writer {
    pub fn new() -> Writer {
        Writer::default()
    }

    pub fn bytes(&mut self, name: &str, data: Vec<u8>) {
        debug_assert!(
            self.sections.iter().all(|(n, _)| n != name),
            "section {name} written twice"
        );
        self.sections.push((name.to_string(), data));
    }

    pub fn array<T: Pod>(&mut self, name: &str, data: &[T]) {
        let mut out = Vec::with_capacity(data.len() * T::SIZE);
        for &x in data {
            x.put(&mut out);
        }
        self.bytes(name, out);
    }

    pub fn json<S: serde::Serialize>(&mut self, name: &str, value: &S) -> Result<()> {
        let data = serde_json::to_vec(value).with_context(|| format!("serialising {name}"))?;
        self.bytes(name, data);
        Ok(())
    }

    /// The file's bytes: magic, version, each section with its name, length and CRC, the count.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut buf = Vec::with_capacity(
            20 + self
                .sections
                .iter()
                .map(|(n, d)| 12 + n.len() + d.len())
                .sum::<usize>(),
        );
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        for (name, data) in &self.sections {
            buf.extend_from_slice(&(name.len() as u32).to_le_bytes());
            buf.extend_from_slice(name.as_bytes());
            buf.extend_from_slice(&(data.len() as u64).to_le_bytes());
            buf.extend_from_slice(data);
            buf.extend_from_slice(&section_crc(name, data).to_le_bytes());
        }
        buf.extend_from_slice(&(self.sections.len() as u64).to_le_bytes());
        buf
    }

    /// Write to `path` atomically: `path.tmp`, fsync, rename, fsync the folder.
    pub fn save(&self, path: &Path) -> Result<u64> {
        let buf = self.to_bytes();
        write_keeping_previous(path, &buf)?;
        Ok(buf.len() as u64)
    }
}

fn section_crc(name: &str, data: &[u8]) -> u32 {
    let mut c = crate::crc::crc32c(name.as_bytes()).to_le_bytes().to_vec();
    c.extend_from_slice(&crate::crc::crc32c(data).to_le_bytes());
    crate::crc::crc32c(&c)
}

/// The previous checkpoint kept beside `path` (`checkpoint.bin` -> `checkpoint.bin.prev`).
pub fn previous(path: &Path) -> std::path::PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".prev");
    p.into()
}

/// `write_atomic`, first moving an existing `path` to `previous(path)`.
fn write_keeping_previous(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = write_tmp(path, bytes)?;
    if path.is_file()
        && let Err(e) = std::fs::rename(path, previous(path))
    {
        let _ = std::fs::remove_file(&tmp);
        return Err(anyhow::anyhow!(e).context(format!(
            "keeping {} as {} (the new file was not written)",
            path.display(),
            previous(path).display()
        )));
    }
    finish(&tmp, path)
}

/// Write `bytes` beside `path` in a temporary file and fsync it; on failure (a full disk) the partial
/// file is removed and the error names it.
fn write_tmp(path: &Path, bytes: &[u8]) -> Result<std::path::PathBuf> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let write = || -> std::io::Result<()> {
        // a link or a leftover at the scratch name is removed, never written through
        match std::fs::remove_file(&tmp) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    };
    if let Err(e) = write() {
        let _ = std::fs::remove_file(&tmp);
        return Err(anyhow::anyhow!(e).context(format!(
            "writing {} ({} bytes; the partial file was removed, {} is unchanged)",
            tmp.display(),
            bytes.len(),
            path.display()
        )));
    }
    Ok(tmp)
}

fn finish(tmp: &Path, path: &Path) -> Result<()> {
    if let Err(e) = std::fs::rename(tmp, path) {
        let _ = std::fs::remove_file(tmp);
        return Err(anyhow::anyhow!(e).context(format!(
            "writing {} (the temporary file was removed)",
            path.display()
        )));
    }
    if let Some(dir) = path.parent()
        && let Ok(d) = File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Write `bytes` to `path` atomically: a temporary file beside it, fsync, rename, fsync the folder;
/// a crash leaves either the old file or the new one, and a failed write leaves no partial file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = write_tmp(path, bytes)?;
    finish(&tmp, path)
}

/// A loaded checkpoint: its sections by name.
pub struct Reader {
    path: String,
    sections: HashMap<String, Vec<u8>>,
}

impl Reader {
    pub fn open(path: &Path) -> Result<Reader> {
        let raw = crate::files::read(path, "checkpoint", crate::files::Kind::Checkpoint)?;
        Reader::from_bytes(&path.display().to_string(), &raw)
    }

    /// Parse a checkpoint's bytes (`Writer::to_bytes`); `name` says where they came from in errors.
    pub fn from_bytes(name: &str, raw: &[u8]) -> Result<Reader> {
        let bad = |why: &str| anyhow::anyhow!("checkpoint {name} is not usable: {why}");
        if raw.len() < 20 || &raw[..8] != MAGIC {
            return Err(bad("not a deer checkpoint (bad header)"));
        }
        let version = u32::from_le_bytes(raw[8..12].try_into().unwrap());
        if version != VERSION {
            return Err(bad(&format!("version {version}, this deer reads {VERSION}")));
        }
        let mut at = 12usize;
        let mut sections = HashMap::new();
        let take = |at: &mut usize, n: usize| -> Result<&[u8]> {
            let end = at
                .checked_add(n)
                .filter(|&e| e <= raw.len())
                .ok_or_else(|| bad("truncated"))?;
            let s = &raw[*at..end];
            *at = end;
            Ok(s)
        };
        while raw.len() - at > 8 {
            let n = u32::from_le_bytes(take(&mut at, 4)?.try_into().unwrap()) as usize;
            let key = String::from_utf8(take(&mut at, n)?.to_vec()).map_err(|_| bad("bad section name"))?;
            let len = u64::from_le_bytes(take(&mut at, 8)?.try_into().unwrap()) as usize;
            let data = take(&mut at, len)?.to_vec();
            let crc = u32::from_le_bytes(take(&mut at, 4)?.try_into().unwrap());
            if crc != section_crc(&key, &data) {
                return Err(bad(&format!("section {key:?} is corrupt (checksum mismatch)")));
            }
            if sections.insert(key.clone(), data).is_some() {
                return Err(bad(&format!("section {key:?} appears twice")));
            }
        }
        let count = u64::from_le_bytes(take(&mut at, 8)?.try_into().unwrap());
        if count as usize != sections.len() || at != raw.len() {
            return Err(bad("truncated or corrupt (section count does not match)"));
        }
        Ok(Reader {
            path: name.to_string(),
            sections,
        })
    }

    pub fn bytes(&self, name: &str) -> Result<&[u8]> {
        self.sections
            .get(name)
            .map(|v| v.as_slice())
            .with_context(|| format!("checkpoint {} has no section {name}", self.path))
    }

    pub fn array<T: Pod>(&self, name: &str) -> Result<Vec<T>> {
        let b = self.bytes(name)?;
        if b.len() % T::SIZE != 0 {
            bail!("checkpoint {}: section {name} has a partial element", self.path);
        }
        Ok(b.chunks_exact(T::SIZE).map(T::get).collect())
    }

    /// A section of exactly `N` values (counters, RNG states).
    pub fn fixed<T: Pod, const N: usize>(&self, name: &str) -> Result<[T; N]> {
        let v = self.array::<T>(name)?;
        let n = v.len();
        <[T; N]>::try_from(v).map_err(|_| {
            anyhow::anyhow!(
                "checkpoint {}: section {name} holds {n} values, expected {N}",
                self.path
            )
        })
    }

    /// Read an array into `out`, which must have the stored length.
    pub fn array_into<T: Pod>(&self, name: &str, out: &mut [T]) -> Result<()> {
        let b = self.bytes(name)?;
        if b.len() != out.len() * T::SIZE {
            bail!(
                "checkpoint {}: section {name} holds {} values, expected {}",
                self.path,
                b.len() / T::SIZE,
                out.len()
            );
        }
        for (o, c) in out.iter_mut().zip(b.chunks_exact(T::SIZE)) {
            *o = T::get(c);
        }
        Ok(())
    }

    pub fn json<T: serde::de::DeserializeOwned>(&self, name: &str) -> Result<T> {
        serde_json::from_slice(self.bytes(name)?)
            .with_context(|| format!("checkpoint {}: section {name}", self.path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let dir = std::env::temp_dir().join(format!("deer-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.bin");
        let mut w = Writer::new();
        w.array("a", &[1.5f32, -2.0, f32::MIN_POSITIVE]);
        w.array("b", &[u64::MAX, 3]);
        w.json("c", &serde_json::json!({"x": 1})).unwrap();
        w.save(&path).unwrap();
        let r = Reader::open(&path).unwrap();
        assert_eq!(r.array::<f32>("a").unwrap(), vec![1.5, -2.0, f32::MIN_POSITIVE]);
        assert_eq!(r.array::<u64>("b").unwrap(), vec![u64::MAX, 3]);
        assert_eq!(r.json::<serde_json::Value>("c").unwrap()["x"], 1);
        assert!(format!("{:#}", r.bytes("d").unwrap_err()).contains("no section d"));
        let mut short = vec![0f32; 2];
        assert!(r.array_into("a", &mut short).is_err());
        let raw = std::fs::read(&path).unwrap();
        std::fs::write(&path, &raw[..raw.len() - 3]).unwrap();
        let e = format!("{:#}", Reader::open(&path).err().unwrap());
        assert!(e.contains("truncated") || e.contains("corrupt"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Serde helpers that store f64 values as their bit patterns, so JSON sections round-trip them
/// exactly (serde_json's default float parsing may be one ulp off).
pub mod bits {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(x.to_bits())
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(f64::from_bits(u64::deserialize(d)?))
    }

    /// The same for an optional pair of f64.
    pub mod opt_pair {
        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer>(x: &Option<(f64, f64)>, s: S) -> Result<S::Ok, S::Error> {
            match x {
                Some((a, b)) => s.collect_seq([a.to_bits(), b.to_bits()]),
                None => s.serialize_none(),
            }
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<(f64, f64)>, D::Error> {
            Ok(Option::<[u64; 2]>::deserialize(d)?.map(|[a, b]| (f64::from_bits(a), f64::from_bits(b))))
        }
    }

    /// The same for an optional f64.
    pub mod opt {
        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer>(x: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
            match x {
                Some(v) => s.serialize_some(&v.to_bits()),
                None => s.serialize_none(),
            }
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
            Ok(Option::<u64>::deserialize(d)?.map(f64::from_bits))
        }
    }

    /// The same for a sequence of f64.
    pub mod seq {
        use std::collections::VecDeque;

        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer>(x: &VecDeque<f64>, s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(x.iter().map(|v| v.to_bits()))
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<VecDeque<f64>, D::Error> {
            Ok(Vec::<u64>::deserialize(d)?
                .into_iter()
                .map(f64::from_bits)
                .collect())
        }
    }
}
