//! Subnormal floats flushed to zero on the threads that train the networks.
//!
//! Networks trained for thousands of steps grow subnormal values (tiny gradients, Adam moments,
//! activations), and an x86 core takes a slow microcode assist on each operation that reads or
//! makes one: measured on a fixed batch, an SAC update ran at 147 steps/s over its first 300 steps
//! and at 96 over its first 3000 (`deer bench update --steps 3000`), and Hopper training ran at 68.
//! XLA's CPU runtime (JAX) flushes subnormals; so does this, on rayon's worker threads, where every
//! update runs (`Agent::update`): the MXCSR register's flush-to-zero and denormals-are-zero bits.
//! The environments' threads and the main thread keep IEEE subnormals. On other architectures this
//! does nothing.

use std::sync::Once;

static WORKERS: Once = Once::new();

/// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6) bits.
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = 0x8040;

/// Set flush-to-zero and denormals-are-zero on every thread of rayon's global pool (once per
/// process; the pool's threads live as long as the process).
pub fn flush_on_workers() {
    WORKERS.call_once(|| {
        rayon::broadcast(|_| flush_here());
    });
}

/// Flush-to-zero and denormals-are-zero on the calling thread.
#[cfg(target_arch = "x86_64")]
#[allow(deprecated)] // _mm_getcsr / _mm_setcsr: deprecated in favour of inline assembly, still exact
fn flush_here() {
    use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
    // SAFETY: only the two flush bits change; the rounding mode and exception masks are kept
    unsafe { _mm_setcsr(_mm_getcsr() | FTZ_DAZ) };
}

#[cfg(not(target_arch = "x86_64"))]
fn flush_here() {}

/// Whether the calling thread flushes subnormals (for tests).
#[cfg(target_arch = "x86_64")]
#[allow(deprecated)]
pub fn flushing_here() -> bool {
    // SAFETY: reads the register
    let csr = unsafe { std::arch::x86_64::_mm_getcsr() };
    csr & FTZ_DAZ == FTZ_DAZ
}

#[cfg(not(target_arch = "x86_64"))]
pub fn flushing_here() -> bool {
    false
}
