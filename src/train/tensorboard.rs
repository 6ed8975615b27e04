//! TensorBoard scalars, written natively: an `events.out.tfevents.*` file of TFRecord records, each
//! a serialised `tensorflow.Event` protobuf holding one `Summary.Value { tag, simple_value }`.
//!
//! The format (tensorflow/core/lib/io/record_writer.cc, tensorflow/core/util/event.proto):
//! record = u64 length (LE), masked CRC-32C of the length, payload, masked CRC-32C of the payload.
//! Tags follow CleanRL (`charts/episodic_return`, `charts/SPS`, `losses/qf_loss`, ...).

use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::crc::crc32c;

/// TFRecord's masked CRC: rotate right by 15, add a constant.
fn masked_crc(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn length_delimited(field: u32, bytes: &[u8], out: &mut Vec<u8>) {
    varint(((field << 3) | 2) as u64, out);
    varint(bytes.len() as u64, out);
    out.extend_from_slice(bytes);
}

/// `Event { wall_time = 1 (double), step = 2 (int64), file_version = 3 | summary = 5 }`.
fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = Vec::new();
    e.push(0x09); // field 1, 64-bit
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10); // field 2, varint
    varint(step as u64, &mut e);
    body(&mut e);
    e
}

/// `Summary { repeated Value value = 1 }`, `Value { string tag = 1; float simple_value = 2 }`.
fn scalar_summary(tag: &str, value: f32) -> Vec<u8> {
    let mut v = Vec::new();
    length_delimited(1, tag.as_bytes(), &mut v);
    v.push(0x15); // field 2, 32-bit
    v.extend_from_slice(&value.to_le_bytes());
    let mut s = Vec::new();
    length_delimited(1, &v, &mut s);
    s
}

/// An image summary (an animated GIF plays in TensorBoard's images tab, as torch's `add_video`
/// writes it): `Value { tag = 1; image = 4 (Image { height = 1; width = 2; colorspace = 3 (3: RGB);
/// encoded_image_string = 4 }) }`.
fn image_summary(tag: &str, width: usize, height: usize, encoded: &[u8]) -> Vec<u8> {
    let mut img = Vec::new();
    img.push(0x08);
    varint(height as u64, &mut img);
    img.push(0x10);
    varint(width as u64, &mut img);
    img.push(0x18);
    varint(3, &mut img);
    length_delimited(4, encoded, &mut img);
    let mut v = Vec::new();
    length_delimited(1, tag.as_bytes(), &mut v);
    length_delimited(4, &img, &mut v);
    let mut s = Vec::new();
    length_delimited(1, &v, &mut s);
    s
}

/// A text summary as TensorBoard's text plugin reads it: `Value { tag = 1; metadata = 9
/// (SummaryMetadata { plugin_data = 1 (PluginData { plugin_name = 1 }) }); tensor = 8 (TensorProto {
/// dtype = 1 (DT_STRING = 7); tensor_shape = 2 (one dim of size 1); string_val = 8 }) }`.
fn text_summary(tag: &str, text: &str) -> Vec<u8> {
    let mut plugin = Vec::new();
    length_delimited(1, b"text", &mut plugin);
    let mut meta = Vec::new();
    length_delimited(1, &plugin, &mut meta);
    let mut dim = Vec::new();
    dim.push(0x08); // Dim.size = 1, varint
    varint(1, &mut dim);
    let mut shape = Vec::new();
    length_delimited(2, &dim, &mut shape);
    let mut tensor = vec![0x08, 7]; // dtype = DT_STRING
    length_delimited(2, &shape, &mut tensor);
    length_delimited(8, text.as_bytes(), &mut tensor);
    let mut v = Vec::new();
    length_delimited(1, tag.as_bytes(), &mut v);
    length_delimited(8, &tensor, &mut v);
    length_delimited(9, &meta, &mut v);
    let mut s = Vec::new();
    length_delimited(1, &v, &mut s);
    s
}

pub struct EventWriter {
    path: PathBuf,
    w: BufWriter<File>,
    bytes: u64,
    /// CRC-32C of the bytes written (a checkpoint records it, as for `Csv`).
    crc: u32,
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The event file in a run directory.
fn event_file(dir: &Path) -> Result<std::path::PathBuf> {
    std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(crate::run_dir::TFEVENTS_PREFIX))
        })
        .with_context(|| format!("{}: no TensorBoard event file", dir.display()))
}

