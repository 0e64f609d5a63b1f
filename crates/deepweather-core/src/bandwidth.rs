//! Memory bandwidth of the machine, measured the way STREAM does (McCalpin, "Memory
//! bandwidth and machine balance", 1995): copy a = b, scale a = q·b, add a = b + c and triad
//! a = b + q·c over `f64` arrays much larger than the caches, with the bytes counted as
//! STREAM counts them (2 or 3 arrays × 8 bytes per element; write-allocate traffic not
//! counted). It is the floor every stage's time is measured against (DESIGN §10,
//! docs/PERFORMANCE.md).

use std::time::Instant;

use rayon::prelude::*;

/// Best bandwidth of each STREAM kernel, GB/s (10⁹ bytes per second).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Bandwidth {
    pub copy_gb_s: f64,
    pub scale_gb_s: f64,
    pub add_gb_s: f64,
    pub triad_gb_s: f64,
    /// Elements per array and the threads used.
    pub elements: usize,
    pub threads: usize,
}

/// Elements per parallel chunk (fixed, so every thread streams long runs).
const CHUNK: usize = 1 << 16;

/// Measures the four kernels over arrays of `mib` MiB each (use ≥ 4× the last-level cache)
/// with `threads` workers (0 = all cores), best of `repeats` runs each.
pub fn measure(mib: usize, threads: usize, repeats: usize) -> Bandwidth {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let n = (mib.max(1) << 20) / 8;
    pool.install(|| {
        let mut a = vec![0.0f64; n];
        let mut b = vec![0.0f64; n];
        let mut c = vec![0.0f64; n];
        // First touch in parallel, chunk by chunk, as the kernels will use them.
        for v in [&mut a, &mut b, &mut c] {
            v.par_chunks_mut(CHUNK)
                .enumerate()
                .for_each(|(i, x)| x.iter_mut().for_each(|y| *y = 1.0 + i as f64));
        }
        let q = 3.0f64;
        let best = |f: &mut dyn FnMut()| -> f64 {
            let mut t = f64::INFINITY;
            for _ in 0..repeats.max(1) {
                let t0 = Instant::now();
                f();
                t = t.min(t0.elapsed().as_secs_f64());
            }
            t
        };
        let gb = |arrays: usize, t: f64| (arrays * 8 * n) as f64 / t / 1e9;
        let t_copy = best(&mut || {
            a.par_chunks_mut(CHUNK)
                .zip(b.par_chunks(CHUNK))
                .for_each(|(x, y)| x.copy_from_slice(y))
        });
        let t_scale = best(&mut || {
            a.par_chunks_mut(CHUNK)
                .zip(b.par_chunks(CHUNK))
                .for_each(|(x, y)| x.iter_mut().zip(y).for_each(|(x, y)| *x = q * y))
        });
        let t_add = best(&mut || {
            a.par_chunks_mut(CHUNK)
                .zip(b.par_chunks(CHUNK).zip(c.par_chunks(CHUNK)))
                .for_each(|(x, (y, z))| {
                    x.iter_mut()
                        .zip(y.iter().zip(z))
                        .for_each(|(x, (y, z))| *x = y + z)
                })
        });
        let t_triad = best(&mut || {
            a.par_chunks_mut(CHUNK)
                .zip(b.par_chunks(CHUNK).zip(c.par_chunks(CHUNK)))
                .for_each(|(x, (y, z))| {
                    x.iter_mut()
                        .zip(y.iter().zip(z))
                        .for_each(|(x, (y, z))| *x = y + q * z)
                })
        });
        // Keep the results observable so the kernels are not optimised away.
        std::hint::black_box(&a);
        Bandwidth {
            copy_gb_s: gb(2, t_copy),
            scale_gb_s: gb(2, t_scale),
            add_gb_s: gb(3, t_add),
            triad_gb_s: gb(3, t_triad),
            elements: n,
            threads: rayon::current_num_threads(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernels run and report positive, finite rates (no timing is asserted).
    #[test]
    fn measures_positive_rates() {
        let b = measure(4, 1, 1);
        for x in [b.copy_gb_s, b.scale_gb_s, b.add_gb_s, b.triad_gb_s] {
            assert!(x.is_finite() && x > 0.0);
        }
        assert_eq!(b.elements, (4 << 20) / 8);
    }
}
