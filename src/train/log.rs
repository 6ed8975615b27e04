//! Run logs: episodes.csv, metrics.csv, eval.csv, and the progress display (a bar on a terminal,
//! plain lines otherwise).

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::Path;

use anyhow::{Context, Result};

/// An append-only CSV log that knows its length in bytes (a checkpoint records it, and a resume
/// cuts the file back to it, so rows written after the checkpoint are not repeated).
pub struct Csv {
    w: BufWriter<File>,
    bytes: u64,
}

impl Csv {
    pub fn create(path: &Path, header: &str) -> Result<Csv> {
        let mut w =
            BufWriter::new(File::create(path).with_context(|| format!("creating {}", path.display()))?);
        writeln!(w, "{header}")?;
        Ok(Csv {
            w,
            bytes: header.len() as u64 + 1,
        })
    }

    /// Reopen a log for appending after cutting it back to `bytes`.
    pub fn resume(path: &Path, bytes: u64) -> Result<Csv> {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .with_context(|| format!("opening {} to resume", path.display()))?;
        let have = f.metadata()?.len();
        if have < bytes {
            anyhow::bail!(
                "{} has {have} bytes but the checkpoint recorded {bytes}: the log was cut short",
                path.display()
            );
        }
        f.set_len(bytes)?;
        let mut w = BufWriter::new(f);
        use std::io::Seek;
        w.seek(std::io::SeekFrom::End(0))?;
        Ok(Csv { w, bytes })
    }

    pub fn row(&mut self, fields: &[String]) -> Result<()> {
        let line = fields.join(",");
        writeln!(self.w, "{line}")?;
        self.bytes += line.len() as u64 + 1;
        Ok(())
    }
    pub fn flush(&mut self) -> Result<()> {
        self.w.flush()?;
        Ok(())
    }
    /// Bytes written so far (header included).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

/// Steps, SPS, ETA and the latest mean return: an indicatif bar on a terminal, else a log line
/// every tenth of the run.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    total: u64,
    next_line: u64,
}

impl Progress {
    pub fn new(total: u64, start: u64) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}",
                )
                .expect("valid template"),
            );
            b.set_position(start);
            b.reset_eta();
            b
        });
        let tenth = (total / 10).max(1);
        Progress {
            bar,
            total,
            next_line: (start / tenth + 1) * tenth,
        }
    }

    pub fn update(&mut self, step: u64, sps: f64, mean_return: Option<f64>, phase: u32) {
        let ret = mean_return.map_or("-".to_string(), |r| format!("{r:.1}"));
        match &self.bar {
            Some(b) => {
                b.set_position(step);
                b.set_message(format!("return {ret}  phase {phase}"));
            }
            None if step >= self.next_line => {
                let eta = (self.total.saturating_sub(step)) as f64 / sps.max(1e-9);
                eprintln!(
                    "step {step}/{}  SPS {sps:.0}  ETA {eta:.0}s  return {ret}  phase {phase}",
                    self.total
                );
                self.next_line += (self.total / 10).max(1);
            }
            None => {}
        }
    }

    /// A message that must not be lost in the bar (a change point, say).
    pub fn note(&self, msg: &str) {
        match &self.bar {
            Some(b) => b.println(msg),
            None => eprintln!("{msg}"),
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}