/// Copy the first `bytes` of `from`'s event file into `to` (a branch starts with its trunk's
/// scalars up to the branch point).
pub(crate) fn copy_events(from: &Path, to: &Path, bytes: u64) -> Result<()> {
    let src = event_file(from)?;
    let data = crate::files::read(&src, "TensorBoard events", crate::files::Kind::Log)?;
    if (data.len() as u64) < bytes {
        anyhow::bail!("{} is shorter than the checkpoint recorded", src.display());
    }
    let name = src.file_name().expect("an event file has a name");
    std::fs::write(to.join(name), &data[..bytes as usize])
        .with_context(|| format!("writing into {}", to.display()))
}

impl EventWriter {
    /// A new event file in `dir` (TensorBoard's naming: `events.out.tfevents.<time>.<host>`).
    pub fn create(dir: &Path) -> Result<EventWriter> {
        let host = std::fs::read_to_string("/etc/hostname").unwrap_or_else(|_| "deer".into());
        let path = dir.join(format!(
            "{}{}.{}",
            crate::run_dir::TFEVENTS_PREFIX,
            now() as u64,
            host.trim()
        ));
        let f = crate::files::open_for_writing(
            &path,
            std::fs::OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true),
            "event file",
        )?;
        let mut w = EventWriter {
            path,
            w: BufWriter::new(f),
            bytes: 0,
            crc: 0,
        };
        let first = event(now(), 0, |e| length_delimited(3, b"brain.Event:2", e));
        w.record(&first)?;
        Ok(w)
    }

    /// Whether the event file in `dir` can be continued at `bytes` (as `csvio::verify`), unchanged.
    pub fn verify(dir: &Path, bytes: u64, crc: Option<u32>) -> Result<()> {
        crate::csvio::verify(&event_file(dir)?, bytes, None, crc).map(drop)
    }

    /// Reopen the event file in `dir` after cutting it back to `bytes`, checked as `verify` checks.
    pub fn resume(dir: &Path, bytes: u64, crc: Option<u32>) -> Result<(EventWriter, crate::csvio::Cut)> {
        let path = event_file(dir)?;
        let (have, prefix) = crate::csvio::verify(&path, bytes, None, crc)?;
        let f = crate::files::open_for_writing(
            &path,
            std::fs::OpenOptions::new().write(true),
            "event file to resume",
        )?;
        f.set_len(bytes)
            .with_context(|| format!("cutting {} back to {bytes} bytes", path.display()))?;
        let mut w = BufWriter::new(f);
        w.seek(std::io::SeekFrom::End(0))?;
        let crc = prefix.unwrap_or(0);
        Ok((
            EventWriter { path, w, bytes, crc },
            crate::csvio::Cut(have - bytes),
        ))
    }

    fn record(&mut self, payload: &[u8]) -> Result<()> {
        let len = (payload.len() as u64).to_le_bytes();
        for part in [
            &len[..],
            &masked_crc(&len).to_le_bytes(),
            payload,
            &masked_crc(payload).to_le_bytes(),
        ] {
            self.w
                .write_all(part)
                .with_context(|| format!("writing {}", self.path.display()))?;
            self.crc = crate::crc::crc32c_extend(self.crc, part);
        }
        self.bytes += 16 + payload.len() as u64;
        Ok(())
    }

    pub fn scalar(&mut self, tag: &str, value: f64, step: u64) -> Result<()> {
        if !value.is_finite() {
            return Ok(());
        }
        let s = scalar_summary(tag, value as f32);
        let e = event(now(), step as i64, |e| length_delimited(5, &s, e));
        self.record(&e)
    }

    /// An image (here an animated GIF of an evaluation) under `tag`.
    pub fn image(&mut self, tag: &str, width: usize, height: usize, encoded: &[u8], step: u64) -> Result<()> {
        let s = image_summary(tag, width, height, encoded);
        let e = event(now(), step as i64, |e| length_delimited(5, &s, e));
        self.record(&e)
    }

    /// A text summary (CleanRL's `hyperparameters` Markdown table of the config).
    pub fn text(&mut self, tag: &str, text: &str, step: u64) -> Result<()> {
        let s = text_summary(tag, text);
        let e = event(now(), step as i64, |e| length_delimited(5, &s, e));
        self.record(&e)
    }

    pub fn flush(&mut self) -> Result<()> {
        self.w
            .flush()
            .with_context(|| format!("writing {}", self.path.display()))
    }
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
    pub fn crc(&self) -> u32 {
        self.crc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_follow_protobuf() {
        let mut v = Vec::new();
        varint(300, &mut v);
        assert_eq!(v, [0xAC, 0x02]);
    }
}
