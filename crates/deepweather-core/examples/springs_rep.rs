//! The springs stage repeated on one state: the bench scenario (iron, rust and pipe cavities
//! held saturated) is run for WARMUP steps and the stages before the springs of the next
//! step, then the springs stage runs REPS times, each on a fresh copy of that state. Prints
//! the fastest and the median time and the work done, which is the same every time: an A/B
//! measure of the solver kernel that the machine's noise affects less than a full run.
//!
//! `cargo run --release --example springs_rep -- [PRESET] [WARMUP] [REPS] [ISA] [STAGE]`: ISA
//! (sse2, avx2, avx512, or `-` for the widest) limits the sweep's vector build (the same bits);
//! STAGE (a name of `deepweather_core::stats::STAGES`, `springs` unless given) repeats another
//! stage the same way, after the stages before it, e.g. `standard-wall 8 11 - breakage`.
//!
//! With `--from DIR` (anywhere among the arguments), the state is the checkpoint of the run in
//! the output folder DIR (`deepweather run`) after WARMUP more steps of that run, as it would
//! go on (nothing held wet; PRESET is then ignored): a stage late in a real run, e.g.
//! `--from out/standard-wall standard-wall 2 11 - water`.
//!
//! The line ends with the state's digest after the last repeat (the same for two builds that
//! leave the stage's bits as they were); for the water stage a second line gives the
//! particles, hops and flight substeps of one repeat. With `SPRINGS_REP_TIMES` set, every
//! repeat's time is printed too, in order (the machine's speed drifts within a run).

use deepweather_core::material::MaterialId;
use deepweather_core::stats::STAGES;
use deepweather_core::{preset, Scene, Simulation};

/// The bench scenario: iron, rust and pipe cavities held saturated.
fn wet(sim: &mut Simulation) {
    sim.saturate(&[MaterialId::Iron, MaterialId::Rust, MaterialId::Space]);
}

fn main() {
    let mut args: Vec<String> = std::env::args().collect();
    let from: Option<std::path::PathBuf> = args.iter().position(|a| a == "--from").map(|i| {
        let dir = args.get(i + 1).expect("--from DIR").into();
        args.drain(i..i + 2);
        dir
    });
    let name = args.get(1).cloned().unwrap_or("standard-wall".into());
    let warmup: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(8);
    let reps: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(15);
    let isa = args
        .get(4)
        .filter(|s| *s != "-")
        .map(|s| s.parse().unwrap());
    let stage_name = args.get(5).map(String::as_str).unwrap_or("springs");
    let stage = STAGES
        .iter()
        .position(|&s| s == stage_name)
        .unwrap_or_else(|| panic!("STAGE {stage_name:?} is not one of {STAGES:?}"));
    let mut sim = match &from {
        Some(dir) => {
            let text = std::fs::read_to_string(dir.join("scene.toml")).unwrap();
            let scene = Scene::from_toml_str(&text, &[]).unwrap();
            let path = dir.join("checkpoint.ckpt");
            Simulation::from_checkpoint_file(scene, &path, 0).unwrap()
        }
        None => Simulation::new(
            Scene::from_toml_str(preset(&name).unwrap(), &[]).unwrap(),
            0,
        )
        .unwrap(),
    };
    sim.state.solver.isa_limit = isa;
    let held_wet = from.is_none();
    for _ in 0..warmup {
        if held_wet {
            wet(&mut sim);
        }
        sim.step();
    }
    if held_wet {
        wet(&mut sim);
    }
    for before in 0..stage {
        sim.run_stage(before);
    }
    let base = sim.state.clone();
    let w0 = base.moisture.counters;
    let mut times = Vec::new();
    for _ in 0..reps {
        let mut next = base.clone();
        next.solver.reuse_buffers(&mut sim.state.solver);
        sim.state = next;
        times.push(sim.run_stage(stage).as_secs_f64() * 1e3);
    }
    if std::env::var_os("SPRINGS_REP_TIMES").is_some() {
        eprintln!("{times:.1?}");
    }
    times.sort_by(f64::total_cmp);
    let sv = &sim.state.solver;
    println!(
        "{stage_name} min {:.1} ms median {:.1} ms updates {} evals {} residual {} ({} reps) digest {:016x}",
        times[0],
        times[reps / 2],
        sv.last_updates,
        sv.last_spring_evals,
        sv.residual.len(),
        reps,
        sim.digest()
    );
    if stage_name == "water" {
        let w = sim.state.moisture.counters;
        println!(
            "water particles {} hops {} flight substeps {} (one rep)",
            w.particles_processed - w0.particles_processed,
            w.hops - w0.hops,
            w.flight_substeps - w0.flight_substeps
        );
    }
}
