//! Stage 8 — growth: a swelling voxel with room instantiates a new voxel of its kind and hands it energy (paper step 8).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the growth stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
