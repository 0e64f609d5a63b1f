//! Criterion benchmarks: generation, one full step, and each of the nine stages of the loop
//! (DESIGN §4) on its own, plus the grid tools (connected components, marching cubes).
//!
//! The stage benches use the bench scenario of `deepweather bench` on a coarsened
//! standard wall (h = 11 mm, ~120k voxels, so the whole suite runs in about a minute): iron,
//! rust and pipe cavities kept saturated so rust grows and the plaster cracks. After warm-up
//! steps, the state just before stage i of the next step is cloned for every iteration (the
//! clone is not timed) and stage i runs on the clone, so each stage sees what it sees in a
//! run. `cargo bench -p deepweather-core -- stage/` runs only those.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use deepweather_core::climate::phase_at;
use deepweather_core::sim::STAGE_FNS;
use deepweather_core::stats::STAGES;
use deepweather_core::{preset, MaterialId, Scene, Simulation, StepContext};

fn scene(name: &str, sets: &[(&str, &str)]) -> Scene {
    let sets: Vec<(String, String)> = sets
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Scene::from_toml_str(preset(name).expect("preset"), &sets).expect("valid preset")
}

/// Keeps iron, rust and space saturated (the bench scenario's `prepare`).
fn prepare(sim: &mut Simulation) {
    sim.saturate(&[MaterialId::Iron, MaterialId::Rust, MaterialId::Space]);
}

/// The bench scenario on a coarsened standard wall after `warmup` steps.
fn scenario(warmup: u64) -> Simulation {
    let mut sim =
        Simulation::new(scene("standard-wall", &[("patch.h", "0.011")]), 2).expect("generate");
    for _ in 0..warmup {
        prepare(&mut sim);
        sim.step();
    }
    prepare(&mut sim);
    sim
}

fn bench_generate(c: &mut Criterion) {
    let s = scene("standard-wall", &[]);
    c.bench_function("generate/standard-wall", |b| {
        b.iter(|| Simulation::new(s.clone(), 0).expect("generate"))
    });
}

fn bench_step(c: &mut Criterion) {
    let mut sim = Simulation::new(scene("small-wall", &[]), 0).expect("generate");
    c.bench_function("step/small-wall", |b| b.iter(|| sim.step()));
}

fn bench_stages(c: &mut Criterion) {
    let mut sim = scenario(20);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(sim.threads())
        .build()
        .expect("pool");
    let mut g = c.benchmark_group("stage");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
    for (i, name) in STAGES.iter().enumerate() {
        let before = sim.state.clone();
        let (phase_index, phase) = phase_at(&sim.scene.climate, sim.time_s);
        let ctx = StepContext {
            scene: &sim.scene,
            materials: &sim.materials,
            step: sim.step_index,
            time_s: sim.time_s,
            dt: sim.scene.simulation.dt,
            phase,
            phase_index,
            seed: sim.scene.simulation.seed,
        };
        g.bench_function(*name, |b| {
            b.iter_batched(
                || before.clone(),
                |mut state| {
                    pool.install(|| STAGE_FNS[i](&mut state, &ctx));
                    state // dropped outside the timing
                },
                BatchSize::LargeInput,
            )
        });
        // Move the real state on to just before the next stage.
        sim.run_stage(i);
    }
    g.finish();
}

fn bench_grids(c: &mut Criterion) {
    let sim = Simulation::new(scene("standard-wall", &[]), 0).expect("generate");
    let l = &sim.state.lattice;
    let v = &sim.state.voxels;
    let mut grid = vec![0u8; l.cells()];
    for (c, &id) in l.occupancy.iter().enumerate() {
        if id != deepweather_core::lattice::EMPTY {
            grid[c] = v.material[id as usize] + 1;
        }
    }
    let dims = [l.nx, l.ny, l.nk()];
    let mut g = c.benchmark_group("grid");
    g.sample_size(10);
    g.bench_function("components-26/standard-wall", |b| {
        b.iter(|| {
            deepweather_core::components::label(
                &grid,
                dims,
                deepweather_core::components::Connectivity::TwentySix,
            )
        })
    });
    // Lime plaster occupancy as a volume (k fastest = x): the marching-cubes input.
    let vol: Vec<f32> = grid.iter().map(|&m| (m == 1) as u8 as f32).collect();
    g.bench_function("marching-cubes/standard-wall", |b| {
        b.iter(|| deepweather_core::marching_cubes::marching_cubes(&vol, [l.nk(), l.ny, l.nx], 0.5))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench_generate, bench_step, bench_stages, bench_grids
}
criterion_main!(benches);
