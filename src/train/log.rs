//! The progress display of a run (a bar on a terminal, plain lines otherwise); the logs themselves
//! are `csvio::Csv` files. Progress is a courtesy: once stderr cannot be written (a closed pipe, an
//! ended `tee`), it stops being written and the run goes on.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};

/// Set once a write to stderr failed.
static STDERR_GONE: AtomicBool = AtomicBool::new(false);

/// One line of progress on stderr, dropped (with every later one) when stderr cannot take it.
pub fn progress_line(msg: &str) {
    if STDERR_GONE.load(Ordering::Relaxed) {
        return;
    }
    let mut e = std::io::stderr().lock();
    if writeln!(e, "{msg}").and_then(|_| e.flush()).is_err() {
        STDERR_GONE.store(true, Ordering::Relaxed);
    }
}

pub use crate::csvio::Csv;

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
                progress_line(&format!(
                    "step {step}/{}  SPS {sps:.0}  ETA {eta:.0}s  return {ret}  phase {phase}",
                    self.total
                ));
                self.next_line += (self.total / 10).max(1);
            }
            None => {}
        }
    }

    /// A message that must not be lost in the bar (a change point, say).
    pub fn note(&self, msg: &str) {
        match &self.bar {
            Some(b) => b.println(msg),
            None => progress_line(msg),
        }
    }

    pub(crate) fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}
