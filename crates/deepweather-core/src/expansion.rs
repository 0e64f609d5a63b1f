//! Stage 3 — expansion: growth of rust and ice scales the rest lengths of their springs (an eigenstrain, paper Fig. 8).
//!
//! NOT YET IMPLEMENTED (issue #4): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the expansion stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
