//! Mechanics behaviour (DESIGN §6–§8, issue #4): reactions, springs, breakage, cracks,
//! connectivity, growth and falling. Water transport is not used: saturation is prescribed.

use deepweather_core::material::MaterialId;
use deepweather_core::voxel::{EXPOSED, FALLEN};
use deepweather_core::{Scene, Simulation};

/// A lime-plaster wall with an iron pipe along y, cover `cover` m over the pipe.
fn pipe_scene(cover: f64, extra: &str) -> String {
    let d = 0.04;
    let z = cover + d / 2.0;
    format!(
        r#"
[patch]
size = [0.2, 0.2, 0.1]
h = 0.005
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.1

[[inserts]]
kind = "pipe"
material = "iron"
axis = "y"
outer_diameter = {d}
wall_thickness = 0.006
position = [0.1, {z}]

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 0.0
temperature_c = 12.0

[simulation]
dt = 1.0
steps = 1000
time_acceleration = 1.0e7
threads = 1
{extra}
"#
    )
}

fn sim(text: &str, overrides: &[(&str, &str)], threads: usize) -> Simulation {
    let o: Vec<(String, String)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Simulation::new(Scene::from_toml_str(text, &o).expect("valid scene"), threads).expect("sim")
}

/// Keeps the iron and rust voxels with y in [y0, y1] (m) saturated: a wet stretch of pipe.
fn wet_pipe(sim: &mut Simulation, y0: f32, y1: f32) {
    let v = &mut sim.state.voxels;
    for i in 0..v.len() {
        let m = v.material[i];
        let y = v.pos[i][1];
        if (m == MaterialId::Iron as u8 || m == MaterialId::Rust as u8) && y >= y0 && y <= y1 {
            v.saturation[i] = 1.0;
        }
    }
}

fn stat(sim: &Simulation, name: &str) -> f64 {
    sim.stats()
        .into_iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| v)
        .unwrap_or_else(|| panic!("no stat {name}"))
}

#[test]
#[ignore]
fn explore_rust_pipe() {
    let mut s = sim(&pipe_scene(0.015, ""), &[], 0);
    for step in 0..400 {
        wet_pipe(&mut s, 0.07, 0.13);
        s.step();
        if step % 20 == 0 {
            println!(
                "step {step} rust {:.4} L broken {} cracks {} loose {} fallen {} created {} exp {} maxd {:.2e} ke {:.2e} sweeps {} upd {} ms {:?}",
                stat(&s, "rust_volume_l"),
                stat(&s, "springs_broken"),
                stat(&s, "cracks"),
                stat(&s, "loose_voxels"),
                stat(&s, "fallen_voxels"),
                stat(&s, "created_voxels"),
                stat(&s, "rust_exposed_voxels"),
                stat(&s, "max_displacement_m"),
                stat(&s, "kinetic_energy_j"),
                s.state.solver.last_sweeps,
                s.state.solver.last_updates,
                s.times.last.iter().map(|d| d.as_secs_f64() * 1e3).map(|x| (x * 10.0).round() / 10.0).collect::<Vec<_>>(),
            );
        }
    }
    for p in &s.state.pieces.loose {
        let mut c = [0usize; 12];
        for &v in p {
            c[s.state.voxels.material[v as usize] as usize] += 1;
        }
        println!("loose piece {} voxels, materials {:?}", p.len(), c);
    }
    for p in s.fallen_pieces() {
        let mut c = [0usize; 12];
        for &v in &p.voxels {
            c[s.state.voxels.material[v as usize] as usize] += 1;
        }
        println!("fallen piece {} at step {}: {} voxels, materials {:?}", p.id, p.step, p.voxels.len(), c);
    }
    let _ = (EXPOSED, FALLEN);
}
