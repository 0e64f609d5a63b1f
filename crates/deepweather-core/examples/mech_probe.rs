//! Mechanics probe on a preset with its iron, rust and pipe cavities held saturated (the
//! `deepweather bench` scenario): per step, the springs stage's time, sweeps, voxel updates,
//! the voxels left unconverged and the springs broken; the water stage's time and its
//! guessed walks so far (applied / walked again); at the end the state's digest.
//!
//! With `--unbalance`, also how far each step leaves the wall from equilibrium, measured
//! independently of the solver (a full pass over the voxels, not part of the stage times).
//!
//! With `--from DIR`, it continues the run in the output folder DIR (`deepweather run`) from
//! its checkpoint instead, as that run would (nothing held wet): the solver late in a real run.
//!
//! With `--isa sse2|avx2|avx512`, the solver's sweep uses at most that vector build (the same
//! bits; for A/B measurements on one CPU).
//!
//! `cargo run --release --example mech_probe -- [PRESET] [STEPS] [--unbalance] [--set KEY=VALUE ...] [--from DIR] [--isa ISA]`

use deepweather_core::material::MaterialId;
use deepweather_core::springs::{contact, movable, spring_force, strides};
use deepweather_core::voxel::FALLEN;
use deepweather_core::{preset, Scene, Simulation};
use rayon::prelude::*;

/// A measure of how far the state is from equilibrium, independent of the solver: per movable
/// voxel, |Σ f + m·g| / Σ k (the length of a Jacobi step), as (voxels above `tol`, the sum).
fn unbalance(sim: &Simulation, tol: f32) -> (usize, f64) {
    let st = &sim.state;
    let (l, v) = (&st.lattice, &st.voxels);
    let Some(pairs) = st.solver.pairs.as_ref() else {
        return (0, 0.0);
    };
    let stride = strides(l);
    let h = l.h as f32;
    let g = sim.scene.mechanics.gravity_m_s2 as f32;
    (0..v.len())
        .into_par_iter()
        .filter(|&i| movable(v, i))
        .map(|i| {
            let c = v.cell[i] as usize;
            let mut f = [0.0f32, -pairs.mass[v.material[i] as usize] * g, 0.0];
            let mut ks = 0.0f32;
            for k in 0..18 {
                let Some(w) = contact(l, v, &stride, c, l.coords(c), k) else {
                    continue;
                };
                if v.flags[w] & FALLEN != 0 {
                    continue;
                }
                if let Some((fk, kk)) = spring_force(v, pairs, &st.solver.rest_scale, h, i, w, k) {
                    f = [f[0] + fk[0], f[1] + fk[1], f[2] + fk[2]];
                    ks += kk;
                }
            }
            if ks <= 0.0 {
                return (0, 0.0);
            }
            let d = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() / ks;
            ((d > tol) as usize, d as f64)
        })
        .reduce(|| (0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
}

/// The bench scenario: iron, rust and pipe cavities held saturated.
fn wet(sim: &mut Simulation) {
    sim.saturate(&[MaterialId::Iron, MaterialId::Rust, MaterialId::Space]);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).cloned().unwrap_or("standard-wall".into());
    let steps: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(10);
    let mut o = Vec::new();
    let mut probe = false;
    let mut from: Option<std::path::PathBuf> = None;
    let mut isa = None;
    let mut i = 3;
    while i < args.len() {
        if args[i] == "--isa" && i + 1 < args.len() {
            isa = Some(args[i + 1].parse().unwrap());
            i += 2;
            continue;
        }
        if args[i] == "--from" && i + 1 < args.len() {
            from = Some(args[i + 1].clone().into());
            i += 2;
            continue;
        }
        if args[i] == "--unbalance" {
            probe = true;
            i += 1;
            continue;
        }
        if args[i] == "--set" && i + 1 < args.len() {
            let (k, v) = args[i + 1].split_once('=').unwrap();
            o.push((k.to_string(), v.to_string()));
        }
        i += 2;
    }
    let mut sim = match &from {
        Some(dir) => {
            let text = std::fs::read_to_string(dir.join("scene.toml")).unwrap();
            let scene = Scene::from_toml_str(&text, &o).unwrap();
            let path = dir.join("checkpoint.ckpt");
            Simulation::from_checkpoint_file(scene, &path, 0).unwrap()
        }
        None => {
            let scene = Scene::from_toml_str(preset(&name).unwrap(), &o).unwrap();
            Simulation::new(scene, 0).unwrap()
        }
    };
    sim.state.solver.isa_limit = isa;
    for step in 0..steps {
        if from.is_none() {
            wet(&mut sim);
        }
        sim.step();
        let sv = &sim.state.solver;
        let st = sim.stats();
        let g = |k: &str| st.iter().find(|(n, _)| n == k).unwrap().1;
        let (n_off, sum_off) = if probe {
            unbalance(&sim, 1.07e-7)
        } else {
            (0, 0.0)
        };
        println!(
            "step {step:4} off {n_off:7} {sum_off:.3e} springs {:8.2} ms breakage {:6.2} cracks {:6.2} step {:7.2} sweeps {:3} updates {:9} evals {:10} residual {:7} touched {:7} broken {:7} loose {:6} fallen {:6} disp {:.2e} water {:6.2} ms guesses {}/{}",
            sim.times.last[3].as_secs_f64() * 1e3,
            sim.times.last[4].as_secs_f64() * 1e3,
            sim.times.last[5].as_secs_f64() * 1e3,
            sim.times.last.iter().map(|t| t.as_secs_f64()).sum::<f64>() * 1e3,
            sv.last_sweeps,
            sv.last_updates,
            sv.last_spring_evals,
            sv.residual.len(),
            sv.touched.len(),
            g("springs_broken"),
            g("loose_voxels"),
            g("fallen_voxels"),
            g("max_displacement_m"),
            sim.times.last[0].as_secs_f64() * 1e3,
            sim.state.moisture.guesses.applied,
            sim.state.moisture.guesses.redone,
        );
        let _ = std::io::Write::flush(&mut std::io::stdout());
    }
    println!("digest {:016x}", sim.digest());
}
