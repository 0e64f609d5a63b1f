//! Stage 6 — cracks: cluster and merge crack points into cracks (paper §4.3.4, steps 1–4).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the cracks stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
