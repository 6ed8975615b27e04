//! Animated images of RGB frames, in formats a browser and GitHub's README show inline: APNG
//! (`.png`, `.apng`; lossless, the png crate) and GIF (`.gif`; 256 colours per frame, the gif
//! crate's NeuQuant). Frames are written as they come (the caller says how many first) into a
//! temporary file that replaces the target only when the video is complete, so a failed or
//! interrupted video leaves no partial file.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// A video container, chosen by the file's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Apng,
    Gif,
}

impl Format {
    /// The format of `path`'s extension (an error names the valid ones).
    pub fn of(path: &Path) -> Result<Format> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("png" | "apng") => Ok(Format::Apng),
            Some("gif") => Ok(Format::Gif),
            other => bail!(
                "video {}: unknown extension {}; valid: .png or .apng (animated PNG), .gif",
                path.display(),
                other.map_or("(none)".to_string(), |e| format!(".{e}"))
            ),
        }
    }
}

enum Encoder {
    Apng(png::Writer<BufWriter<File>>),
    Gif(gif::Encoder<BufWriter<File>>),
}

/// A video being written: `frames` frames of `width` x `height` RGB pixels at `fps`.
pub struct VideoWriter {
    enc: Option<Encoder>,
    path: PathBuf,
    tmp: PathBuf,
    width: usize,
    height: usize,
    frames: usize,
    written: usize,
    gif_delay: u16,
}

impl VideoWriter {
    /// Start a video at `path` (its folder must exist; the extension picks the format).
    pub fn create(path: &Path, width: usize, height: usize, frames: usize, fps: f64) -> Result<VideoWriter> {
        let format = Format::of(path)?;
        if width == 0 || height == 0 || width > u16::MAX as usize || height > u16::MAX as usize {
            bail!(
                "video {}: size {width}x{height} must be 1-65535 pixels a side",
                path.display()
            );
        }
        if frames == 0 {
            bail!("video {}: no frames to write", path.display());
        }
        if !(fps > 0.0 && fps.is_finite()) {
            bail!("video {}: fps = {fps} must be a positive number", path.display());
        }
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if !dir.is_dir() {
            bail!("video {}: no such folder {}", path.display(), dir.display());
        }
        let name = path.file_name().context("a video file name")?.to_string_lossy();
        let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let w = BufWriter::new(file);
        let enc = match format {
            Format::Apng => {
                let mut e = png::Encoder::new(w, width as u32, height as u32);
                e.set_color(png::ColorType::Rgb);
                e.set_depth(png::BitDepth::Eight);
                e.set_compression(png::Compression::High);
                e.set_animated(frames as u32, 0)?;
                // the delay as a fraction of seconds: 1 / fps, in milliseconds
                e.set_frame_delay((1000.0 / fps).round().clamp(1.0, 65535.0) as u16, 1000)?;
                Encoder::Apng(e.write_header()?)
            }
            Format::Gif => {
                let mut e = gif::Encoder::new(w, width as u16, height as u16, &[])?;
                e.set_repeat(gif::Repeat::Infinite)?;
                Encoder::Gif(e)
            }
        };
        Ok(VideoWriter {
            enc: Some(enc),
            path: path.to_path_buf(),
            tmp,
            width,
            height,
            frames,
            written: 0,
            // GIF delays are in hundredths of a second (browsers slow anything under 2 down)
            gif_delay: (100.0 / fps).round().max(2.0) as u16,
        })
    }

