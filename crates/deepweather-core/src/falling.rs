//! Stage 9 — falling: loose pieces with clear access to the exterior fall (paper §3 step 9,
//! DESIGN §8).
//!
//! A loose piece (a component found by [`crate::connectivity`]) falls when, for each of its
//! voxels, every lattice cell between it and the front of the lattice along −z (the outward
//! normal) is `EMPTY`, holds a fallen voxel, or holds a voxel of the piece itself. A piece
//! wrapped around an obstacle (e.g. a shell of cover around a pipe) breaks off at it: the
//! voxels with clear access fall, their springs to the blocked rest break, and the rest stays
//! loose. A piece with no clear voxel stays loose and is checked again every step (what
//! blocks it may fall later). A rigid brick ([`crate::rigid`]) never breaks: it falls whole
//! or stays. A fallen piece's voxels are flagged `FALLEN` (ids are kept; voxels are never
//! removed from the arrays), leave the occupancy lattice, drop their springs (all of which
//! joined voxels of the piece) and take their water (`water.fallen_l`), and the piece is
//! recorded with the step and time it fell.
//! After falls the `EXPOSED` flags of the voxels around the emptied cells are refreshed, so
//! what was beneath meets rain and air.

use crate::generator::refresh_exposed;
use crate::lattice::{EMPTY, NEIGHBOURS};
use crate::sim::StepContext;
use crate::springs::{partner, strides};
use crate::state::State;
use crate::voxel::{FALLEN, LOOSE};

/// A piece that fell.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FallenPiece {
    /// Index of the piece (0, 1, … in order of falling).
    pub id: u32,
    /// Step in which it fell.
    pub step: u64,
    /// Simulated time at which it fell (end of that step), s.
    pub time_s: f64,
    /// Its voxels, ascending.
    pub voxels: Vec<u32>,
    /// Voxels the run had when it fell (with the fall steps, this says what the wall was then:
    /// [`crate::fall_dynamics`]).
    pub wall_voxels: u32,
}

/// Loose pieces waiting to fall, and fallen pieces.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PieceSet {
    /// Loose pieces not (yet) fallen, each ascending.
    pub loose: Vec<Vec<u32>>,
    /// Pieces that fell, in order.
    pub fallen: Vec<FallenPiece>,
}

/// Runs the falling stage for one step.
pub fn run(state: &mut State, ctx: &StepContext) {
    if state.pieces.loose.is_empty() {
        return;
    }
    let State {
        lattice,
        voxels,
        solver,
        pieces,
        events,
        rigid,
        water,
        moisture,
        ..
    } = state;
    let vol_l = lattice.h.powi(3) * 1000.0;
    solver.sync(voxels);
    let stride = strides(lattice);
    let mut emptied: Vec<usize> = Vec::new();
    let loose = std::mem::take(&mut pieces.loose);
    let mut still = Vec::new();
    for piece in loose {
        let epoch = solver.next_epoch();
        for &v in &piece {
            solver.stamp[v as usize] = epoch;
        }
        let is_clear = |v: u32| {
            let (ix, iy, kz) = lattice.coords(voxels.cell[v as usize] as usize);
            (0..kz).all(|z| {
                let w = lattice.occupancy[lattice.index(ix, iy, z)];
                w == EMPTY
                    || voxels.flags[w as usize] & FALLEN != 0
                    || solver.stamp[w as usize] == epoch
            })
        };
        let (mut clear, mut blocked): (Vec<u32>, Vec<u32>) =
            piece.iter().partition(|&&v| is_clear(v));
        // A rigid brick falls whole or not at all: one blocked voxel holds all of it.
        if !rigid.bricks.is_empty() && !blocked.is_empty() {
            let held: std::collections::BTreeSet<usize> = blocked
                .iter()
                .filter_map(|&v| rigid.brick_of(voxels, v as usize))
                .collect();
            if !held.is_empty() {
                let (keep, hold): (Vec<u32>, Vec<u32>) = clear.iter().partition(|&&v| {
                    rigid
                        .brick_of(voxels, v as usize)
                        .is_none_or(|b| !held.contains(&b))
                });
                clear = keep;
                blocked.extend(hold);
                blocked.sort_unstable();
            }
        }
        if clear.is_empty() {
            still.push(piece);
            continue;
        }
        // A piece wrapped around an obstacle breaks off at it: the part with clear access
        // falls, the part behind the obstacle stays loose.
        let piece = if blocked.is_empty() {
            piece
        } else {
            let epoch2 = solver.next_epoch();
            for &v in &clear {
                solver.stamp[v as usize] = epoch2;
            }
            for &v in &blocked {
                for k in 0..NEIGHBOURS {
                    if let Some(w) = partner(lattice, voxels, &stride, v as usize, k) {
                        if solver.stamp[w] == epoch2 {
                            voxels.break_spring(v, w as u32, k);
                            events.springs_broken += 1;
                        }
                    }
                }
            }
            still.push(blocked);
            clear
        };
        for &v in &piece {
            let vi = v as usize;
            // Its water leaves the wall with it (held water counts voxels in the wall only).
            water.fallen_l += voxels.saturation[vi] as f64
                * ctx.materials.by_code(voxels.material[vi]).theta_s
                * vol_l;
            voxels.flags[vi] = (voxels.flags[vi] | FALLEN) & !LOOSE;
            voxels.springs[vi] = 0;
            voxels.vel[vi] = [0.0; 3];
            lattice.occupancy[voxels.cell[vi] as usize] = EMPTY;
            emptied.push(voxels.cell[vi] as usize);
        }
        moisture.code_log.extend_from_slice(&piece);
        events.fallen_voxels += piece.len() as u64;
        let id = pieces.fallen.len() as u32;
        pieces.fallen.push(FallenPiece {
            id,
            step: ctx.step,
            time_s: ctx.time_s + ctx.dt,
            voxels: piece,
            wall_voxels: voxels.len() as u32,
        });
    }
    pieces.loose = still;
    // What was beneath the fallen voxels meets rain and air.
    refresh_exposed(lattice, voxels, &emptied);
}
