//! How an update uses rayon's workers: it runs on one of them, and the others stay awake for it.
//!
//! An update is a chain of short fork-join sections (the two critics, the batch's two halves)
//! with serial work between them (Adam, the Polyak update, the losses' small tensors). Left
//! alone, rayon's idle workers go to sleep in each serial gap and the next fork wakes them
//! through the kernel: about ten sleeps per worker per SAC update, each wake-up tens of
//! microseconds on a virtual machine's idle vCPU. `while_awake` keeps them polling the pool for
//! the update's forks instead, for the update's length only. Between polls a helper yields its
//! core to the OS scheduler (`sched_yield`), so another process on the same cores (the study runs
//! two trainings at once) still gets them (spinning there was slower than sleeping; measured in
//! docs/training.md, "Speed").

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A helper gives up after this long without finding a job, whatever `f` is doing, so it can
/// never wait on work buried below it on its own stack; an update's serial gaps are shorter.
pub const IDLE_LIMIT: Duration = Duration::from_millis(2);

/// `f` on a worker of rayon's global (or current) pool, while every other worker polls the pool
/// for work (rayon's `yield_now`) until `f` returns or they find none for `IDLE_LIMIT`. Which
/// thread runs which part does not change a result: every fork joins its halves in a fixed order.
pub fn while_awake<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let busy = &AtomicBool::new(true);
    rayon::scope(|s| {
        let owner = rayon::current_thread_index();
        for _ in 1..rayon::current_num_threads() {
            s.spawn(move |_| poll_until_done(busy, owner, IDLE_LIMIT));
        }
        // cleared however f ends (a panic too), so the helpers stop at once
        let _done = Clear(busy);
        f()
    })
}

struct Clear<'a>(&'a AtomicBool);

impl Drop for Clear<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

/// Run the pool's pending jobs while `busy` is set, yielding the core between polls, until none
/// turns up for `idle_limit`; returns at once on the `owner` thread (which runs the update).
pub fn poll_until_done(busy: &AtomicBool, owner: Option<usize>, idle_limit: Duration) {
    if rayon::current_thread_index() == owner {
        return;
    }
    let mut idle_since = Instant::now();
    while busy.load(Ordering::Acquire) {
        if rayon::yield_now() == Some(rayon::Yield::Executed) {
            idle_since = Instant::now();
        } else if idle_since.elapsed() > idle_limit {
            return;
        } else {
            std::thread::yield_now();
        }
    }
}
