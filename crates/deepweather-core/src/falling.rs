//! Stage 9 — falling: loose pieces with clear access to the exterior fall (paper step 9).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the falling stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
