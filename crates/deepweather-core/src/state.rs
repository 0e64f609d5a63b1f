//! The mutable state of a run: lattice, voxels, and the ledgers the stages keep.
//! The pipeline (`Simulation::step`) owns only this and scratch buffers.

use crate::lattice::Lattice;
use crate::particles::ParticleSet;
use crate::voxel::VoxelSet;
use crate::water::MoistureState;

/// Water bookkeeping, litres since the start (DESIGN §5):
/// initial + rain in = held + in flight + run-off + drained + evaporated + reacted + fallen,
/// where in flight = particle water + `carry_l`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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
}

/// Everything that changes during a run.
#[derive(Clone, Debug, Default)]
pub struct State {
    pub lattice: Lattice,
    pub voxels: VoxelSet,
    pub water: WaterLedger,
    pub events: EventCounters,
    /// Water particles in flight (stage 1).
    pub particles: ParticleSet,
    /// Derived water parameters, rain area and scratch of stage 1.
    pub moisture: MoistureState,
}

impl Default for Lattice {
    fn default() -> Self {
        Lattice::new(0, 0, 0, 0, 1.0)
    }
}