    /// Append one frame (`height` rows of `width` RGB pixels).
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        if rgb.len() != self.width * self.height * 3 {
            bail!(
                "a video frame of {} bytes, expected {}x{}x3",
                rgb.len(),
                self.width,
                self.height
            );
        }
        if self.written == self.frames {
            bail!(
                "video {}: more than the {} frames announced",
                self.path.display(),
                self.frames
            );
        }
        let what = || format!("writing {}", self.tmp.display());
        match self.enc.as_mut().expect("open until finished") {
            Encoder::Apng(w) => w.write_image_data(rgb).with_context(what)?,
            Encoder::Gif(e) => {
                let mut f = gif::Frame::from_rgb_speed(self.width as u16, self.height as u16, rgb, 10);
                f.delay = self.gif_delay;
                e.write_frame(&f).with_context(what)?;
            }
        }
        self.written += 1;
        Ok(())
    }

    /// Close the video and move it into place (every announced frame must have been written).
    pub fn finish(mut self) -> Result<PathBuf> {
        if self.written != self.frames {
            bail!(
                "video {}: {} of {} frames written",
                self.path.display(),
                self.written,
                self.frames
            );
        }
        let what = || format!("writing {}", self.tmp.display());
        match self.enc.take().expect("open until finished") {
            Encoder::Apng(w) => w.finish().with_context(what)?,
            Encoder::Gif(e) => {
                let mut w = e.into_inner().with_context(what)?;
                std::io::Write::flush(&mut w).with_context(what)?;
            }
        }
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("moving {} to {}", self.tmp.display(), self.path.display()))?;
        Ok(self.path.clone())
    }
}

impl Drop for VideoWriter {
    /// A video not finished leaves nothing behind.
    fn drop(&mut self) {
        if self.enc.is_some() {
            self.enc = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// An animated GIF built in memory, frame by frame (TensorBoard's image summaries hold one).
pub struct GifBytes {
    enc: gif::Encoder<Vec<u8>>,
    width: usize,
    height: usize,
    delay: u16,
}

impl GifBytes {
    pub fn new(width: usize, height: usize, fps: f64) -> Result<GifBytes> {
        let mut enc = gif::Encoder::new(Vec::new(), width as u16, height as u16, &[])?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        Ok(GifBytes {
            enc,
            width,
            height,
            delay: (100.0 / fps).round().max(2.0) as u16,
        })
    }

    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        let mut f = gif::Frame::from_rgb_speed(self.width as u16, self.height as u16, rgb, 10);
        f.delay = self.delay;
        Ok(self.enc.write_frame(&f)?)
    }

    pub fn finish(self) -> Result<Vec<u8>> {
        Ok(self.enc.into_inner()?)
    }
}

/// Frames side by side: each frame is `heights` rows of `widths[i]` pixels; all share one height.
pub fn side_by_side(frames: &[&[u8]], widths: &[usize], height: usize) -> Vec<u8> {
    let total: usize = widths.iter().sum();
    let mut out = Vec::with_capacity(total * height * 3);
    for row in 0..height {
        for (f, &w) in frames.iter().zip(widths) {
            out.extend_from_slice(&f[row * w * 3..(row + 1) * w * 3]);
        }
    }
    out
}

/// Decode an APNG or GIF back into RGB frames (the tests, and a check of what was written).
pub fn read_frames(path: &Path) -> Result<(usize, usize, Vec<Vec<u8>>)> {
    let file = || File::open(path).with_context(|| format!("opening {}", path.display()));
    match Format::of(path)? {
        Format::Apng => {
            let mut d = png::Decoder::new(std::io::BufReader::new(file()?));
            d.set_transformations(png::Transformations::EXPAND);
            let mut r = d.read_info()?;
            let (w, h) = (r.info().width as usize, r.info().height as usize);
            let n = r.info().animation_control().map_or(1, |a| a.num_frames as usize);
            let mut frames = Vec::with_capacity(n);
            for _ in 0..n {
                let mut buf = vec![0; r.output_buffer_size().context("a frame size")?];
                let info = r.next_frame(&mut buf)?;
                buf.truncate(info.buffer_size());
                frames.push(buf);
            }
            Ok((w, h, frames))
        }
        Format::Gif => {
            let mut o = gif::DecodeOptions::new();
            o.set_color_output(gif::ColorOutput::RGBA);
            let mut d = o.read_info(file()?)?;
            let (w, h) = (d.width() as usize, d.height() as usize);
            let mut frames = Vec::new();
            while let Some(f) = d.read_next_frame()? {
                frames.push(
                    f.buffer
                        .chunks_exact(4)
                        .flat_map(|p| [p[0], p[1], p[2]])
                        .collect(),
                );
            }
            Ok((w, h, frames))
        }
    }
}
