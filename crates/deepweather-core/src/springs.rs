//! Stage 4 — springs: relax the spring network towards equilibrium under growth and gravity (paper §4.2, Eq. 1–3).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the springs stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
