//! Stage 5 — breakage: springs stretched beyond their break strain break; a crack point at each end (paper §4.3.4).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the breakage stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
