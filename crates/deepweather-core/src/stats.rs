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

/// Work done by the stages since the [`crate::Simulation`] was created or resumed, for
/// performance reports (`deepweather bench`). Kept in the simulation, not in the checkpointed
/// state, so the checkpoint format does not change; a resumed run counts from zero.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkCounters {
    /// Steps taken.
    pub steps: u64,
    /// Solver sweeps (stage 4).
    pub sweeps: u64,
    /// Voxel updates of the solver (stage 4): voxels relaxed, summed over sweeps.
    pub voxel_updates: u64,
    /// Spring evaluations of the solver (stage 4): Σ over voxel updates of the springs and
    /// contacts whose force the solver evaluated (at most 18 per voxel update).
    pub spring_updates: u64,
    /// Voxels the solver moved (Σ over steps; breakage checks their springs).
    pub touched_voxels: u64,
    /// New crack points (Σ over steps: what the cracks stage clusters).
    pub crack_points: u64,
    /// Particle-steps processed by the water stage (each particle handled in a step, once).
    pub particles_processed: u64,
    /// Random-walk hops of the particles.
    pub hops: u64,
    /// Free-flight substeps of the particles.
    pub flight_substeps: u64,
    /// Continuum transport: cell updates (cells of the active box × substeps).
    pub continuum_cell_updates: u64,
    /// Continuum transport: substeps.
    pub continuum_substeps: u64,
}

/// What the counters need to know of the state at the start of a step.
#[derive(Clone, Copy, Debug)]
pub struct StepStart {
    water: crate::water::WaterCounters,
    crack_points: usize,
}

impl StepStart {
    /// Takes note of `state` before a step.
    pub fn of(state: &crate::State) -> StepStart {
        StepStart {
            water: state.moisture.counters,
            crack_points: state.cracks.points.len(),
        }
    }
}

impl WorkCounters {
    /// Adds the work of the step just taken: the solver's counts of that step and what grew
    /// since `start` (the water stage's cumulative counters, the crack points).
    pub fn add_step(&mut self, state: &crate::State, start: &StepStart) {
        let s = &state.solver;
        let w = &state.moisture.counters;
        let water_before = &start.water;
        self.steps += 1;
        self.sweeps += s.last_sweeps as u64;
        self.voxel_updates += s.last_updates;
        self.spring_updates += s.last_spring_evals;
        self.touched_voxels += s.touched.len() as u64;
        self.crack_points += state.cracks.points.len().saturating_sub(start.crack_points) as u64;
        self.particles_processed += w.particles_processed - water_before.particles_processed;
        self.hops += w.hops - water_before.hops;
        self.flight_substeps += w.flight_substeps - water_before.flight_substeps;
        self.continuum_cell_updates += w.cell_updates - water_before.cell_updates;
        self.continuum_substeps += w.substeps - water_before.substeps;
    }

    /// (name, value) pairs, in declaration order.
    pub fn fields(&self) -> [(&'static str, u64); 11] {
        [
            ("steps", self.steps),
            ("sweeps", self.sweeps),
            ("voxel_updates", self.voxel_updates),
            ("spring_updates", self.spring_updates),
            ("touched_voxels", self.touched_voxels),
            ("crack_points", self.crack_points),
            ("particles_processed", self.particles_processed),
            ("hops", self.hops),
            ("flight_substeps", self.flight_substeps),
            ("continuum_cell_updates", self.continuum_cell_updates),
            ("continuum_substeps", self.continuum_substeps),
        ]
    }
}
