//! The cost of the stats row (`Simulation::stats`, one per step of `deepweather run`) and of
//! its parts on `standard-wall` after one step: the fastest of 200 calls of each, in ms, with
//! the thread count of `RAYON_NUM_THREADS` (the row's values are the same on any).
//!
//! `cargo run --release --example stats_probe`

use deepweather_core::springs::kinetic_energy_j;
use deepweather_core::{preset, Scene, Simulation};
use std::time::Instant;

/// The fastest of 200 calls of `f`, ms, and what they returned (so that none is optimised out).
fn fastest_ms(mut f: impl FnMut() -> f64) -> (f64, f64) {
    let mut best = f64::MAX;
    let mut sum = 0.0;
    for _ in 0..200 {
        let t = Instant::now();
        sum += f();
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    (best, sum)
}

fn main() {
    let scene = Scene::from_toml_str(preset("standard-wall").unwrap(), &[]).unwrap();
    let mut sim = Simulation::new(scene, 0).unwrap();
    sim.step();
    let (row, _) = fastest_ms(|| sim.stats().len() as f64);
    let (census, _) = fastest_ms(|| sim.mechanics_summary().max_displacement_m);
    let (ke, _) = fastest_ms(|| kinetic_energy_j(&sim.state, &sim.materials));
    println!(
        "stats row {row:.2} ms: whole-wall census {census:.2} ms, kinetic energy {ke:.2} ms \
         ({} voxels, {} touched)",
        sim.state.voxels.len(),
        sim.state.solver.touched.len()
    );
}
