//! Hints to the CPU's caches: [`prefetch`] asks for the line holding an element a stage will
//! read soon, where the read would otherwise miss and the address is known early (the water
//! walk's neighbours, the block copies' voxels). A hint changes no value, so the results are
//! the same bits with or without it, and on any CPU.

/// Asks the CPU to bring `a[i]` into its caches; nothing where `i` is out of `a` or off
/// x86-64.
#[inline(always)]
pub fn prefetch<T>(a: &[T], i: usize) {
    prefetch_raw(a.as_ptr(), a.len(), i);
}

/// [`prefetch`] of element `i` of the `len` elements at `p`, for arrays other threads may be
/// writing (no reference to them is made). Safe for any pointer: a prefetch cannot fault
/// and reads nothing into the program.
#[inline(always)]
pub fn prefetch_raw<T>(p: *const T, len: usize, i: usize) {
    #[cfg(target_arch = "x86_64")]
    if i < len {
        // SAFETY: SSE is part of x86-64, and a prefetch of any address is harmless.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                p.wrapping_add(i).cast::<i8>(),
            )
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (p, len, i);
}
