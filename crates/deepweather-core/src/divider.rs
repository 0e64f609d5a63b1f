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

/// Independent chains per measurement: more than the unit's latency over its throughput, so
/// that the unit, not a chain, is what waits.
const CHAINS: usize = 8;

/// Measures `iters` rounds of [`CHAINS`] square roots and of as many divisions with the
/// vectors of `isa` (narrowed to what the CPU has), best of `repeats`.
pub fn measure(isa: Isa, iters: usize, repeats: usize) -> Divider {
    let isa = isa.min(Isa::detect());
    let iters = iters.max(1);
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
            // Values a spring's length and force take (metres, newtons), kept finite and
            // normal: a square root converges to 1, a division by a number just above 1
            // shrinks slowly.
            let mut a = [V::splat(0.01); CHAINS];
            for (i, x) in a.iter_mut().enumerate() {
                *x = V::splat(0.01 * (i + 1) as f32);
            }
            let t0 = Instant::now();
            for _ in 0..iters {
                for x in &mut a {
                    *x = x.sqrt();
                }
                std::hint::black_box(&mut a);
            }
            let t_sqrt = t0.elapsed().as_secs_f64();
            let b = V::splat(1.000_001);
            let t0 = Instant::now();
            for _ in 0..iters {
                for x in &mut a {
                    *x = x.div(b);
                }
                std::hint::black_box(&mut a);
            }
            let t_div = t0.elapsed().as_secs_f64();
            (t_sqrt, t_div, 4 * V::ROWS)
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
        let mut a: [f32; CHAINS] = std::array::from_fn(|i| 0.01 * (i + 1) as f32);
        let t0 = Instant::now();
        for _ in 0..iters {
            for x in &mut a {
                *x = x.sqrt();
            }
            std::hint::black_box(&mut a);
        }
        let t_sqrt = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        for _ in 0..iters {
            for x in &mut a {
                *x /= 1.000_001;
            }
            std::hint::black_box(&mut a);
        }
        (t_sqrt, t0.elapsed().as_secs_f64(), 1)
    }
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
