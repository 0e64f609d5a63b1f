//! Stage 7 — connectivity: voxels no longer linked through intact springs to any fixed voxel
//! become loose (paper §3 step 7 and §4.1, DESIGN §8).
//!
//! The stage runs only when springs broke in this step, and only as far as it must: from each
//! end of a broken spring it runs a best-first search over intact springs, ordered by the
//! lattice distance to the nearest fixed face of the scene, that stops as soon as it reaches a
//! fixed voxel or a voxel already found anchored in this step, or finds one linked to a voxel
//! it visits (it would reach it; only whether it does decides the result). Anchored searches
//! mark all they visited as anchored (connectivity is transitive), so later searches stop
//! early. A search that runs out of voxels has found a whole component with no fixed voxel:
//! its voxels are flagged `LOOSE` and recorded as a loose piece for [`crate::falling`]. Loose
//! voxels stay where they are (the solver does not move them) until they fall; new voxels do
//! not link to them.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::bits::BitSet;
use crate::lattice::{Lattice, NEIGHBOURS};
use crate::scene::Face;
use crate::sim::StepContext;
use crate::springs::{partner, strides};
use crate::state::State;
use crate::voxel::{FALLEN, FIXED, LOOSE};

/// Lattice distance (cells) from `cell` to the nearest of `faces`.
fn face_distance(lattice: &Lattice, faces: &[Face], cell: usize) -> u32 {
    let (ix, iy, kz) = lattice.coords(cell);
    let iz = kz.saturating_sub(lattice.margin);
    faces
        .iter()
        .map(|f| match f {
            Face::Front => iz,
            Face::Back => lattice.nz.saturating_sub(1 + iz),
            Face::Left => ix,
            Face::Right => lattice.nx.saturating_sub(1 + ix),
            Face::Bottom => iy,
            Face::Top => lattice.ny.saturating_sub(1 + iy),
        } as u32)
        .min()
        .unwrap_or(0)
}

/// Fewest voxels per listed end for which [`ascending_distinct`] sorts the list; with more
/// ends it reads them off a bitmap over the voxels (a pass over 1 bit per voxel instead of a
/// sort).
const ENDS_SORTED: usize = 1024;

/// Sorts the voxel ids `ends` (each below `voxels`) and removes repeats.
fn ascending_distinct(ends: &mut Vec<u32>, voxels: usize) {
    if ends.len() * ENDS_SORTED < voxels {
        ends.sort_unstable();
        ends.dedup();
        return;
    }
    let mut listed = BitSet::new(voxels);
    for &v in ends.iter() {
        listed.insert(v as usize);
    }
    ends.clear();
    ends.extend(listed.iter().map(|v| v as u32));
}

/// Runs the connectivity stage for one step.
pub fn run(state: &mut State, ctx: &StepContext) {
    if state.events.broken_this_step == 0 {
        return;
    }
    let State {
        lattice,
        voxels,
        solver,
        pieces,
        ..
    } = state;
    solver.sync(voxels);
    let stride = strides(lattice);
    let faces = &ctx.scene.boundary.fixed;
    let anchored_stamp = (ctx.step as u32).wrapping_add(1);
    let mut ends = std::mem::take(&mut solver.broken_ends);
    ascending_distinct(&mut ends, voxels.len());
    let mut heap: BinaryHeap<(Reverse<u32>, Reverse<u32>)> = BinaryHeap::new();
    let mut visited: Vec<u32> = Vec::new();
    for &start in &ends {
        let s = start as usize;
        if voxels.flags[s] & (LOOSE | FALLEN) != 0 || solver.anchor[s] == anchored_stamp {
            continue;
        }
        let epoch = solver.next_epoch();
        heap.clear();
        visited.clear();
        solver.stamp[s] = epoch;
        heap.push((
            Reverse(face_distance(lattice, faces, voxels.cell[s] as usize)),
            Reverse(start),
        ));
        let anchored_at =
            |w: usize| voxels.flags[w] & FIXED != 0 || solver.anchor[w] == anchored_stamp;
        let mut anchored = false;
        'search: while let Some((_, Reverse(v))) = heap.pop() {
            let vi = v as usize;
            visited.push(v);
            if anchored_at(vi) {
                anchored = true;
                break;
            }
            for k in 0..NEIGHBOURS {
                if let Some(w) = partner(lattice, voxels, &stride, vi, k) {
                    if voxels.flags[w] & (LOOSE | FALLEN) != 0 {
                        continue;
                    }
                    // A neighbour that is fixed or anchored anchors the search at once: the
                    // search would reach it, and only whether it does decides the result.
                    if anchored_at(w) {
                        anchored = true;
                        break 'search;
                    }
                    if solver.stamp[w] != epoch {
                        solver.stamp[w] = epoch;
                        heap.push((
                            Reverse(face_distance(lattice, faces, voxels.cell[w] as usize)),
                            Reverse(w as u32),
                        ));
                    }
                }
            }
        }
        if anchored {
            for &v in &visited {
                solver.anchor[v as usize] = anchored_stamp;
            }
            // What is still queued is linked to the visited voxels, so anchored too.
            for (_, Reverse(v)) in heap.drain() {
                solver.anchor[v as usize] = anchored_stamp;
            }
        } else {
            let mut piece = visited.clone();
            piece.sort_unstable();
            for &v in &piece {
                voxels.flags[v as usize] |= LOOSE;
            }
            pieces.loose.push(piece);
        }
    }
    ends.clear();
    solver.broken_ends = ends;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both ways (the sort for a few ends, the bitmap for many) give the ids ascending, each
    /// once, for lists with repeats, the first and the last voxel, and an empty one.
    #[test]
    fn ends_come_out_ascending_and_distinct() {
        let mut s = 12345u64;
        let mut next = |n: u32| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) % n as u64) as u32
        };
        for (voxels, len) in [(100_000, 10), (100_000, 5_000), (70, 200), (64, 64), (1, 3)] {
            let mut ends: Vec<u32> = (0..len).map(|_| next(voxels)).collect();
            ends.push(0);
            ends.push(voxels - 1);
            let mut want = ends.clone();
            want.sort();
            want.dedup();
            ascending_distinct(&mut ends, voxels as usize);
            assert_eq!(ends, want, "{len} ends over {voxels} voxels");
        }
        let mut none = Vec::new();
        ascending_distinct(&mut none, 10);
        assert!(none.is_empty());
    }
}
