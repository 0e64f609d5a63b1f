//! Throughput of the square root and the division of the solver's vectors on this machine:
//! the compute floor of the springs stage, as [`crate::bandwidth`] gives the memory floor of
//! every stage (DESIGN §10, docs/PERFORMANCE.md).
//!
//! Every spring a voxel update evaluates takes a square root (its length) and a division
//! (its force over its length), and every update three divisions and a square root more (the
//! step, its length): none can be left out without changing the bits, and a core has one
//! unit for both. Their time per lane, measured here on eight independent chains of the
//! vector build the sweep runs ([`Isa`]), bounds the stage from below on any layout.

use std::time::Instant;

use crate::springs::Isa;

/// Best time per lane of one square root and one division, ns, on one core.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Divider {
    pub sqrt_ns: f64,
    pub div_ns: f64,
    /// Lanes per vector of the build measured.
    pub lanes: usize,
    pub isa: Isa,
}

/// Independent chains per measurement, kept in registers: more than the unit's latency over
/// its throughput (~3 for the square root and ~4 for the division on Zen 3), so that the
/// unit, not a chain, is what waits.
const CHAINS: usize = 8;

/// Rounds per run at most (the chains stay normal numbers for any count; this bounds the
/// time).
const MAX_ITERS: usize = 1 << 26;

/// Measures `iters` rounds (at most [`MAX_ITERS`], rounded up to even) of [`CHAINS`] square
/// roots and of as many divisions with the vectors of `isa` (narrowed to what the CPU has),
/// best of `repeats`. The square roots run from lengths of 0.01–0.08 towards 1, the
/// divisions divide by 1 + 10⁻⁶ and by 1 − 10⁻⁶ in turn, so every operand stays a normal
/// number (a CPU whose unit is faster on some operands, as older ones were on 1.0, would
/// show that).
pub fn measure(isa: Isa, iters: usize, repeats: usize) -> Divider {
    let isa = isa.min(Isa::detect());
    let iters = iters.clamp(2, MAX_ITERS).next_multiple_of(2);
    let mut best = (f64::INFINITY, f64::INFINITY);
    let mut lanes = 1;
    for _ in 0..repeats.max(1) {
        let (s, d, l) = run(isa, iters);
        best = (best.0.min(s), best.1.min(d));
        lanes = l;
    }
    let per_lane = |t: f64| t * 1e9 / (iters * CHAINS * lanes) as f64;
    Divider {
        sqrt_ns: per_lane(best.0),
        div_ns: per_lane(best.1),
        lanes,
        isa,
    }
}

/// Seconds for the square roots, for the divisions, and the lanes per vector.
fn run(isa: Isa, iters: usize) -> (f64, f64, usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::simd::{Avx2, Simd, Sse};
        #[target_feature(enable = "avx2,avx512f,avx512vl")]
        unsafe fn avx512(iters: usize) -> (f64, f64, usize) {
            chains::<Avx2>(iters)
        }
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(iters: usize) -> (f64, f64, usize) {
            chains::<Avx2>(iters)
        }
        #[inline(always)]
        unsafe fn chains<V: Simd>(iters: usize) -> (f64, f64, usize) {
            // SAFETY: the caller runs where the CPU has V's features.
            let (s, d) = time_chains(
                |x| unsafe { V::splat(x) },
                |x| unsafe { x.sqrt() },
                |x, y| unsafe { x.div(y) },
                iters,
            );
            (s, d, 4 * V::ROWS)
        }
        // SAFETY: each build runs only where the CPU has its features (`Isa::detect`).
        unsafe {
            match isa {
                Isa::Avx512 => avx512(iters),
                Isa::Avx2 => avx2(iters),
                Isa::Sse2 => chains::<Sse>(iters),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        let (s, d) = time_chains(|x| x, f32::sqrt, |x, y| x / y, iters);
        (s, d, 1)
    }
}

/// Seconds for `iters` rounds of [`CHAINS`] square roots, then for as many rounds of
/// divisions, on values of type `T` (`splat` makes one from an `f32`).
#[inline(always)]
fn time_chains<T: Copy>(
    splat: impl Fn(f32) -> T,
    sqrt: impl Fn(T) -> T,
    div: impl Fn(T, T) -> T,
    iters: usize,
) -> (f64, f64) {
    // The chains are opaque to the compiler after the clock is read and read before it is
    // read again (so the loop stays between the two), and stay in registers in between (a
    // store and reload per round would add to each chain's latency).
    let mut a: [T; CHAINS] = std::array::from_fn(|i| splat(0.01 * (i + 1) as f32));
    let t0 = Instant::now();
    a = std::hint::black_box(a);
    for _ in 0..iters {
        for x in &mut a {
            *x = sqrt(*x);
        }
    }
    std::hint::black_box(&a);
    let t_sqrt = t0.elapsed().as_secs_f64();
    let (up, down) = (splat(1.000_001), splat(0.999_999));
    let t0 = Instant::now();
    a = std::hint::black_box(a);
    for _ in 0..iters / 2 {
        for x in &mut a {
            *x = div(*x, up);
        }
        for x in &mut a {
            *x = div(*x, down);
        }
    }
    std::hint::black_box(&a);
    (t_sqrt, t0.elapsed().as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every build the CPU has reports positive, finite times per lane for the lanes of its
    /// vectors, and a build the CPU lacks is measured as the widest it has (no timing is
    /// asserted).
    #[test]
    fn measures_every_build_the_cpu_has() {
        for isa in Isa::ALL {
            let d = measure(isa, 1000, 1);
            assert!(d.sqrt_ns.is_finite() && d.sqrt_ns > 0.0, "{d:?}");
            assert!(d.div_ns.is_finite() && d.div_ns > 0.0, "{d:?}");
            assert_eq!(d.isa, isa.min(Isa::detect()));
            let lanes = match d.isa {
                _ if !cfg!(target_arch = "x86_64") => 1,
                Isa::Sse2 => 4,
                Isa::Avx2 | Isa::Avx512 => 8,
            };
            assert_eq!(d.lanes, lanes, "{d:?}");
        }
    }
}
