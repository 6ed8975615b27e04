//! A tiny fork-join pool for the vector env: `threads - 1` persistent workers that spin briefly
//! (then park) waiting for the next step, and the calling thread takes part 0 itself.
//!
//! Why not rayon's `install`/`scope`: each call from outside the pool costs two futex wake-ups (the
//! job's and the latch's), 100-300 us on this kind of VM, as much as half of a 16-copy Hopper step.
//! Spinning workers pick the next step up within a microsecond while steps come back to back.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a worker busy-waits for the next job before it parks.
const SPIN: Duration = Duration::from_micros(200);

type Job<'a> = dyn Fn(usize) + Sync + 'a;

struct Shared {
    epoch: AtomicU64,
    done: AtomicUsize,
    shutdown: AtomicBool,
    panicked: AtomicBool,
    /// The current job, valid while `run` waits for the workers (lifetime erased).
    job: std::sync::Mutex<Option<&'static Job<'static>>>,
}

pub struct Pool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

impl Pool {
    /// A pool that runs `threads` parts at once (the caller plus `threads - 1` workers).
    pub fn new(threads: usize) -> std::io::Result<Pool> {
        let shared = Arc::new(Shared {
            epoch: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            shutdown: AtomicBool::new(false),
            panicked: AtomicBool::new(false),
            job: std::sync::Mutex::new(None),
        });
        let mut workers = Vec::new();
        for w in 1..threads.max(1) {
            let s = shared.clone();
            workers.push(
                std::thread::Builder::new()
                    .name(format!("deer-env-{w}"))
                    .spawn(move || worker(s, w))?,
            );
        }
        Ok(Pool { shared, workers })
    }

    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Run `f(0)` on this thread and `f(1..threads)` on the workers; return when all are done.
    /// `&mut self`: one call at a time (a second caller could reset `done` under the first, which
    /// would then return while a worker still runs its closure).
    pub fn run<'a>(&mut self, f: &'a Job<'a>) {
        if self.workers.is_empty() {
            return f(0);
        }
        // SAFETY: the reference is only used by workers until `done` reaches the worker count,
        // which this function waits for before returning (also when `f(0)` panics), and no other
        // call can overlap this one (`&mut self`), so it never outlives `f`.
        let job: &'static Job<'static> =
            unsafe { std::mem::transmute::<&'a Job<'a>, &'static Job<'static>>(f) };
        *self.shared.job.lock().unwrap() = Some(job);
        self.shared.done.store(0, Ordering::Release);
        self.shared.epoch.fetch_add(1, Ordering::AcqRel);
        for w in &self.workers {
            w.thread().unpark();
        }
        let mine = catch_unwind(AssertUnwindSafe(|| f(0)));
        let n = self.workers.len();
        let start = Instant::now();
        while self.shared.done.load(Ordering::Acquire) < n {
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        *self.shared.job.lock().unwrap() = None;
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
        if self.shared.panicked.swap(false, Ordering::AcqRel) {
            panic!("a vector-env worker thread panicked");
        }
    }
}

fn worker(s: Arc<Shared>, index: usize) {
    let mut seen = 0u64;
    loop {
        let start = Instant::now();
        loop {
            if s.shutdown.load(Ordering::Acquire) {
                return;
            }
            if s.epoch.load(Ordering::Acquire) != seen {
                break;
            }
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                std::thread::park_timeout(Duration::from_millis(50));
            }
        }
        seen = s.epoch.load(Ordering::Acquire);
        let job = *s.job.lock().unwrap();
        if let Some(job) = job
            && catch_unwind(AssertUnwindSafe(|| job(index))).is_err()
        {
            s.panicked.store(true, Ordering::Release);
        }
        s.done.fetch_add(1, Ordering::AcqRel);
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::Release);
        for w in &self.workers {
            w.thread().unpark();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_runs_once_per_call() {
        let mut pool = Pool::new(3).unwrap();
        let counts: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        for _ in 0..1000 {
            pool.run(&|i| {
                counts[i].fetch_add(1, Ordering::Relaxed);
            });
        }
        assert!(counts.iter().all(|c| c.load(Ordering::Relaxed) == 1000));
        // and after the workers have parked
        std::thread::sleep(Duration::from_millis(5));
        pool.run(&|i| {
            counts[i].fetch_add(1, Ordering::Relaxed);
        });
        assert!(counts.iter().all(|c| c.load(Ordering::Relaxed) == 1001));
    }

    #[test]
    fn a_worker_panic_reaches_the_caller() {
        let mut pool = Pool::new(2).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| pool.run(&|i| assert!(i != 1, "boom"))));
        assert!(r.is_err());
        pool.run(&|_| {}); // still usable
    }
}
