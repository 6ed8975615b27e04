//! Stop requests: Ctrl-C (SIGINT), SIGTERM (what Slurm sends before preempting or requeueing a job)
//! and SIGHUP (a closed terminal or ssh session) all ask a run to stop at the end of the current
//! step with a checkpoint. Signals within `SAME_STOP` of the first are the same request (GNU
//! `timeout` and a terminal's Ctrl-C signal the process and its group, so one stop can arrive
//! twice); one that comes later ends the process at once. A closed stdout or stderr (SIGPIPE) does
//! not stop a run: its writes fail instead, and progress output stops (`train::log`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

/// Signals this soon after the first are the same stop request.
pub const SAME_STOP: std::time::Duration = std::time::Duration::from_secs(2);

static STOP: AtomicBool = AtomicBool::new(false);
/// CLOCK_MONOTONIC nanoseconds of the first stop signal.
static FIRST: AtomicU64 = AtomicU64::new(0);

/// CLOCK_MONOTONIC in nanoseconds (clock_gettime is async-signal-safe).
fn monotonic_ns() -> u64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// What a stop signal does: the first sets the flag, one within `SAME_STOP` of it is the same
/// request, a later one exits with 128 + the signal number. Async-signal-safe: atomics,
/// clock_gettime and _exit only.
fn on_signal(sig: i32) {
    let now = monotonic_ns();
    if !STOP.swap(true, Ordering::SeqCst) {
        FIRST.store(now, Ordering::SeqCst);
        return;
    }
    if now.saturating_sub(FIRST.load(Ordering::SeqCst)) < SAME_STOP.as_nanos() as u64 {
        return;
    }
    // SAFETY: _exit is async-signal-safe and ends the process at once.
    unsafe { libc::_exit(128 + sig) };
}

/// Install the handlers (idempotent), and let writes to a closed pipe fail instead of killing the
/// process (a long run outlives the `| tee` or `| head` it was started with).
pub fn install() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        for sig in [SIGINT, SIGTERM, SIGHUP] {
            // SAFETY: the handler only touches atomics and async-signal-safe calls.
            unsafe { signal_hook::low_level::register(sig, move || on_signal(sig)) }
                .expect("installing a signal handler");
        }
        // SAFETY: setting a signal's disposition has no other effect.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) };
    });
}

/// Whether a stop was asked for since the handlers were installed.
pub(crate) fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}
