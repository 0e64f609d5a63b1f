//! A parallel loop over phases that must run one after another (the springs stage's eight
//! block-parity passes of a sweep, docs/PERFORMANCE.md "Fifth sitting").
//!
//! A rayon parallel iterator per phase costs a fork and a join each time: the idle worker has
//! gone to sleep between phases and is woken (~50 µs on this VM), and its share is split into
//! pieces too coarse to balance the last blocks (~170 µs of a worker waiting per phase).
//! [`run`] instead starts every worker of the current pool once ([`rayon::broadcast`]). Each
//! worker takes the items of its own contiguous share of a phase one at a time, then single
//! items off the ends of the others' shares, and the workers meet at a spinning barrier
//! before the next phase, so one phase's writes are seen by the next.
//!
//! The results come back in item order whichever worker ran each item, so a caller that
//! merges them in order gets the same answer on any thread count.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How long a worker spins at the barrier before it starts yielding its core. Most waits are
/// the last item of a phase (up to ~0.2 ms); yielding after 54 µs made the sweeps slower on this
/// VM, and a worker whose partner lost its core stops spinning after this.
const SPIN_FOR: Duration = Duration::from_millis(1);

/// A barrier for the workers of one [`run`], which spins instead of sleeping: the waits are
/// about one item's work (tens of µs), shorter than a sleeping thread takes to wake.
struct SpinBarrier {
    workers: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    /// Set when a worker panicked: the others leave instead of waiting for it forever.
    poisoned: AtomicBool,
}

impl SpinBarrier {
    fn new(workers: usize) -> SpinBarrier {
        SpinBarrier {
            workers,
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
        }
    }

    /// Waits until every worker has arrived. The last one to arrive releases the others; its
    /// `Release` and their `Acquire` make every write before the barrier visible after it.
    fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.workers {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::Release);
            return;
        }
        let start = Instant::now();
        let mut spins = 0u32;
        while self.generation.load(Ordering::Acquire) == generation {
            if self.poisoned.load(Ordering::Relaxed) {
                panic!("a worker of the phased loop panicked");
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(1024) || start.elapsed() < SPIN_FOR {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Marks the barrier poisoned when its worker unwinds, so the others do not wait for it.
struct PoisonOnPanic<'a>(&'a SpinBarrier);

impl Drop for PoisonOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.poisoned.store(true, Ordering::Relaxed);
        }
    }
}

/// A share of items `lo..hi`, packed into one word so that taking from either end is one
/// compare-and-swap.
fn share(lo: usize, hi: usize) -> u64 {
    lo as u64 | (hi as u64) << 32
}

/// Takes an item off `range`: the first when `front`, else the last.
fn take(range: &AtomicU64, front: bool) -> Option<usize> {
    let mut cur = range.load(Ordering::Relaxed);
    loop {
        let (lo, hi) = (cur & u32::MAX as u64, cur >> 32);
        if lo >= hi {
            return None;
        }
        let (next, item) = if front {
            (cur + 1, lo)
        } else {
            (cur - (1 << 32), hi - 1)
        };
        match range.compare_exchange_weak(cur, next, Ordering::Relaxed, Ordering::Relaxed) {
            Ok(_) => return Some(item as usize),
            Err(now) => cur = now,
        }
    }
}

/// The next item for worker `me`: from the front of its own share, else from the back of
/// another's. Sweeps that repeat the same blocks so keep each block on one worker (its copy
/// stays in that core's cache) while the ends still balance item by item.
fn claim(shares: &[AtomicU64], me: usize) -> Option<usize> {
    let w = shares.len();
    take(&shares[me], true).or_else(|| (1..w).find_map(|k| take(&shares[(me + k) % w], false)))
}

