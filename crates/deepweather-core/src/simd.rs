//! The vectors the relaxation kernel ([`crate::springs`]) is written over, on x86-64: four or
//! eight f32 lanes, each lane one cell of a row of four cells of a block copy.
//!
//! Every operation is the IEEE operation lane by lane (add, sub, mul, div, sqrt, min, ordered
//! compares, bitwise masks), so one generic kernel gives the same bits at every width. The
//! methods are `#[inline(always)]` and are only called from functions compiled with the
//! features their type needs (see each type), into which they and the intrinsics inline.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

/// A vector of [`Simd::ROWS`] rows of four f32 lanes, with its integer vector and its mask.
/// The unsafe methods use the CPU features named by the implementing type: callers must have
/// detected them (and pass pointers valid for the lanes read or written).
pub trait Simd: Copy {
    /// Rows of four lanes per vector.
    const ROWS: usize;
    /// Where a vector's rows start: an index per row.
    type At: Copy;
    type Int: Copy;
    /// Per lane: set or not.
    type Mask: Copy;

    /// The index of every row moved by `off`.
    fn shift(at: Self::At, off: isize) -> Self::At;
    /// Lanes `i..i + 4` of `p` for every row index `i` of `at`.
    unsafe fn load(p: *const f32, at: Self::At) -> Self;
    unsafe fn load_int(p: *const u32, at: Self::At) -> Self::Int;
    /// The lanes to `i..i + 4` of `p` for every row index `i` of `at` ([`Simd::load`]'s
    /// inverse).
    unsafe fn store(self, p: *mut f32, at: Self::At);
    unsafe fn store_int(v: Self::Int, p: *mut u32, at: Self::At);
    /// The four lanes of row `r` to `p`.
    unsafe fn store_row(self, r: usize, p: *mut f32);
    unsafe fn store_row_int(v: Self::Int, r: usize, p: *mut u32);
    unsafe fn splat(x: f32) -> Self;
    unsafe fn splat_int(x: u32) -> Self::Int;
    unsafe fn add(self, b: Self) -> Self;
    unsafe fn sub(self, b: Self) -> Self;
    unsafe fn mul(self, b: Self) -> Self;
    unsafe fn div(self, b: Self) -> Self;
    unsafe fn sqrt(self) -> Self;
    unsafe fn min(self, b: Self) -> Self;
    unsafe fn lt(self, b: Self) -> Self::Mask;
    unsafe fn gt(self, b: Self) -> Self::Mask;
    unsafe fn and_int(a: Self::Int, b: Self::Int) -> Self::Int;
    unsafe fn xor_int(a: Self::Int, b: Self::Int) -> Self::Int;
    unsafe fn or_int(a: Self::Int, b: Self::Int) -> Self::Int;
    /// `b` in the set lanes of `m`, 0 elsewhere.
    unsafe fn select_int(m: Self::Mask, b: Self::Int) -> Self::Int;
    unsafe fn eq_int(a: Self::Int, b: Self::Int) -> Self::Mask;
    unsafe fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    unsafe fn or(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// `b` and not `a`.
    unsafe fn and_not(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// Lane l set: bit l.
    unsafe fn bits(m: Self::Mask) -> u32;
    /// `self` in the set lanes, +0 elsewhere.
    unsafe fn only(self, m: Self::Mask) -> Self;
    /// `self` in the set lanes, `b` elsewhere.
    unsafe fn or_else(self, m: Self::Mask, b: Self) -> Self;
    /// `n` plus one in the set lanes.
    unsafe fn count(n: Self::Int, m: Self::Mask) -> Self::Int;
    /// `self` with the set lanes of `m` replaced by `table[32·(a & 31) + (b & 31)]` of
    /// their lanes of `a` and `b` (a 32 × 32 table, row `a & 31`); the other lanes read
    /// nothing.
    unsafe fn table_or(self, table: *const f32, a: Self::Int, b: Self::Int, m: Self::Mask) -> Self;
}

/// One row in an SSE2 vector (x86-64's baseline).
#[derive(Clone, Copy)]
pub struct Sse(__m128);

/// Two rows in an AVX2 vector, row 0 in lanes 0–3; needs AVX2.
#[derive(Clone, Copy)]
pub struct Avx2(__m256);

// SSE2 is part of x86-64.
impl Simd for Sse {
    const ROWS: usize = 1;
    type At = usize;
    type Int = __m128i;
    type Mask = __m128;

    #[inline(always)]
    fn shift(at: usize, off: isize) -> usize {
        (at as isize + off) as usize
    }
    #[inline(always)]
    unsafe fn load(p: *const f32, at: usize) -> Sse {
        Sse(_mm_loadu_ps(p.add(at)))
    }
    #[inline(always)]
    unsafe fn load_int(p: *const u32, at: usize) -> __m128i {
        _mm_loadu_si128(p.add(at) as *const __m128i)
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, at: usize) {
        _mm_storeu_ps(p.add(at), self.0)
    }
    #[inline(always)]
    unsafe fn store_int(v: __m128i, p: *mut u32, at: usize) {
        _mm_storeu_si128(p.add(at) as *mut __m128i, v)
    }
    #[inline(always)]
    unsafe fn store_row(self, _: usize, p: *mut f32) {
        _mm_storeu_ps(p, self.0)
    }
    #[inline(always)]
    unsafe fn store_row_int(v: __m128i, _: usize, p: *mut u32) {
        _mm_storeu_si128(p as *mut __m128i, v)
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Sse {
        Sse(_mm_set1_ps(x))
    }
    #[inline(always)]
    unsafe fn splat_int(x: u32) -> __m128i {
        _mm_set1_epi32(x as i32)
    }
    #[inline(always)]
    unsafe fn add(self, b: Sse) -> Sse {
        Sse(_mm_add_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn sub(self, b: Sse) -> Sse {
        Sse(_mm_sub_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn mul(self, b: Sse) -> Sse {
        Sse(_mm_mul_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn div(self, b: Sse) -> Sse {
        Sse(_mm_div_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn sqrt(self) -> Sse {
        Sse(_mm_sqrt_ps(self.0))
    }
    #[inline(always)]
    unsafe fn min(self, b: Sse) -> Sse {
        Sse(_mm_min_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn lt(self, b: Sse) -> __m128 {
        _mm_cmplt_ps(self.0, b.0)
    }
    #[inline(always)]
    unsafe fn gt(self, b: Sse) -> __m128 {
        _mm_cmpgt_ps(self.0, b.0)
    }
    #[inline(always)]
    unsafe fn and_int(a: __m128i, b: __m128i) -> __m128i {
        _mm_and_si128(a, b)
    }
    #[inline(always)]
    unsafe fn xor_int(a: __m128i, b: __m128i) -> __m128i {
        _mm_xor_si128(a, b)
    }
    #[inline(always)]
    unsafe fn or_int(a: __m128i, b: __m128i) -> __m128i {
        _mm_or_si128(a, b)
    }
    #[inline(always)]
    unsafe fn select_int(m: __m128, b: __m128i) -> __m128i {
        _mm_and_si128(_mm_castps_si128(m), b)
    }
    #[inline(always)]
    unsafe fn eq_int(a: __m128i, b: __m128i) -> __m128 {
        _mm_castsi128_ps(_mm_cmpeq_epi32(a, b))
    }
    #[inline(always)]
    unsafe fn and(a: __m128, b: __m128) -> __m128 {
        _mm_and_ps(a, b)
    }
    #[inline(always)]
    unsafe fn or(a: __m128, b: __m128) -> __m128 {
        _mm_or_ps(a, b)
    }
    #[inline(always)]
    unsafe fn and_not(a: __m128, b: __m128) -> __m128 {
        _mm_andnot_ps(a, b)
    }
    #[inline(always)]
    unsafe fn bits(m: __m128) -> u32 {
        _mm_movemask_ps(m) as u32
    }
    #[inline(always)]
    unsafe fn only(self, m: __m128) -> Sse {
        Sse(_mm_and_ps(m, self.0))
    }
    #[inline(always)]
    unsafe fn or_else(self, m: __m128, b: Sse) -> Sse {
        Sse(_mm_or_ps(_mm_and_ps(m, self.0), _mm_andnot_ps(m, b.0)))
    }
    #[inline(always)]
    unsafe fn count(n: __m128i, m: __m128) -> __m128i {
        // A set lane is all ones, −1 as an integer.
        _mm_sub_epi32(n, _mm_castps_si128(m))
    }
    #[inline(always)]
    unsafe fn table_or(self, table: *const f32, a: __m128i, b: __m128i, m: __m128) -> Sse {
        // SSE2 has no gather: lane by lane.
        let (mut ka, mut kb, mut out) = ([0u32; 4], [0u32; 4], [0.0f32; 4]);
        _mm_storeu_si128(ka.as_mut_ptr() as *mut __m128i, a);
        _mm_storeu_si128(kb.as_mut_ptr() as *mut __m128i, b);
        _mm_storeu_ps(out.as_mut_ptr(), self.0);
        let bits = _mm_movemask_ps(m) as u32;
        for l in 0..4 {
            if bits & (1 << l) != 0 {
                out[l] = *table.add(32 * (ka[l] & 31) as usize + (kb[l] & 31) as usize);
            }
        }
        Sse(_mm_loadu_ps(out.as_ptr()))
    }
}

impl Simd for Avx2 {
    const ROWS: usize = 2;
    type At = [usize; 2];
    type Int = __m256i;
    type Mask = __m256;

    #[inline(always)]
    fn shift(at: [usize; 2], off: isize) -> [usize; 2] {
        at.map(|i| (i as isize + off) as usize)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32, [i, j]: [usize; 2]) -> Avx2 {
        Avx2(_mm256_loadu2_m128(p.add(j), p.add(i)))
    }
    #[inline(always)]
    unsafe fn load_int(p: *const u32, at: [usize; 2]) -> __m256i {
        _mm256_castps_si256(Self::load(p as *const f32, at).0)
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, [i, j]: [usize; 2]) {
        _mm256_storeu2_m128(p.add(j), p.add(i), self.0)
    }
    #[inline(always)]
    unsafe fn store_int(v: __m256i, p: *mut u32, at: [usize; 2]) {
        Avx2(_mm256_castsi256_ps(v)).store(p as *mut f32, at)
    }
    #[inline(always)]
    unsafe fn store_row(self, r: usize, p: *mut f32) {
        let half = if r == 0 {
            _mm256_castps256_ps128(self.0)
        } else {
            _mm256_extractf128_ps::<1>(self.0)
        };
        _mm_storeu_ps(p, half)
    }
    #[inline(always)]
    unsafe fn store_row_int(v: __m256i, r: usize, p: *mut u32) {
        Avx2(_mm256_castsi256_ps(v)).store_row(r, p as *mut f32)
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Avx2 {
        Avx2(_mm256_set1_ps(x))
    }
    #[inline(always)]
    unsafe fn splat_int(x: u32) -> __m256i {
        _mm256_set1_epi32(x as i32)
    }
    #[inline(always)]
    unsafe fn add(self, b: Avx2) -> Avx2 {
        Avx2(_mm256_add_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn sub(self, b: Avx2) -> Avx2 {
        Avx2(_mm256_sub_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn mul(self, b: Avx2) -> Avx2 {
        Avx2(_mm256_mul_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn div(self, b: Avx2) -> Avx2 {
        Avx2(_mm256_div_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn sqrt(self) -> Avx2 {
        Avx2(_mm256_sqrt_ps(self.0))
    }
    #[inline(always)]
    unsafe fn min(self, b: Avx2) -> Avx2 {
        Avx2(_mm256_min_ps(self.0, b.0))
    }
    #[inline(always)]
    unsafe fn lt(self, b: Avx2) -> __m256 {
        _mm256_cmp_ps::<_CMP_LT_OQ>(self.0, b.0)
    }
    #[inline(always)]
    unsafe fn gt(self, b: Avx2) -> __m256 {
        _mm256_cmp_ps::<_CMP_GT_OQ>(self.0, b.0)
    }
    #[inline(always)]
    unsafe fn and_int(a: __m256i, b: __m256i) -> __m256i {
        _mm256_and_si256(a, b)
    }
    #[inline(always)]
    unsafe fn xor_int(a: __m256i, b: __m256i) -> __m256i {
        _mm256_xor_si256(a, b)
    }
    #[inline(always)]
    unsafe fn or_int(a: __m256i, b: __m256i) -> __m256i {
        _mm256_or_si256(a, b)
    }
    #[inline(always)]
    unsafe fn select_int(m: __m256, b: __m256i) -> __m256i {
        _mm256_and_si256(_mm256_castps_si256(m), b)
    }
    #[inline(always)]
    unsafe fn eq_int(a: __m256i, b: __m256i) -> __m256 {
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(a, b))
    }
    #[inline(always)]
    unsafe fn and(a: __m256, b: __m256) -> __m256 {
        _mm256_and_ps(a, b)
    }
    #[inline(always)]
    unsafe fn or(a: __m256, b: __m256) -> __m256 {
        _mm256_or_ps(a, b)
    }
    #[inline(always)]
    unsafe fn and_not(a: __m256, b: __m256) -> __m256 {
        _mm256_andnot_ps(a, b)
    }
    #[inline(always)]
    unsafe fn bits(m: __m256) -> u32 {
        _mm256_movemask_ps(m) as u32
    }
    #[inline(always)]
    unsafe fn only(self, m: __m256) -> Avx2 {
        Avx2(_mm256_and_ps(m, self.0))
    }
    #[inline(always)]
    unsafe fn or_else(self, m: __m256, b: Avx2) -> Avx2 {
        Avx2(_mm256_or_ps(
            _mm256_and_ps(m, self.0),
            _mm256_andnot_ps(m, b.0),
        ))
    }
    #[inline(always)]
    unsafe fn count(n: __m256i, m: __m256) -> __m256i {
        _mm256_sub_epi32(n, _mm256_castps_si256(m))
    }
    #[inline(always)]
    unsafe fn table_or(self, table: *const f32, a: __m256i, b: __m256i, m: __m256) -> Avx2 {
        let low = _mm256_set1_epi32(31);
        let i = _mm256_or_si256(
            _mm256_slli_epi32::<5>(_mm256_and_si256(a, low)),
            _mm256_and_si256(b, low),
        );
        Avx2(_mm256_mask_i32gather_ps::<4>(self.0, table, i, m))
    }
}
