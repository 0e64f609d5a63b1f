//! Stage 2 — reactions: saturated iron → rust, saturated space below 0 °C → ice (paper §4.3.2).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the reactions stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
