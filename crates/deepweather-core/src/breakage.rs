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
use crate::springs::{
    break_springs, length2_between, partner, rest_length_of, strain, strides, Listed, PairEnd,
    PairTable,
};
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
    // What a spring's (k, ε_b) reads of an end: the solver's key of it where this step's
    // springs stage built them (one word), else its four arrays; the same ends.
    let keys = solver.pair_keys(ctx.step, vx.len());
    let end_of = |v: usize| match keys {
        Some(key) => PairEnd::of_key(key[v]),
        None => PairEnd::of(vx, v),
    };
    // Overload ratio strain/ε_b of a spring, and the largest over a voxel's springs.
    let ratio = |v: usize, w: usize, k: usize| -> f32 {
        let (_, eps_b) = pairs.pair_of(end_of(v), end_of(w));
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
    let found: Vec<Vec<Listed>> = solver
        .touched
        .par_chunks(1024)
        .map(|chunk| {
            let mut out = Vec::new();
            for &v in chunk {
                let v = v as usize;
                // What the springs of v read of it, read once.
                let (end_v, pos_v, rs_v) = (end_of(v), vx.pos[v], rs[v]);
                let mut mv = None;
                for k in 0..NEIGHBOURS {
                    let Some(w) = partner(lattice, vx, &stride, v, k) else {
                        continue;
                    };
                    if touch[w] == step_stamp && w < v {
                        continue;
                    }
                    let (_, eps_b) = pairs.pair_of(end_v, end_of(w));
                    let rest = rest_length_of(k, h, rs_v, rs[w]);
                    if certainly_not_overloaded(length2_between(pos_v, vx.pos[w]), rest, eps_b) {
                        continue;
                    }
                    let r = strain(vx, rs, h, v, w, k) / eps_b;
                    if r > 1.0 {
                        let m = *mv.get_or_insert_with(|| max_ratio(v));
                        if r >= m || r >= max_ratio(w) {
                            out.push(Listed {
                                v: v as u32,
                                w: w as u32,
                                k: k as u8,
                            });
                        }
                    }
                }
            }
            out
        })
        .collect();
    let ends = break_springs(voxels, &found, events, solver);
    cracks.add_points(&ends, &voxels.pos);
}

/// Break strains below this use the exact test alone (see [`certainly_not_overloaded`]).
const EPS_FILTERED: f32 = 1e-6;

/// Whether a spring of squared length `len2`, rest length `rest` and break strain `eps_b` is
/// certainly not overloaded: [`strain`]`/eps_b` ≤ 1 as computed. Multiplications only, no
/// square root or division: |d|² ≤ (L·(1 + ε_b/2))². Most springs a step checks pass here, and
/// only the others pay for the exact ratio.
///
/// Why that is certain: with u = 2⁻²⁴, the computed |d| (a correctly rounded, monotonic
/// square root) is then at most L(1 + ε_b/2)(1 + 4u); |d| − L is exact (Sterbenz); the
/// strain is at most (ε_b/2 + 4u)(1 + u) and the ratio at most (1/2 + 4u/ε_b)(1 + u)², below
/// 1 for every ε_b ≥ [`EPS_FILTERED`] (there 4u/ε_b ≤ 0.24). Smaller break strains, NaN
/// lengths and non-finite limits fall through to the exact test.
#[inline]
fn certainly_not_overloaded(len2: f32, rest: f32, eps_b: f32) -> bool {
    let lim = rest * (1.0 + 0.5 * eps_b);
    eps_b >= EPS_FILTERED && lim.is_finite() && len2 <= lim * lim
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

    /// The ratio as [`strain`] computes it, from the same squared length.
    fn exact_ratio(len2: f32, rest: f32, eps_b: f32) -> f32 {
        (len2.sqrt() - rest) / rest / eps_b
    }

    #[test]
    fn the_filter_never_passes_an_overloaded_spring_and_passes_most_others() {
        let mut rng = Rng::new(7, Stream::Generator, 0, 0);
        let mut f = || rng.uniform() as f32;
        let (mut passed, mut below) = (0u32, 0u32);
        for i in 0..200_000 {
            // Break strains 10⁻⁶–10⁻², rest lengths around h = 2 mm (×1, ×√2, grown),
            // strains from −ε_b to 3ε_b, so many lie right at the filter's edge ε_b/2.
            let eps_b = 10f32.powf(-6.0 + 4.0 * f());
            let rest = 0.002 * (1.0 + f()) * if i % 2 == 0 { 1.0 } else { 1.414 };
            let strain = eps_b * (4.0 * f() - 1.0);
            let dir = [f() - 0.5, f() - 0.5, f() - 0.5];
            let n = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
            let len = rest * (1.0 + strain);
            let d = dir.map(|c| c / n * len);
            let len2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let r = exact_ratio(len2, rest, eps_b);
            if certainly_not_overloaded(len2, rest, eps_b) {
                passed += 1;
                assert!(
                    r <= 1.0,
                    "passed a spring of ratio {r} (ε_b {eps_b}, L {rest})"
                );
            }
            below += (r < 0.4) as u32;
        }
        // Everything clearly below the limit passes (ratio < 0.4 of it: strain < 0.4 ε_b).
        assert!(
            passed >= below,
            "passed {passed} of {below} clearly safe springs"
        );
        // Break strains below the filtered range always take the exact test.
        assert!(!certainly_not_overloaded(0.0, 1.0, 1e-7));
        assert!(!certainly_not_overloaded(f32::NAN, 1.0, 1e-3));
    }
}
