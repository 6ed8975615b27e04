//! Large zeroed arrays backed by transparent huge pages where the kernel allows it.
//!
//! The replay buffer and sum tree are read at random (a sampled batch touches 256 unrelated rows);
//! with 4 KiB pages nearly every such read also misses the TLB. `vec![0; n]` of a large n is an
//! untouched calloc mapping, so advising `MADV_HUGEPAGE` before the first write lets the kernel back
//! it with 2 MiB pages (THP "madvise" mode, the Debian default). Elsewhere it is a plain vector.

/// A zeroed vector of `n` elements of a type whose all-zero bytes are a valid value.
pub fn zeroed<T: Clone + Default>(n: usize) -> Vec<T> {
    let v = vec![T::default(); n];
    advise_huge(&v);
    v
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
