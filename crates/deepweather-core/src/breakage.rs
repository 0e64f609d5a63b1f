//! Stage 5 — breakage: every spring stretched beyond its break strain breaks, and a crack
//! point is placed at each of its ends (paper §4.2 and §4.3.4 (i)–(ii), DESIGN §7–§8).
//!
//! Only springs with an end that the solver moved this step can have changed their strain,
//! so only those are checked. A spring is overloaded in tension when (|d| − L)/L > ε_b of its pair
//! (f_t/E within a material, the weaker side's times `interface_strength_ratio` across an
//! interface, × `frost_damage_factor` at frost-damaged voxels). Springs do not break in
//! compression: the compressive strength of these materials is about ten times the tensile
//! one, and the compression a swelling product causes is what pushes material away.
//! An overloaded spring breaks in this step when it is the most overloaded spring at one of
//! its two ends (ratio strain/ε_b); the others wait for the next relaxation. This is the
//! local form of sequential lattice fracture (break the critical spring, re-equilibrate):
//! it localises cracks instead of smearing damage over everything overloaded at once.
//!
//! Crack points sit at the positions the two ends have when the spring breaks, and stay
//! there (paper: "crack points have fixed positions in space"). A voxel carries at most one
//! crack point: later breaks at the same voxel reuse it (points of one voxel would coincide).

use rayon::prelude::*;

use crate::lattice::NEIGHBOURS;
use crate::sim::StepContext;
use crate::springs::{break_springs, partner, strain, strides, PairTable};
use crate::state::State;

/// Runs the breakage stage for one step.
pub fn run(state: &mut State, ctx: &StepContext) {
    // Springs debonded earlier in the step (rust's host bonds) count as broken in it.
    let debonded = std::mem::take(&mut state.solver.debonded);
    state.events.broken_this_step = debonded;
    state.events.springs_broken += debonded;
    state.solver.broken_ends = std::mem::take(&mut state.solver.debonded_ends);
    let State {
        lattice,
        voxels,
        solver,
        cracks,
        events,
        ..
    } = state;
    solver.sync(voxels);
    if solver.pairs.is_none() {
        solver.pairs = Some(PairTable::new(
            ctx.materials,
            &ctx.scene.mechanics,
            lattice.h,
        ));
    }
    let pairs = solver.pairs.as_ref().expect("built above");
    let stride = strides(lattice);
    let h = lattice.h as f32;
    let step_stamp = (ctx.step as u32).wrapping_add(1);
    let touch = &solver.touch;
    let rs = &solver.rest_scale;
    let vx = &*voxels;
    // Overload ratio strain/ε_b of a spring, and the largest over a voxel's springs.
    let ratio = |v: usize, w: usize, k: usize| -> f32 {
        let (_, eps_b) = pairs.pair(vx, v, w);
        strain(vx, rs, h, v, w, k) / eps_b
    };
    let max_ratio = |v: usize| -> f32 {
        let mut m = f32::NEG_INFINITY;
        for k in 0..NEIGHBOURS {
            if let Some(w) = partner(lattice, vx, &stride, v, k) {
                m = m.max(ratio(v, w, k));
            }
        }
        m
    };
    // Each spring once: from its touched end with the lower id (or its only touched end).
    // A spring breaks when it is overloaded and the most overloaded spring at one of its
    // ends (the local-maximum rule of sequential lattice fracture: cracks advance one
    // spring per voxel per step and localise instead of smearing damage).
    // In chunks of voxels, so the results are a few hundred short lists in voxel order.
    let found: Vec<Vec<(u32, u8)>> = solver
        .touched
        .par_chunks(1024)
        .map(|chunk| {
            let mut out = Vec::new();
            for &v in chunk {
                let v = v as usize;
                let mut mv = None;
                for k in 0..NEIGHBOURS {
                    let Some(w) = partner(lattice, vx, &stride, v, k) else {
                        continue;
                    };
                    if touch[w] == step_stamp && w < v {
                        continue;
                    }
                    let r = ratio(v, w, k);
                    if r > 1.0 {
                        let m = *mv.get_or_insert_with(|| max_ratio(v));
                        if r >= m || r >= max_ratio(w) {
                            out.push((v as u32, k as u8));
                        }
                    }
                }
            }
            out
        })
        .collect();
    let ends = break_springs(lattice, voxels, &found, events, solver);
    cracks.add_points(&ends, &voxels.pos);
}
