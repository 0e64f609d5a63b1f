//! The springs stage repeated on one state: the bench scenario (iron, rust and pipe cavities
//! held saturated) is run for WARMUP steps and the stages before the springs of the next
//! step, then the springs stage runs REPS times, each on a fresh copy of that state. Prints
//! the fastest and the median time and the work done, which is the same every time: an A/B
//! measure of the solver kernel that the machine's noise affects less than a full run.
//!
//! `cargo run --release --example springs_rep -- [PRESET] [WARMUP] [REPS] [ISA]`: ISA (sse2, avx2,
//! avx512) limits the sweep's vector build (the same bits).

use deepweather_core::material::MaterialId;
use deepweather_core::{preset, Scene, Simulation};

/// The bench scenario: iron, rust and pipe cavities held saturated.
fn wet(sim: &mut Simulation) {
    sim.saturate(&[MaterialId::Iron, MaterialId::Rust, MaterialId::Space]);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).cloned().unwrap_or("standard-wall".into());
    let warmup: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(8);
    let reps: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(15);
    let isa = args.get(4).map(|s| s.parse().unwrap());
    let scene = Scene::from_toml_str(preset(&name).unwrap(), &[]).unwrap();
    let mut sim = Simulation::new(scene, 0).unwrap();
    sim.state.solver.isa_limit = isa;
    for _ in 0..warmup {
        wet(&mut sim);
        sim.step();
    }
    wet(&mut sim);
    for stage in 0..3 {
        sim.run_stage(stage);
    }
    let base = sim.state.clone();
    let mut times = Vec::new();
    for _ in 0..reps {
        let mut next = base.clone();
        next.solver.reuse_buffers(&mut sim.state.solver);
        sim.state = next;
        times.push(sim.run_stage(3).as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let sv = &sim.state.solver;
    println!(
        "springs min {:.1} ms median {:.1} ms updates {} evals {} residual {} ({} reps)",
        times[0],
        times[reps / 2],
        sv.last_updates,
        sv.last_spring_evals,
        sv.residual.len(),
        reps
    );
}
