//! Per-stage timers and the per-step statistics row (`stats.csv`).

use std::time::Duration;

/// The nine stages of the loop (DESIGN §4), in order. Stats columns `ms_<stage>` use these.
pub const STAGES: [&str; 9] = [
    "water",
    "reactions",
    "expansion",
    "springs",
    "breakage",
    "cracks",
    "connectivity",
    "growth",
    "falling",
];

/// Wall-clock time spent in each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Time of the last step, per stage.
    pub last: [Duration; 9],
    /// Time of all steps so far, per stage.
    pub total: [Duration; 9],
}

impl StageTimes {
    /// Records `d` for stage `i`.
    #[inline]
    pub fn record(&mut self, i: usize, d: Duration) {
        self.last[i] = d;
        self.total[i] += d;
    }
}
