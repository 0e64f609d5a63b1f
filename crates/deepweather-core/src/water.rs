//! Stage 1 — water: rain particles spawned on exposed surfaces in the rain area, moved
//! through empty and porous cells, absorbed by Russian roulette (paper §4.3.1, Eq. 5–6).
//!
//! NOT YET IMPLEMENTED (issue #3): this stage does nothing yet.

use crate::sim::StepContext;
use crate::state::State;

/// Runs the water stage for one step.
pub fn run(_state: &mut State, _ctx: &StepContext) {}
