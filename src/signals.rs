//! Stop requests: Ctrl-C (SIGINT), SIGTERM (what Slurm sends before preempting or requeueing a job)
//! and SIGHUP (a closed terminal or ssh session) all ask a run to stop at the end of the current
//! step with a checkpoint; a second one of the same signal ends the process at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();

fn flag() -> &'static Arc<AtomicBool> {
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Install the handlers (idempotent). The first signal sets the stop flag; a second one while it is
/// set exits with 128 + the signal number.
pub fn install() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let f = flag();
        for sig in [SIGINT, SIGTERM, SIGHUP] {
            // the order matters: the conditional exit sees the flag before this signal sets it
            signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(f))
                .expect("installing a signal handler");
            signal_hook::flag::register(sig, Arc::clone(f)).expect("installing a signal handler");
        }
    });
}

/// Whether a stop was asked for since the handlers were installed.
pub(crate) fn stop_requested() -> bool {
    flag().load(Ordering::SeqCst)
}
