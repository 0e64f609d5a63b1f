//! Mechanics probe on a preset with its iron, rust and pipe cavities held saturated (the
//! `deepweather bench` scenario): per step, the springs stage's time, sweeps, voxel updates,
//! the voxels left unconverged and the springs broken.
//!
//! `cargo run --release --example mech_probe -- [PRESET] [STEPS] [--set KEY=VALUE ...]`

use deepweather_core::material::MaterialId;
use deepweather_core::{preset, Scene, Simulation};

fn wet(sim: &mut Simulation) {
    let v = &sim.state.voxels;
    let mut s = v.saturation.clone();
    for (i, x) in s.iter_mut().enumerate() {
        let m = v.material[i];
        if m == MaterialId::Iron as u8
            || m == MaterialId::Rust as u8
            || m == MaterialId::Space as u8
        {
            *x = 1.0;
        }
    }
    sim.set_saturation(&s).unwrap();
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).cloned().unwrap_or("standard-wall".into());
    let steps: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(10);
    let mut o = Vec::new();
    let mut i = 3;
    while i + 1 < args.len() {
        if args[i] == "--set" {
            let (k, v) = args[i + 1].split_once('=').unwrap();
            o.push((k.to_string(), v.to_string()));
        }
        i += 2;
    }
    let scene = Scene::from_toml_str(preset(&name).unwrap(), &o).unwrap();
    let mut sim = Simulation::new(scene, 0).unwrap();
    for step in 0..steps {
        wet(&mut sim);
        sim.step();
        let sv = &sim.state.solver;
        let st = sim.stats();
        let g = |k: &str| st.iter().find(|(n, _)| n == k).unwrap().1;
        println!(
            "step {step:4} springs {:8.2} ms breakage {:6.2} cracks {:6.2} sweeps {:3} updates {:9} evals {:10} residual {:7} touched {:7} broken {:7} loose {:6} fallen {:6} disp {:.2e}",
            sim.times.last[3].as_secs_f64() * 1e3,
            sim.times.last[4].as_secs_f64() * 1e3,
            sim.times.last[5].as_secs_f64() * 1e3,
            sv.last_sweeps,
            sv.last_updates,
            sv.last_spring_evals,
            sv.residual.len(),
            sv.touched.len(),
            g("springs_broken"),
            g("loose_voxels"),
            g("fallen_voxels"),
            g("max_displacement_m"),
        );
    }
}
