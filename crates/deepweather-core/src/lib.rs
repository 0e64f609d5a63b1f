//! # deepweather-core
//!
//! Deep weathering of building walls (Verhulst et al., *Deep weathering effects*, Computers &
//! Graphics 2023, and `shared/DESIGN.md`): rain soaks into plaster, brick and concrete; iron
//! rusts and trapped water freezes; the swelling products load a spring lattice that cracks;
//! loose pieces fall off and expose what lies beneath.
//!
//! A run is a [`Scene`] (TOML, see `docs/SCENES.md`) turned by the [`generator`] into a voxel
//! state ([`VoxelSet`] on a [`Lattice`]), then advanced by [`Simulation::step`], the nine
//! stages of paper Fig. 3:
//!
//! 1. [`water`] — rain particles on exposed surfaces, transport, absorption;
//! 2. [`reactions`] — saturated iron → rust, saturated space below 0 °C → ice;
//! 3. [`expansion`] — growth scales rest lengths (eigenstrain);
//! 4. [`springs`] — relaxation of the spring network under growth and gravity;
//! 5. [`breakage`] — overstretched springs break, leaving crack points;
//! 6. [`cracks`] — crack points clustered and merged into cracks;
//! 7. [`connectivity`] — voxels cut off from every fixed voxel become loose;
//! 8. [`growth`] — swelling voxels with room create new voxels;
//! 9. [`falling`] — loose pieces with clear access to the exterior fall.
//!
//! After each stage, [`numerics`] checks what the stage wrote: a non-finite value is caught
//! there, quarantined and reported ([`Simulation::numerical_error`]), and no checkpoint is
//! written of a state that holds one.
//!
//! Units are SI inside (m, s, kg, Pa, °C); rain intensity in mm/h. Patch axes: x across,
//! y up, z depth into the wall with z = 0 at the exterior face.

pub mod bandwidth;
pub mod bits;
pub mod blocks;
pub mod breakage;
pub mod calibrate;
pub mod checkpoint;
pub mod climate;
pub mod components;
pub mod connectivity;
pub mod cracks;
pub mod digest;
pub mod divider;
pub mod error;
pub mod expansion;
pub mod fall_dynamics;
pub mod falling;
pub mod fasthash;
pub mod fields;
pub mod generator;
pub mod growth;
pub mod lattice;
pub mod marching_cubes;
pub mod material;
pub mod mesh;
pub mod numerics;
pub mod particles;
pub mod phases;
pub mod prefetch;
pub mod reactions;
pub mod rigid;
pub mod rng;
pub mod scene;
pub mod sim;
mod simd;
pub mod smoothing;
pub mod springs;
pub mod state;
pub mod stats;
pub mod validate;
pub mod voxel;
pub mod water;

pub use checkpoint::CheckpointError;
pub use error::{OutputError, SceneError};
pub use lattice::Lattice;
pub use material::{MaterialId, MaterialParams, MaterialTable};
pub use numerics::NumericalError;
pub use scene::Scene;
pub use sim::{Simulation, StepContext};
pub use state::State;
pub use voxel::VoxelSet;

/// The presets shipped with deepweather: (name, TOML text).
pub const PRESETS: [(&str, &str); 6] = [
    (
        "standard-wall",
        include_str!("../../../examples/scenes/standard-wall.toml"),
    ),
    (
        "rust-pipe",
        include_str!("../../../examples/scenes/rust-pipe.toml"),
    ),
    (
        "plaster-on-brick",
        include_str!("../../../examples/scenes/plaster-on-brick.toml"),
    ),
    (
        "ice-wall",
        include_str!("../../../examples/scenes/ice-wall.toml"),
    ),
    (
        "small-wall",
        include_str!("../../../examples/scenes/small-wall.toml"),
    ),
    (
        "large-wall",
        include_str!("../../../examples/scenes/large-wall.toml"),
    ),
];

/// The TOML text of preset `name`.
pub fn preset(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}
