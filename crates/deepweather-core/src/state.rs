//! The mutable state of a run: lattice, voxels, and the ledgers the stages keep.
//! The pipeline (`Simulation::step`) owns only this and scratch buffers.

use crate::lattice::Lattice;
use crate::voxel::VoxelSet;

/// Water bookkeeping, litres since the start (DESIGN §5):
/// rain in = held + in flight + run-off + drained + evaporated.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WaterLedger {
    pub rain_in_l: f64,
    pub runoff_l: f64,
    pub drained_l: f64,
    pub evaporated_l: f64,
    /// Water consumed by reactions (rust) or turned to ice, litres.
    pub reacted_l: f64,
}

/// Counters of mechanical events since the start.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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
#[derive(Clone, Debug, Default)]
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
}

impl Default for Lattice {
    fn default() -> Self {
        Lattice::new(0, 0, 0, 0, 1.0)
    }
}
