//! Stage 7 — connectivity: voxels no longer linked through intact springs to a fixed voxel are loose (paper step 7).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the connectivity stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
