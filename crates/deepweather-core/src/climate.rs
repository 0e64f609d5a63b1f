//! The climate: phases of rain, wind and temperature played in order and repeated.

use crate::scene::{ClimateParams, PhaseParams};

/// The phase in force at simulated time `time_s` (phases repeat after the last one), and
/// its index.
pub fn phase_at(climate: &ClimateParams, time_s: f64) -> (usize, &PhaseParams) {
    let period: f64 = climate.phases.iter().map(|p| p.duration_h * 3600.0).sum();
    let mut t = if period > 0.0 {
        time_s.rem_euclid(period)
    } else {
        0.0
    };
    for (i, p) in climate.phases.iter().enumerate() {
        let d = p.duration_h * 3600.0;
        if t < d {
            return (i, p);
        }
        t -= d;
    }
    let last = climate.phases.len() - 1;
    (last, &climate.phases[last])
}
