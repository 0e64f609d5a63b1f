//! Stage 8 — growth: a swelling voxel whose growth has reached the room it needs instantiates
//! a new voxel of its kind in an adjacent vacant cell and hands it part of its energy (paper
//! §3 step 8 and Fig. 8, DESIGN §6).
//!
//! A product voxel (rust, ice; in the wall, not loose) with g ≥ 2 holds at least one whole
//! voxel volume more than its cell. If a face-neighbour cell is vacant — `EMPTY` (air in front
//! of the wall, a gap left by fallen material) or holding a `space` voxel, which is converted —
//! one such cell (drawn with the `Growth` random stream) receives a new voxel of the parent's
//! material. Exact accounting: the child's own volume is one voxel volume taken from the
//! parent's growth (g_parent −= 1, g_child = 1), and the parent's remaining energy is shared
//! equally (e_child = e/2, e_parent = e − e/2), so Σ(g + e) over products is unchanged.
//!
//! A new voxel starts at its cell centre shifted by the parent's displacement, at zero
//! saturation, and is linked by springs to its in-wall, non-loose neighbours. A converted
//! `space` voxel keeps its id and position; its water stays (saturation rescaled by
//! θ_s,space/θ_s,product, capped at 1; any excess is bound by the product and counted in
//! `water.reacted_l`). New voxels in the air update the `EXPOSED` flags around them.

use crate::generator::refresh_exposed;
use crate::lattice::{opposite, EMPTY, NEIGHBOURS};
use crate::material::MaterialId;
use crate::reactions::add_products;
use crate::rng::{Rng, Stream};
use crate::sim::StepContext;
use crate::state::State;
use crate::voxel::{FALLEN, LOOSE};

/// Runs the growth stage for one step.
pub fn run(state: &mut State, ctx: &StepContext) {
    let State {
        lattice,
        voxels,
        water,
        solver,
        reactions,
        events,
        moisture,
        ..
    } = state;
    let vol_l = lattice.h.powi(3) * 1000.0;
    let theta_space = ctx.materials.get(MaterialId::Space).theta_s;
    let candidates: Vec<u32> = reactions
        .products
        .iter()
        .copied()
        .filter(|&v| {
            let v = v as usize;
            voxels.growth[v] >= 2.0 && voxels.flags[v] & FALLEN == 0
        })
        .collect();
    let mut new_products = Vec::new();
    let mut filled: Vec<usize> = Vec::new();
    for &v in &candidates {
        let vi = v as usize;
        let cell = voxels.cell[vi] as usize;
        let mut vacant: Vec<(usize, usize)> = Vec::with_capacity(6);
        for k in 0..6 {
            if let Some(c) = lattice.neighbour(cell, k) {
                let w = lattice.occupancy[c];
                if w == EMPTY
                    || (voxels.material[w as usize] == MaterialId::Space as u8
                        && voxels.flags[w as usize] & (LOOSE | FALLEN) == 0)
                {
                    vacant.push((k, c));
                }
            }
        }
        if vacant.is_empty() {
            continue;
        }
        let mut rng = Rng::new(ctx.seed, Stream::Growth, ctx.step, v as u64);
        let (_, c) = vacant[rng.below(vacant.len() as u64) as usize];
        let m = voxels.material[vi];
        let product = MaterialId::from_u8(m).expect("material");
        let e = voxels.energy[vi];
        let e_child = e * 0.5;
        voxels.growth[vi] -= 1.0;
        voxels.energy[vi] = e - e_child;
        let w = lattice.occupancy[c];
        let child = if w == EMPTY {
            let centre = lattice.cell_centre(c);
            let home = lattice.cell_centre(cell);
            let p = voxels.pos[vi];
            let pos = [
                (centre[0] + (p[0] as f64 - home[0])) as f32,
                (centre[1] + (p[1] as f64 - home[1])) as f32,
                (centre[2] + (p[2] as f64 - home[2])) as f32,
            ];
            let id = voxels.push(product, c as u32, pos);
            lattice.occupancy[c] = id;
            filled.push(c);
            voxels.link_springs(lattice, id);
            // No springs to loose voxels: they no longer interact with the wall.
            for k in 0..NEIGHBOURS {
                if let Some(n) = lattice.neighbour_voxel(c, k) {
                    if voxels.flags[n as usize] & LOOSE != 0 {
                        voxels.springs[id as usize] &= !(1 << k);
                        voxels.springs[n as usize] &= !(1 << opposite(k));
                    }
                }
            }
            events.created_voxels += 1;
            id
        } else {
            let wi = w as usize;
            let theta_p = ctx.materials.get(product).theta_s;
            let held = voxels.saturation[wi] as f64 * theta_space;
            let s = if theta_p > 0.0 {
                (held / theta_p).min(1.0)
            } else {
                0.0
            };
            water.reacted_l += (held - s * theta_p) * vol_l;
            voxels.material[wi] = m;
            voxels.saturation[wi] = s as f32;
            events.converted_voxels += 1;
            w
        };
        moisture.code_log.push(child);
        voxels.growth[child as usize] = 1.0;
        voxels.energy[child as usize] = e_child;
        if product == MaterialId::Rust {
            crate::springs::debond_rust(lattice, voxels, solver, child);
        }
        new_products.push(child);
        solver.grown.push(v);
        solver.grown.push(child);
        solver.seeds.push(v);
        solver.seeds.push(child);
    }
    add_products(&mut reactions.products, &new_products);
    // A new voxel in the air is exposed, and may cover a face of its neighbours.
    refresh_exposed(lattice, voxels, &filled);
    solver.sync(voxels);
}
