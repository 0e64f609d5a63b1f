//! Criterion benchmarks of generation and of one full step on the `small-wall` and
//! `standard-wall` presets. Per-stage benches are added with each stage.

use criterion::{criterion_group, criterion_main, Criterion};
use deepweather_core::{preset, Scene, Simulation};

fn scene(name: &str) -> Scene {
    Scene::from_toml_str(preset(name).expect("preset"), &[]).expect("valid preset")
}

fn bench_generate(c: &mut Criterion) {
    let s = scene("standard-wall");
    c.bench_function("generate/standard-wall", |b| {
        b.iter(|| Simulation::new(s.clone(), 0).expect("generate"))
    });
}

fn bench_step(c: &mut Criterion) {
    let mut sim = Simulation::new(scene("small-wall"), 0).expect("generate");
    c.bench_function("step/small-wall", |b| b.iter(|| sim.step()));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench_generate, bench_step
}
criterion_main!(benches);