/// Runs `f(phase, item)` for every item of every phase, `lens[phase]` items each, on the
/// workers of the current rayon pool: the items of one phase in parallel, phase after phase.
/// Every call of phase `p` returns before any call of phase `p + 1` begins, and sees its
/// writes. Returns the results as `out[phase][item]`.
///
/// `f` must not wait for other rayon work: the other workers are inside this loop.
pub fn run<T, F>(lens: &[usize], f: F) -> Vec<Vec<T>>
where
    T: Send,
    F: Fn(usize, usize) -> T + Sync,
{
    let workers = rayon::current_num_threads();
    let busiest = lens.iter().copied().max().unwrap_or(0);
    if workers < 2 || busiest < 2 {
        return lens
            .iter()
            .enumerate()
            .map(|(p, &n)| (0..n).map(|i| f(p, i)).collect())
            .collect();
    }
    // Worker w owns the w-th contiguous share of each phase's items and takes them from the
    // front; a worker whose share is done takes the others' from their backs.
    let shares: Vec<Vec<AtomicU64>> = lens
        .iter()
        .map(|&n| {
            (0..workers)
                .map(|w| AtomicU64::new(share(n * w / workers, n * (w + 1) / workers)))
                .collect()
        })
        .collect();
    let barrier = SpinBarrier::new(workers);
    let parts: Vec<Vec<(usize, usize, T)>> = rayon::broadcast(|ctx| {
        debug_assert_eq!(ctx.num_threads(), workers);
        let me = ctx.index();
        let _guard = PoisonOnPanic(&barrier);
        let mut mine = Vec::new();
        for (p, shares) in shares.iter().enumerate() {
            while let Some(i) = claim(shares, me) {
                mine.push((p, i, f(p, i)));
            }
            if p + 1 < lens.len() {
                barrier.wait();
            }
        }
        mine
    });
    let mut out: Vec<Vec<Option<T>>> = lens
        .iter()
        .map(|&n| (0..n).map(|_| None).collect())
        .collect();
    for (p, i, t) in parts.into_iter().flatten() {
        out[p][i] = Some(t);
    }
    out.into_iter()
        .map(|phase| {
            phase
                .into_iter()
                .map(|t| t.expect("every item is claimed once"))
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    }

    #[test]
    fn every_item_runs_once_and_comes_back_in_order() {
        let lens = [5, 0, 1, 33, 2];
        for threads in [1, 2, 3] {
            let calls = AtomicU64::new(0);
            let out = pool(threads).install(|| {
                run(&lens, |p, i| {
                    calls.fetch_add(1, Ordering::Relaxed);
                    (p, i)
                })
            });
            assert_eq!(calls.load(Ordering::Relaxed), 41, "{threads} threads");
            for (p, phase) in out.iter().enumerate() {
                assert_eq!(phase.len(), lens[p]);
                for (i, &r) in phase.iter().enumerate() {
                    assert_eq!(r, (p, i), "{threads} threads");
                }
            }
        }
    }

    #[test]
    fn a_phase_sees_every_write_of_the_one_before() {
        // Item i of phase p reads its two neighbour cells, then writes p + 2 into its own:
        // phase p - 1 left p + 1 there, and this phase may have written p + 2 already. A
        // worker running ahead into phase p + 1 before phase p is done would read p + 1.
        let n = 64;
        let cells: Vec<AtomicU64> = (0..n).map(|_| AtomicU64::new(1)).collect();
        let ok = pool(2).install(|| {
            run(&[n; 12], |p, i| {
                let l = cells[(i + n - 1) % n].load(Ordering::Relaxed);
                let r = cells[(i + 1) % n].load(Ordering::Relaxed);
                // One slow item per phase: the other worker runs out of items while it runs.
                if i == 5 {
                    let t = std::time::Instant::now();
                    while t.elapsed() < std::time::Duration::from_micros(300) {
                        std::hint::spin_loop();
                    }
                }
                cells[i].store(p as u64 + 2, Ordering::Relaxed);
                let seen = |v: u64| v == p as u64 + 1 || v == p as u64 + 2;
                seen(l) && seen(r)
            })
        });
        assert!(ok.iter().flatten().all(|&ok| ok));
        assert!(cells.iter().all(|c| c.load(Ordering::Relaxed) == 13));
    }

    #[test]
    fn a_panicking_item_panics_the_loop_instead_of_hanging_it() {
        let r = std::panic::catch_unwind(|| {
            pool(2).install(|| {
                run(&[4, 4, 4], |p, i| {
                    if p == 0 && i == 3 {
                        panic!("item failed");
                    }
                    i
                })
            })
        });
        assert!(r.is_err());
    }
}
