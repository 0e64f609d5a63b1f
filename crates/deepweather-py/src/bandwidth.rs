//! `bandwidth()`: the machine's STREAM-like memory bandwidth (core `bandwidth.rs`);
//! `divider()`: the throughput of the solver vectors' square root and division (core
//! `divider.rs`).

use pyo3::prelude::*;

/// STREAM-like memory bandwidth of this machine: copy, scale, add and triad over arrays of
/// `mib` MiB with `threads` workers (0 = all cores), best of `repeats`; (name, value) pairs,
/// GB/s, plus `elements` and `threads`.
#[pyfunction]
#[pyo3(signature = (threads = 0, mib = 256, repeats = 5))]
pub fn bandwidth(
    py: Python<'_>,
    threads: usize,
    mib: usize,
    repeats: usize,
) -> Vec<(&'static str, f64)> {
    let b = py.allow_threads(|| deepweather_core::bandwidth::measure(mib, threads, repeats));
    vec![
        ("copy_gb_s", b.copy_gb_s),
        ("scale_gb_s", b.scale_gb_s),
        ("add_gb_s", b.add_gb_s),
        ("triad_gb_s", b.triad_gb_s),
        ("elements", b.elements as f64),
        ("threads", b.threads as f64),
    ]
}

/// Best time per lane of one square root and one division of the solver's vectors on one
/// core, ns (the vector build the sweep runs, `iters` rounds of eight independent chains,
/// best of `repeats`); (name, value) pairs, plus `lanes`.
#[pyfunction]
#[pyo3(signature = (iters = 2_000_000, repeats = 5))]
pub fn divider(py: Python<'_>, iters: usize, repeats: usize) -> Vec<(&'static str, f64)> {
    let d = py.allow_threads(|| {
        deepweather_core::divider::measure(deepweather_core::springs::Isa::detect(), iters, repeats)
    });
    vec![
        ("sqrt_ns_per_lane", d.sqrt_ns),
        ("div_ns_per_lane", d.div_ns),
        ("lanes", d.lanes as f64),
    ]
}
