//! Large zeroed arrays backed by transparent huge pages where the kernel allows it.
//!
//! The replay buffer and sum tree are read at random (a sampled batch touches 256 unrelated rows);
//! with 4 KiB pages nearly every such read also misses the TLB. `vec![0; n]` of a large n is an
//! untouched calloc mapping, so advising `MADV_HUGEPAGE` before the first write lets the kernel back
//! it with 2 MiB pages (THP "madvise" mode, the Debian default). Elsewhere it is a plain vector.
//!
//! Also what a run needs against what the machine has, checked before anything large is allocated.

use anyhow::{Result, bail};

/// A zeroed vector of `n` elements of a type whose all-zero bytes are its default value (numbers):
/// a calloc mapping the kernel fills lazily. A size the allocator cannot give is an error naming
/// it, not an abort.
pub fn zeroed<T: Clone + Default + Zeroable>(n: usize) -> Result<Vec<T>> {
    if n == 0 || std::mem::size_of::<T>() == 0 {
        return Ok(Vec::new());
    }
    let layout = match std::alloc::Layout::array::<T>(n) {
        Ok(l) => l,
        Err(_) => bail!(
            "cannot allocate {n} elements of {} bytes: the size overflows",
            std::mem::size_of::<T>()
        ),
    };
    // SAFETY: the layout is non-zero-sized; a non-null result is a zeroed block of n T's, and an
    // all-zero T is a valid value (`Zeroable`), so the vector owns n initialised elements.
    let v = unsafe {
        let p = std::alloc::alloc_zeroed(layout) as *mut T;
        if p.is_null() {
            bail!(
                "out of memory: {} could not be allocated ({n} elements of {} bytes)",
                human(layout.size() as u64),
                std::mem::size_of::<T>()
            );
        }
        Vec::from_raw_parts(p, n, n)
    };
    advise_huge(&v);
    Ok(v)
}

/// Types whose all-zero bit pattern is a valid value, their default.
///
/// # Safety
/// `zeroed` hands out memory of all-zero bytes as initialised values of the type: implement it only
/// for a type every all-zero bit pattern of which is valid (numbers, not references or enums).
pub unsafe trait Zeroable {}
// SAFETY: zero bytes are 0.0 / 0 for these number types
unsafe impl Zeroable for f32 {}
unsafe impl Zeroable for f64 {}
unsafe impl Zeroable for u8 {}
unsafe impl Zeroable for u32 {}
unsafe impl Zeroable for u64 {}

/// Bytes as "12.3 GiB" (binary units).
pub fn human(bytes: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {}", units[u])
    }
}

/// Memory this process may still use: the kernel's MemAvailable, lowered by a cgroup (v2) limit and
/// an address-space rlimit where set. None where none of them can be read.
pub fn available_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("MemAvailable:"))
            .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
            .map(|kib| kib * 1024)
    });
    let read = |p: &str| std::fs::read_to_string(p).ok()?.trim().parse::<u64>().ok();
    let cgroup = match (
        read("/sys/fs/cgroup/memory.max"),
        read("/sys/fs/cgroup/memory.current"),
    ) {
        (Some(max), Some(cur)) => Some(max.saturating_sub(cur)),
        _ => None,
    };
    // SAFETY: getrlimit only writes the struct it is given.
    let rlimit = unsafe {
        let mut r = std::mem::zeroed::<libc::rlimit>();
        (libc::getrlimit(libc::RLIMIT_AS, &mut r) == 0 && r.rlim_cur != libc::RLIM_INFINITY)
            .then_some(r.rlim_cur)
    };
    [meminfo, cgroup, rlimit].into_iter().flatten().min()
}

/// Refuse a plan that needs more memory than is available, naming each part's share.
pub fn check_fits(what: &str, parts: &[(&str, u64)]) -> Result<()> {
    let need: u64 = parts.iter().map(|p| p.1).fold(0, u64::saturating_add);
    let Some(have) = available_bytes() else {
        return Ok(());
    };
    if need > have {
        let list: Vec<String> = parts
            .iter()
            .filter(|p| p.1 > 0)
            .map(|(name, b)| format!("{name} {}", human(*b)))
            .collect();
        bail!(
            "{what} needs about {} ({}), but only {} is available on this machine: lower the sizes \
             named above",
            human(need),
            list.join(", "),
            human(have)
        );
    }
    Ok(())
}

/// Advise huge pages for the whole 2 MiB-aligned part of a slice (harmless if not honoured).
pub fn advise_huge<T>(v: &[T]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = v.as_ptr() as usize;
        let end = start + std::mem::size_of_val(v);
        let a = start.div_ceil(HUGE) * HUGE;
        let b = end / HUGE * HUGE;
        if b > a {
            // SAFETY: the range lies inside the slice's own allocation; madvise changes no contents.
            unsafe { libc::madvise(a as *mut libc::c_void, b - a, libc::MADV_HUGEPAGE) };
        }
    }
}

/// Hint that `x[i..i + len]` is about to be read (x86_64's prefetch into every cache level; nothing
/// on other targets). A sampled batch reads unrelated rows of arrays far larger than the caches:
/// hinting all of its rows before copying any lets the memory system fetch them together instead
/// of one row's misses at a time. A range outside `x` is ignored.
#[inline]
pub fn prefetch<T>(x: &[T], i: usize, len: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(row) = i.checked_add(len).and_then(|end| x.get(i..end))
        && let Some(last) = row.last()
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        const LINE: usize = 64;
        let first = row.as_ptr() as *const i8;
        // SAFETY: a prefetch is a hint: it reads nothing the program sees and cannot fault, and
        // every address given lies inside `row` anyway (each line it starts on, then its last byte).
        unsafe {
            for off in (0..std::mem::size_of_val(row)).step_by(LINE) {
                _mm_prefetch::<_MM_HINT_T0>(first.add(off));
            }
            _mm_prefetch::<_MM_HINT_T0>(last as *const T as *const i8);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (x, i, len);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hint reads nothing: any range, inside the slice, across its end, empty or overflowing,
    /// leaves the data as it was and does not panic.
    #[test]
    fn prefetch_is_a_hint_for_any_range() {
        let x: Vec<f32> = (0..100).map(|i| i as f32).collect();
        for (i, len) in [
            (0, 100),
            (37, 11),
            (95, 11),
            (100, 1),
            (0, 0),
            (usize::MAX, 2),
            (3, usize::MAX),
        ] {
            prefetch(&x, i, len);
        }
        prefetch::<u8>(&[], 0, 1);
        assert!(x.iter().enumerate().all(|(i, &v)| v == i as f32));
    }
}
