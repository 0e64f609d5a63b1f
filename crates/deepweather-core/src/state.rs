//! The mutable state of a run: lattice, voxels, and the ledgers the stages keep.
//! The pipeline (`Simulation::step`) owns only this and scratch buffers.

use serde::{Deserialize, Serialize};

use crate::lattice::{Lattice, EMPTY};
use crate::particles::ParticleSet;
use crate::voxel::VoxelSet;
use crate::water::MoistureState;

/// Water bookkeeping, litres since the start (DESIGN §5):
/// initial + rain in = held + in flight + run-off + drained + evaporated + reacted + fallen,
/// where in flight = particle water + `carry_l`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WaterLedger {
    pub rain_in_l: f64,
    pub runoff_l: f64,
    pub drained_l: f64,
    pub evaporated_l: f64,
    /// Water consumed by reactions (rust) or turned to ice, litres.
    pub reacted_l: f64,
    /// Water held at generation (θ_i), litres.
    pub initial_l: f64,
    /// Water carried away in fallen voxels, litres (the falling stage books it).
    pub fallen_l: f64,
    /// Rounding carry of the water stage, litres: the difference between what was meant to
    /// be stored and what the f32 saturation actually holds, added to the next deposit
    /// (bounded by a few f32 ulps of a voxel's capacity). Counted as in flight.
    pub carry_l: f64,
}

impl WaterLedger {
    /// initial + rain in − (held + in flight + run-off + drained + evaporated + reacted +
    /// fallen), litres; zero to rounding.
    pub fn residual_l(&self, held_l: f64, particles_l: f64) -> f64 {
        (self.initial_l + self.rain_in_l)
            - (held_l
                + particles_l
                + self.carry_l
                + self.runoff_l
                + self.drained_l
                + self.evaporated_l
                + self.reacted_l
                + self.fallen_l)
    }
}

/// Counters of mechanical events since the start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EventCounters {
    /// Voxels at generation.
    pub initial_voxels: u64,
    /// Voxels created by growth.
    pub created_voxels: u64,
    /// Voxels that fell.
    pub fallen_voxels: u64,
    /// Springs broken (each counted once).
    pub springs_broken: u64,
    /// Springs broken in the current step (connectivity runs only when > 0).
    pub broken_this_step: u64,
    /// `space` voxels converted into a product by growth (same id, new material).
    pub converted_voxels: u64,
}

/// Everything that changes during a run.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct State {
    pub lattice: Lattice,
    pub voxels: VoxelSet,
    pub water: WaterLedger,
    pub events: EventCounters,
    /// Mechanics: solver state and per-voxel scratch (`springs`).
    pub solver: crate::springs::SolverState,
    /// Reaction bookkeeping (`reactions`).
    pub reactions: crate::reactions::ReactionState,
    /// Crack points and cracks (`cracks`).
    pub cracks: crate::cracks::CrackSet,
    /// Loose and fallen pieces (`connectivity`, `falling`).
    pub pieces: crate::falling::PieceSet,
    /// Rigid bricks (`rigid`, used by `springs`): derived from the voxels, not checkpointed.
    #[serde(skip)]
    pub rigid: crate::rigid::RigidSet,
    /// Animated falls (`fall_dynamics`): a cache rebuilt from the fall record, not checkpointed.
    #[serde(skip)]
    pub fall_cache: crate::fall_dynamics::FallCache,
    /// Water particles in flight (stage 1).
    pub particles: ParticleSet,
    /// Derived water parameters, rain area and scratch of stage 1.
    pub moisture: MoistureState,
    /// Non-finite values caught after each stage (`numerics`); never checkpointed.
    #[serde(skip)]
    pub numerics: crate::numerics::NumericsState,
}

impl Default for Lattice {
    fn default() -> Self {
        Lattice::new(0, 0, 0, 0, 1.0)
    }
}

impl State {
    /// Checks the invariants a decoded state must satisfy before it is used: arrays of equal
    /// length, the lattice size matching its dimensions, and lattice and voxels pointing at each
    /// other. Returns what is wrong.
    pub fn check_consistent(&self) -> Result<(), String> {
        let v = &self.voxels;
        let n = v.material.len();
        let lens = [
            v.flags.len(),
            v.piece.len(),
            v.cell.len(),
            v.pos.len(),
            v.vel.len(),
            v.saturation.len(),
            v.growth.len(),
            v.energy.len(),
            v.springs.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(format!(
                "voxel arrays of different lengths ({n} materials, {lens:?})"
            ));
        }
        let l = &self.lattice;
        // Every dimension at least one cell: a lattice of no cells could claim any nx·ny
        // (the rain's face columns would then be allocated from it).
        let cells =
            l.nz.checked_add(l.margin)
                .filter(|&k| l.nx > 0 && l.ny > 0 && k > 0)
                .and_then(|k| l.nx.checked_mul(l.ny)?.checked_mul(k));
        if cells != Some(l.occupancy.len()) {
            // nz and margin apart: their sum may overflow.
            return Err(format!(
                "lattice {}×{}×({} + {} margin) does not match its {} cells",
                l.nx,
                l.ny,
                l.nz,
                l.margin,
                l.occupancy.len()
            ));
        }
        if !(l.h.is_finite() && l.h > 0.0) {
            return Err(format!("lattice spacing {} is not positive", l.h));
        }
        if v.material
            .iter()
            .any(|&m| crate::material::MaterialId::from_u8(m).is_none())
        {
            return Err("unknown material code".into());
        }
        for (id, &c) in v.cell.iter().enumerate() {
            if c as usize >= l.occupancy.len() {
                return Err(format!("voxel {id} has home cell {c} outside the lattice"));
            }
        }
        for (c, &id) in l.occupancy.iter().enumerate() {
            if id != EMPTY && (id as usize >= n || v.cell[id as usize] as usize != c) {
                return Err(format!(
                    "cell {c} points at voxel {id}, which is not homed there"
                ));
            }
        }
        Ok(())
    }
}
