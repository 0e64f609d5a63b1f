//! Stage 3 — expansion: the growth of rust and ice scales the rest lengths of their springs
//! (an eigenstrain), loading the neighbours (paper Fig. 8, DESIGN §4 step 3).
//!
//! A voxel of volumetric growth g has linear size g^⅓ (in voxel edges); the rest length of the
//! spring between voxels a and b in lattice direction k is
//!
//! ```text
//! L_ab = |offset_k|·h·(g_a^⅓ + g_b^⅓)/2
//! ```
//!
//! i.e. each end contributes half its (grown) size, so a spring between two grown voxels is
//! as long as both of them, and a spring from a grown voxel to an ungrown one carries half
//! the growth. The stage keeps g^⅓ per voxel (the rest-length scale) for the voxels whose
//! growth changed, and hands those voxels to the solver as seeds.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the expansion stage for one step.
pub fn run(state: &mut State, _ctx: &StepContext) {
    let State { voxels, solver, .. } = state;
    solver.sync(voxels);
    let mut grown = std::mem::take(&mut solver.grown);
    grown.sort_unstable();
    grown.dedup();
    for &v in &grown {
        let s = voxels.growth[v as usize].max(1.0).cbrt();
        if s != solver.rest_scale[v as usize] {
            solver.rest_scale[v as usize] = s;
            solver.seeds.push(v);
        }
    }
    grown.clear();
    solver.grown = grown;
}
