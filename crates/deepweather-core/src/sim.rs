//! The simulation: a scene, its state, and the nine-stage loop of paper Fig. 3.

use std::time::Instant;

use crate::climate::phase_at;
use crate::error::SceneError;
use crate::generator::{generate, Layout};
use crate::material::{MaterialId, MaterialTable, MATERIAL_COUNT};
use crate::scene::{PhaseParams, Scene};
use crate::state::{EventCounters, State, WaterLedger};
use crate::stats::{StageTimes, StepStart, WorkCounters, STAGES};
use crate::voxel::{EXPOSED, FALLEN, LOOSE};
use crate::{
    breakage, connectivity, cracks, digest, expansion, falling, growth, numerics, reactions,
    springs, water,
};

/// What a stage may read: the scene, the materials, and where in time the step is.
pub struct StepContext<'a> {
    pub scene: &'a Scene,
    pub materials: &'a MaterialTable,
    /// Index of the step being taken (0 for the first).
    pub step: u64,
    /// Simulated time at the start of the step, s.
    pub time_s: f64,
    /// Step length, s.
    pub dt: f64,
    /// The climate phase in force.
    pub phase: &'a PhaseParams,
    /// Index of that phase.
    pub phase_index: usize,
    /// The run's seed.
    pub seed: u64,
}

/// Mechanics totals over the wall (see [`Simulation::mechanics_summary`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MechanicsSummary {
    /// Volume occupied by rust voxels in the wall, Σ g·h³, litres.
    pub rust_volume_l: f64,
    /// Volume occupied by ice voxels in the wall, Σ g·h³, litres.
    pub ice_volume_l: f64,
    /// Loose voxels not yet fallen.
    pub loose_voxels: u64,
    /// Rust voxels with a face open to the air.
    pub rust_exposed_voxels: u64,
    /// Largest distance of a voxel in the wall from its home cell centre, m.
    pub max_displacement_m: f64,
}

impl MechanicsSummary {
    fn add(&self, o: &MechanicsSummary) -> MechanicsSummary {
        MechanicsSummary {
            rust_volume_l: self.rust_volume_l + o.rust_volume_l,
            ice_volume_l: self.ice_volume_l + o.ice_volume_l,
            loose_voxels: self.loose_voxels + o.loose_voxels,
            rust_exposed_voxels: self.rust_exposed_voxels + o.rust_exposed_voxels,
            max_displacement_m: self.max_displacement_m.max(o.max_displacement_m),
        }
    }
}

/// Whole-wall totals of [`Simulation::census`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Census {
    counts: [u64; MATERIAL_COUNT],
    held_l: f64,
    intact_springs: u64,
    mech: MechanicsSummary,
}

/// A run: scene, state and timers.
pub struct Simulation {
    pub scene: Scene,
    pub materials: MaterialTable,
    pub state: State,
    pub layout: Layout,
    /// Steps taken.
    pub step_index: u64,
    /// Simulated time, s.
    pub time_s: f64,
    /// Per-stage wall-clock times.
    pub times: StageTimes,
    /// Seconds spent generating the wall.
    pub generate_s: f64,
    /// Work done by the stages (not checkpointed; see [`WorkCounters`]).
    pub counters: WorkCounters,
    pool: rayon::ThreadPool,
}

/// A stage of the loop: `run(&mut State, &StepContext)`.
pub type StageFn = fn(&mut State, &StepContext);

/// The nine stage functions in loop order, as [`Simulation::step`] calls them (benchmarks,
/// [`Simulation::run_stage`]).
pub const STAGE_FNS: [StageFn; 9] = [
    water::run,
    reactions::run,
    expansion::run,
    springs::run,
    breakage::run,
    cracks::run,
    connectivity::run,
    growth::run,
    falling::run,
];

/// Bytes of memory available to this process, where the OS tells (Linux `MemAvailable`).
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

impl Simulation {
    /// Generates the wall of `scene` with `threads` workers (0 = the scene's setting, whose
    /// 0 means all cores). Refuses, before allocating, a scene whose memory estimate exceeds
    /// the available memory.
    pub fn new(scene: Scene, threads: usize) -> Result<Simulation, SceneError> {
        let need = scene.memory_estimate_bytes();
        if let Some(avail) = available_memory_bytes() {
            if need > avail {
                let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
                let fix = match scene.smallest_h_within(avail) {
                    Some(h) => format!(
                        "use patch.h ≥ {} m or a smaller patch.size",
                        crate::scene::num(h)
                    ),
                    None => "use a smaller patch.size".to_string(),
                };
                return Err(SceneError::new(
                    "patch",
                    format!(
                        "the simulation needs about {:.1} GiB but only {:.1} GiB of memory is available; {fix}",
                        gib(need),
                        gib(avail),
                    ),
                ));
            }
        }
        let threads = if threads > 0 {
            threads
        } else {
            scene.simulation.threads as usize
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| SceneError::new("simulation.threads", e.to_string()))?;
        let materials = scene.material_table();
        let t0 = Instant::now();
        let (lattice, voxels, layout) = pool.install(|| generate(&scene, &materials));
        let generate_s = t0.elapsed().as_secs_f64();
        let events = EventCounters {
            initial_voxels: voxels.len() as u64,
            ..Default::default()
        };
        let moisture = water::setup(&scene, &materials, &lattice)?;
        let water = WaterLedger {
            initial_l: water::held_l(&voxels, &materials, scene.patch.h),
            ..Default::default()
        };
        Ok(Simulation {
            scene,
            materials,
            state: State {
                lattice,
                voxels,
                events,
                water,
                moisture,
                ..Default::default()
            },
            layout,
            step_index: 0,
            time_s: 0.0,
            times: StageTimes::default(),
            generate_s,
            counters: WorkCounters::default(),
            pool,
        })
    }

    /// Continues a run from checkpoint bytes written by [`Simulation::checkpoint_bytes`] for
    /// the same scene (`path` names the file in messages).
    pub fn from_checkpoint(
        scene: Scene,
        bytes: &[u8],
        path: &str,
        threads: usize,
    ) -> Result<Simulation, crate::checkpoint::CheckpointError> {
        let snap = crate::checkpoint::decode(&scene, bytes, path)?;
        Self::from_snapshot(scene, snap, path, threads)
    }

    /// Continues a run from the checkpoint file at `path` for the same scene, decoding it as
    /// it is read ([`crate::checkpoint::read_file`]: the state's memory, not the file's too).
    pub fn from_checkpoint_file(
        scene: Scene,
        path: &std::path::Path,
        threads: usize,
    ) -> Result<Simulation, crate::checkpoint::CheckpointError> {
        let snap = crate::checkpoint::read_file(&scene, path)?;
        Self::from_snapshot(scene, snap, &path.display().to_string(), threads)
    }

    fn from_snapshot(
        scene: Scene,
        snap: crate::checkpoint::Snapshot,
        path: &str,
        threads: usize,
    ) -> Result<Simulation, crate::checkpoint::CheckpointError> {
        let threads = if threads > 0 {
            threads
        } else {
            scene.simulation.threads as usize
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| crate::checkpoint::CheckpointError::Decode {
                path: path.to_string(),
                message: e.to_string(),
            })?;
        let materials = scene.material_table();
        let mut state = snap.state;
        state.moisture = water::restore(&scene, &materials, &state.lattice, &state.moisture)
            .map_err(|e| crate::checkpoint::CheckpointError::Decode {
                path: path.to_string(),
                message: e.to_string(),
            })?;
        Ok(Simulation {
            materials,
            scene,
            state,
            layout: snap.layout,
            step_index: snap.step_index,
            time_s: snap.time_s,
            times: StageTimes::default(),
            generate_s: 0.0,
            counters: WorkCounters::default(),
            pool,
        })
    }

    /// The whole state as checkpoint bytes (see [`crate::checkpoint`]).
    pub fn checkpoint_bytes(&self) -> Vec<u8> {
        crate::checkpoint::encode(&self.scene, &self.snapshot())
    }

    /// What a checkpoint of this simulation holds.
    fn snapshot(&self) -> crate::checkpoint::SnapshotRef<'_> {
        crate::checkpoint::SnapshotRef {
            step_index: self.step_index,
            time_s: self.time_s,
            state: &self.state,
            layout: &self.layout,
        }
    }

    /// Writes a checkpoint to `path` atomically. Refuses (and leaves the file on disk as it
    /// is) once a non-finite value has been caught, or when the state holds one anywhere (a
    /// full pass), so that a checkpoint is always a good state to resume from.
    pub fn save_checkpoint(
        &self,
        path: &std::path::Path,
    ) -> Result<(), crate::checkpoint::CheckpointError> {
        let refuse = |message: String| crate::checkpoint::CheckpointError::Unsound {
            path: path.display().to_string(),
            message,
        };
        if let Some(e) = self.numerical_error() {
            return Err(refuse(e.message()));
        }
        if let Some(f) = self
            .pool
            .install(|| numerics::first_nonfinite_in_state(&self.state))
        {
            let at = f.voxel.map_or(String::new(), |v| format!(" at voxel {v}"));
            return Err(refuse(format!(
                "non-finite {}{at} in the state of step {}",
                f.quantity.name(),
                self.step_index
            )));
        }
        crate::checkpoint::write(path, &self.scene, &self.snapshot())
    }

    /// The first non-finite value caught (stage, step, voxel, material, parameters to look
    /// at), if any. The state has been quarantined (see [`crate::numerics`]) but no longer
    /// follows the model: a run should stop and keep its last checkpoint.
    pub fn numerical_error(&self) -> Option<&crate::NumericalError> {
        self.state.numerics.error.as_ref()
    }

    /// Seconds spent in the numerical checks after the stages, all steps.
    pub fn check_seconds(&self) -> f64 {
        self.state.numerics.check_time.as_secs_f64()
    }

    /// Test hook (issue #9): after stage `stage` of the first step ≥ `step` (0-based) in
    /// which that stage writes something, one value it wrote becomes NaN, as if the stage had
    /// produced it (see [`numerics::Fault`]). Within the validated parameter ranges no stage
    /// is known to produce one; this lets tests follow the real path of one.
    pub fn inject_nonfinite(&mut self, stage: &str, step: u64) -> Result<(), String> {
        if !numerics::FAULT_STAGES.contains(&stage) {
            return Err(format!(
                "cannot inject a non-finite value after stage `{stage}`; one of: {}",
                numerics::FAULT_STAGES.join(", ")
            ));
        }
        let stage = STAGES.iter().position(|&s| s == stage).expect("a stage");
        self.state.numerics.fault = Some(numerics::Fault { stage, step });
        Ok(())
    }

    /// Number of worker threads.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// One step of the loop (paper Fig. 3, DESIGN §4):
    ///
    /// 1. `water` — spawn rain on exposed surfaces, move particles, deposit water;
    /// 2. `reactions` — saturated iron → rust, saturated space below 0 °C → ice;
    /// 3. `expansion` — growth scales rest lengths (eigenstrain);
    /// 4. `springs` — relax the spring network under growth and gravity;
    /// 5. `breakage` — overstretched springs break, leaving crack points;
    /// 6. `cracks` — cluster and merge crack points into cracks;
    /// 7. `connectivity` — voxels cut off from every fixed voxel become loose;
    /// 8. `growth` — swelling voxels with room instantiate new voxels;
    /// 9. `falling` — loose pieces with clear access to the exterior fall.
    ///
    /// After each stage, [`numerics::check_stage`] checks what it wrote; a non-finite value
    /// is quarantined and the first one kept as [`Simulation::numerical_error`].
    pub fn step(&mut self) {
        let dt = self.scene.simulation.dt;
        let (phase_index, phase) = phase_at(&self.scene.climate, self.time_s);
        let ctx = StepContext {
            scene: &self.scene,
            materials: &self.materials,
            step: self.step_index,
            time_s: self.time_s,
            dt,
            phase,
            phase_index,
            seed: self.scene.simulation.seed,
        };
        let start = StepStart::of(&self.state);
        let state = &mut self.state;
        let times = &mut self.times;
        self.pool.install(|| {
            for (i, stage) in STAGE_FNS.iter().enumerate() {
                let mark = numerics::Mark::of(state);
                let t0 = Instant::now();
                stage(state, &ctx);
                times.record(i, t0.elapsed());
                numerics::check_stage(i, state, &mark, &ctx);
            }
        });
        self.counters.add_step(&self.state, &start);
        self.step_index += 1;
        self.time_s += dt;
    }

    /// Runs stage `stage` (0–8, [`STAGES`] order) alone, at the current step and time,
    /// in the simulation's thread pool; returns its wall-clock time. Time does not advance and
    /// the timers and counters are left alone: for benchmarks and experiments (e.g. one water
    /// transport step on a prepared field), not for runs.
    pub fn run_stage(&mut self, stage: usize) -> std::time::Duration {
        let (phase_index, phase) = phase_at(&self.scene.climate, self.time_s);
        let ctx = StepContext {
            scene: &self.scene,
            materials: &self.materials,
            step: self.step_index,
            time_s: self.time_s,
            dt: self.scene.simulation.dt,
            phase,
            phase_index,
            seed: self.scene.simulation.seed,
        };
        let state = &mut self.state;
        let f = STAGE_FNS[stage];
        self.pool.install(|| {
            let t0 = Instant::now();
            f(state, &ctx);
            t0.elapsed()
        })
    }

    /// Voxels of each material still in the wall.
    pub fn voxel_counts(&self) -> [u64; MATERIAL_COUNT] {
        self.census().counts
    }

    /// Water held in the wall, litres.
    pub fn water_held_l(&self) -> f64 {
        self.pool
            .install(|| water::held_l(&self.state.voxels, &self.materials, self.scene.patch.h))
    }

    /// Prescribes the saturation of every voxel (tests, benchmarks, experiments). The water
    /// added or removed is booked as initial water, so the ledger stays balanced. Values are
    /// clamped to [0, 1]; non-finite values count as 0.
    pub fn set_saturation(&mut self, s: &[f32]) -> Result<(), String> {
        let n = self.state.voxels.len();
        if s.len() != n {
            return Err(format!(
                "saturation has {} values, the simulation has {n} voxels",
                s.len()
            ));
        }
        let before = self.water_held_l();
        for (dst, &x) in self.state.voxels.saturation.iter_mut().zip(s) {
            *dst = if x.is_finite() {
                x.clamp(0.0, 1.0)
            } else {
                0.0
            };
        }
        self.state.water.initial_l += self.water_held_l() - before;
        Ok(())
    }

    /// Saturates every voxel of the given materials, the rest unchanged, as
    /// [`Simulation::set_saturation`] (the `deepweather bench` scenario holds the iron, rust
    /// and pipe cavities wet this way before each step).
    pub fn saturate(&mut self, materials: &[MaterialId]) {
        let v = &self.state.voxels;
        let s: Vec<f32> = (0..v.len())
            .map(|i| {
                if materials.iter().any(|&m| m as u8 == v.material[i]) {
                    1.0
                } else {
                    v.saturation[i]
                }
            })
            .collect();
        self.set_saturation(&s).expect("one value per voxel");
    }

    /// Water in flight, litres: particle water plus the rounding carry of the water stage.
    pub fn in_flight_l(&self) -> f64 {
        self.state.particles.water_l() + self.state.water.carry_l
    }

    /// Water balance residual, litres: initial + rain in − (held + in flight + run-off +
    /// drained + evaporated + reacted + fallen). Zero to rounding (DESIGN §11).
    pub fn water_residual_l(&self) -> f64 {
        self.state
            .water
            .residual_l(self.water_held_l(), self.state.particles.water_l())
    }

    /// The current stats row: ordered (column, value) pairs. Columns are never renamed;
    /// later stages add columns.
    pub fn stats(&self) -> Vec<(String, f64)> {
        let mut row: Vec<(String, f64)> = vec![
            ("step".into(), self.step_index as f64),
            ("time_s".into(), self.time_s),
        ];
        let census = self.census();
        for m in MaterialId::ALL {
            row.push((
                format!("voxels_{}", m.name()),
                census.counts[m.index()] as f64,
            ));
        }
        let e = &self.state.events;
        let w = &self.state.water;
        row.push(("water_held_l".into(), census.held_l));
        row.push(("rain_in_l".into(), w.rain_in_l));
        row.push(("runoff_l".into(), w.runoff_l));
        row.push(("drained_l".into(), w.drained_l));
        row.push(("evaporated_l".into(), w.evaporated_l));
        row.push(("in_flight_l".into(), self.in_flight_l()));
        row.push(("reacted_l".into(), w.reacted_l));
        row.push(("fallen_water_l".into(), w.fallen_l));
        row.push(("initial_water_l".into(), w.initial_l));
        row.push((
            "water_residual_l".into(),
            w.residual_l(census.held_l, self.state.particles.water_l()),
        ));
        row.push((
            "particles_in_flight".into(),
            self.state.particles.len() as f64,
        ));
        row.push(("springs_intact".into(), census.intact_springs as f64));
        row.push(("springs_broken".into(), e.springs_broken as f64));
        row.push(("cracks".into(), self.state.cracks.count as f64));
        row.push(("fallen_voxels".into(), e.fallen_voxels as f64));
        row.push(("created_voxels".into(), e.created_voxels as f64));
        let m = census.mech;
        row.push(("rust_volume_l".into(), m.rust_volume_l));
        row.push(("ice_volume_l".into(), m.ice_volume_l));
        row.push((
            "freeze_thaw_cycles".into(),
            self.state.reactions.freeze_thaw_cycles as f64,
        ));
        row.push(("loose_voxels".into(), m.loose_voxels as f64));
        row.push((
            "kinetic_energy_j".into(),
            self.pool
                .install(|| crate::springs::kinetic_energy_j(&self.state, &self.materials)),
        ));
        row.push(("max_displacement_m".into(), m.max_displacement_m));
        row.push(("crack_points".into(), self.state.cracks.points.len() as f64));
        row.push((
            "fallen_pieces".into(),
            self.state.pieces.fallen.len() as f64,
        ));
        row.push(("rust_exposed_voxels".into(), m.rust_exposed_voxels as f64));
        row.push((
            "nonfinite_values".into(),
            self.state.solver.nonfinite_count as f64,
        ));
        for (i, s) in STAGES.iter().enumerate() {
            row.push((format!("ms_{s}"), self.times.last[i].as_secs_f64() * 1000.0));
        }
        // The rigid-brick updates, part of ms_springs (crate::rigid).
        row.push(("ms_rigid".into(), self.state.rigid.last_s * 1000.0));
        row
    }

    /// A digest of the whole state: equal digests mean bit-identical states.
    pub fn digest(&self) -> u64 {
        let v = &self.state.voxels;
        let flat = |a: &[[f32; 3]]| -> Vec<f32> { a.iter().flatten().copied().collect() };
        let parts = [
            digest::bytes(1, &v.material),
            digest::bytes(2, &v.flags),
            digest::words(3, &v.piece),
            digest::words(4, &v.cell),
            digest::floats(5, &flat(&v.pos)),
            digest::floats(6, &flat(&v.vel)),
            digest::floats(7, &v.saturation),
            digest::floats(8, &v.growth),
            digest::floats(9, &v.energy),
            digest::words(10, &v.springs),
            digest::words(11, &self.state.lattice.occupancy),
            digest_particles(&self.state),
            self.step_index,
            self.time_s.to_bits(),
        ];
        parts
            .iter()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, &p| crate::rng::mix64(h ^ p))
    }

    /// Mechanics totals over the voxels in the wall (one parallel pass).
    pub fn mechanics_summary(&self) -> MechanicsSummary {
        self.census().mech
    }

    /// The whole-wall totals of the stats row, in one parallel pass over the voxels in fixed
    /// chunks ([`water::SUM_CHUNK`]) summed in order, so they do not depend on the thread
    /// count: voxels per material, water held (as [`water::held_l`]), intact springs and the
    /// mechanics totals.
    fn census(&self) -> Census {
        use rayon::prelude::*;
        let chunk = water::SUM_CHUNK;
        let n = self.state.voxels.len();
        let cx = self.centre_xs();
        #[cfg(target_arch = "x86_64")]
        let avx2 =
            self.state.solver.isa() >= springs::Isa::Avx2 && is_x86_feature_detected!("popcnt");
        let parts: Vec<Census> = self.pool.install(|| {
            (0..n.div_ceil(chunk))
                .into_par_iter()
                .map(|c| {
                    let r = c * chunk..((c + 1) * chunk).min(n);
                    #[cfg(target_arch = "x86_64")]
                    if avx2 {
                        // SAFETY: the CPU has the features (`Isa::detect`, and POPCNT above).
                        return unsafe { self.census_avx2(&cx, r) };
                    }
                    self.census_of(&cx, r)
                })
                .collect()
        });
        let mut total = parts.iter().fold(Census::default(), |mut a, b| {
            for (x, y) in a.counts.iter_mut().zip(b.counts) {
                *x += y;
            }
            a.held_l += b.held_l;
            a.intact_springs += b.intact_springs;
            a.mech = a.mech.add(&b.mech);
            a
        });
        // Each intact spring is a bit at both of its ends.
        total.intact_springs /= 2;
        total.mech.max_displacement_m = total.mech.max_displacement_m.sqrt();
        total
    }

    /// The x of the home cell centres, by ix, as [`Lattice::centre`](crate::lattice::Lattice::centre)
    /// works them out.
    fn centre_xs(&self) -> Vec<f64> {
        let l = &self.state.lattice;
        (0..l.nx).map(|ix| l.centre((ix, 0, 0))[0]).collect()
    }

    /// The census of the voxels `r`; `max_displacement_m` is the largest squared displacement.
    ///
    /// The voxels are taken in segments of one material whose home cells follow one another
    /// along a row (most of a wall's voxels: the generator makes them in lattice order), so
    /// that within a segment the material's tests are made once and the home cell centres
    /// follow from the first: each segment's totals are loops the compiler vectorises, in
    /// lanes summed in a fixed order.
    ///
    /// `cx`: the x of the home cell centres by ix.
    #[inline(always)]
    fn census_of(&self, cx: &[f64], r: std::ops::Range<usize>) -> Census {
        let v = &self.state.voxels;
        let l = &self.state.lattice;
        let vol_l = l.h.powi(3) * 1000.0;
        let div = l.coord_div();
        // Intact springs in a loop of their own, which the compiler vectorises.
        let mut out = Census {
            held_l: water::held_in(v, &self.materials, self.scene.patch.h, r.clone()),
            intact_springs: v.springs[r.clone()]
                .iter()
                .map(|s| s.count_ones() as u64)
                .sum(),
            ..Census::default()
        };
        let (mut rust_g, mut ice_g) = (0.0f64, 0.0f64);
        let mut d2max = [0.0f64; LANES];
        let mut i = r.start;
        while i < r.end {
            let (mat, cell) = (v.material[i], v.cell[i]);
            let (ix, iy, kz) = l.coords_by(div, cell as usize);
            let most = (l.nx - ix).min(r.end - i);
            let mut n = 1;
            while n < most && v.material[i + n] == mat && v.cell[i + n] == cell + n as u32 {
                n += 1;
            }
            let seg = i..i + n;
            i += n;
            let flags = &v.flags[seg.clone()];
            out.counts[mat as usize] += count_where(flags, |f| f & FALLEN == 0);
            out.mech.loose_voxels += count_where(flags, |f| f & (FALLEN | LOOSE) == LOOSE);
            if mat == MaterialId::Rust as u8 {
                out.mech.rust_exposed_voxels +=
                    count_where(flags, |f| f & (FALLEN | EXPOSED) == EXPOSED);
                rust_g += water::sum_in_wall(flags, &v.growth[seg.clone()]);
            } else if mat == MaterialId::Ice as u8 {
                ice_g += water::sum_in_wall(flags, &v.growth[seg.clone()]);
            }
            let c = l.centre((ix, iy, kz));
            max_d2_along_row(
                &cx[ix..ix + n],
                [c[1], c[2]],
                flags,
                &v.pos[seg],
                &mut d2max,
            );
        }
        out.mech.rust_volume_l = rust_g * vol_l;
        out.mech.ice_volume_l = ice_g * vol_l;
        // A comparison, not `f64::max`: the same (a NaN is skipped either way).
        out.mech.max_displacement_m = d2max
            .iter()
            .fold(0.0, |a: f64, &b| if b > a { b } else { a });
        out
    }

    /// [`Simulation::census_of`] compiled with AVX2 and POPCNT: the same operations in wider
    /// vectors, so the same values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,popcnt")]
    unsafe fn census_avx2(&self, cx: &[f64], r: std::ops::Range<usize>) -> Census {
        self.census_of(cx, r)
    }

    /// The springs as (a, b, intact): voxel ids at each end (each spring once, from the end in
    /// an even lattice direction) for every lattice spring between voxels in the wall.
    pub fn springs(&self) -> (Vec<u32>, Vec<u32>, Vec<bool>) {
        let (l, v) = (&self.state.lattice, &self.state.voxels);
        let (mut a, mut b, mut intact) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..v.len() {
            if !v.in_wall(i) {
                continue;
            }
            for k in (0..crate::lattice::NEIGHBOURS).step_by(2) {
                if let Some(w) = l.neighbour_voxel(v.cell[i] as usize, k) {
                    a.push(i as u32);
                    b.push(w);
                    intact.push(
                        v.springs[i] & (1 << k) != 0 && v.springs[w as usize] & (1 << (k ^ 1)) != 0,
                    );
                }
            }
        }
        (a, b, intact)
    }

    /// Assigned crack points (patch axes, m), their crack id (0.. in order of appearance) and
    /// the crack edges (pairs of indices into the points).
    pub fn cracks(&self) -> crate::cracks::CrackView {
        self.state.cracks.assigned()
    }

    /// The pieces that fell, in order.
    pub fn fallen_pieces(&self) -> &[crate::falling::FallenPiece] {
        &self.state.pieces.fallen
    }

    /// Non-finite values caught so far (count) and the first reports (stage, step, voxel).
    pub fn nonfinite_reports(&self) -> (u64, &[crate::springs::NonFiniteReport]) {
        (
            self.state.solver.nonfinite_count,
            &self.state.solver.nonfinite,
        )
    }

    /// The per-cell fields of the wall as it is now ([`crate::fields::cell_fields`]), worked
    /// out in the simulation's thread pool.
    pub fn cell_fields(&self) -> crate::fields::CellFields {
        self.pool
            .install(|| crate::fields::cell_fields(&self.state.lattice, &self.state.voxels))
    }

    /// Writes the cracks as polylines in ASCII PLY (see [`crate::cracks::write_cracks_ply`]).
    pub fn export_cracks_ply(&self, path: &std::path::Path) -> Result<(), crate::OutputError> {
        crate::cracks::write_cracks_ply(path, &self.state.cracks)
    }

    /// Writes fallen piece `piece` (its voxels at the positions they fell from) as GLB.
    /// Returns false when there is no such piece.
    pub fn export_piece_glb(
        &self,
        piece: usize,
        path: &std::path::Path,
    ) -> Result<bool, crate::OutputError> {
        let Some(p) = self.state.pieces.fallen.get(piece) else {
            return Ok(false);
        };
        let meshes =
            crate::mesh::piece_surface_mesh(&self.state.lattice, &self.state.voxels, &p.voxels);
        crate::mesh::write_glb(path, &meshes)?;
        Ok(true)
    }

    /// Bytes of state per voxel, lattice and the particles' cell codes included (particles
    /// and the continuum scratch of the water stage not counted).
    pub fn bytes_per_voxel(&self) -> f64 {
        let sv = &self.state.solver;
        let bytes = self.state.voxels.heap_bytes()
            + self.state.lattice.occupancy.capacity() * 4
            + self.state.moisture.cell_code_bytes()
            + 4 * (sv.rest_scale.capacity()
                + sv.stamp.capacity()
                + sv.touch.capacity()
                + sv.anchor.capacity()
                + sv.key.capacity());
        bytes as f64 / self.state.voxels.len().max(1) as f64
    }
}

/// Digest of the water particles and the water ledger.
fn digest_particles(state: &State) -> u64 {
    let p = &state.particles;
    let flat = |a: &[[f32; 3]]| -> Vec<f32> { a.iter().flatten().copied().collect() };
    let w = &state.water;
    let ledger = [
        w.rain_in_l,
        w.runoff_l,
        w.drained_l,
        w.evaporated_l,
        w.carry_l,
    ];
    let parts = [
        digest::words(
            21,
            &p.id
                .iter()
                .flat_map(|&x| [x as u32, (x >> 32) as u32])
                .collect::<Vec<_>>(),
        ),
        digest::floats(22, &flat(&p.pos)),
        digest::floats(23, &flat(&p.vel)),
        digest::words(
            24,
            &p.water_l
                .iter()
                .chain(ledger.iter())
                .flat_map(|x| [x.to_bits() as u32, (x.to_bits() >> 32) as u32])
                .collect::<Vec<_>>(),
        ),
        digest::words(25, &p.cell),
        digest::words(26, &p.tries.iter().map(|&t| t as u32).collect::<Vec<_>>()),
        digest::bytes(27, &p.flags),
        state.moisture.next_particle,
        state.moisture.wet.map_or(u64::MAX, |b| {
            crate::digest::words(
                28,
                &[b.lo, b.hi]
                    .concat()
                    .iter()
                    .map(|&x| x as u32)
                    .collect::<Vec<_>>(),
            )
        }),
    ];
    parts
        .iter()
        .fold(0x9e37_79b9_7f4a_7c15u64, |h, &x| crate::rng::mix64(h ^ x))
}

/// Lanes of the census's largest displacement.
const LANES: usize = water::SUM_LANES;

/// How many of `flags` pass `test`.
#[inline(always)]
fn count_where(flags: &[u8], test: impl Fn(u8) -> bool) -> u64 {
    flags.iter().map(|&f| test(f) as u64).sum()
}

/// The largest squared distance, into `d2max`'s lanes, of the voxels in the wall among
/// `pos` from their home cells, in one row: centres at x `cx` (one per voxel) and y, z `yz`.
#[inline(always)]
fn max_d2_along_row(
    cx: &[f64],
    yz: [f64; 2],
    flags: &[u8],
    pos: &[[f32; 3]],
    d2max: &mut [f64; LANES],
) {
    let d2 = |cx: f64, p: [f32; 3], f: u8| {
        let d = [p[0] as f64 - cx, p[1] as f64 - yz[0], p[2] as f64 - yz[1]];
        let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        if f & FALLEN == 0 {
            d2
        } else {
            0.0
        }
    };
    let (xc, fc, pc) = (
        cx.chunks_exact(LANES),
        flags.chunks_exact(LANES),
        pos.chunks_exact(LANES),
    );
    let (xr, fr, pr) = (xc.remainder(), fc.remainder(), pc.remainder());
    for ((x, f), p) in xc.zip(fc).zip(pc) {
        for k in 0..LANES {
            let d = d2(x[k], p[k], f[k]);
            if d > d2max[k] {
                d2max[k] = d;
            }
        }
    }
    for (k, ((&x, &f), &p)) in xr.iter().zip(fr).zip(pr).enumerate() {
        let d = d2(x, p, f);
        if d > d2max[k] {
            d2max[k] = d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::mix64;

    /// The census's builds (generic and, where the CPU has it, AVX2) give the same totals,
    /// and those of a plain recount in voxel order, over voxels with every flag, rust and ice,
    /// moved positions, and home cells out of lattice order (short segments).
    #[test]
    fn census_builds_agree_with_a_recount() {
        let scene = Scene::from_toml_str(crate::preset("small-wall").unwrap(), &[]).unwrap();
        let mut s = Simulation::new(scene, 1).unwrap();
        let n = s.state.voxels.len();
        let v = &mut s.state.voxels;
        let draw = |i: usize, k: u64| mix64((i as u64) << 8 | k);
        let unit = |r: u64| (r >> 11) as f64 / (1u64 << 53) as f64;
        for i in 0..n {
            // Each flag drawn on its own, so that they come in every combination.
            let r = draw(i, 0);
            v.flags[i] |= if r % 16 == 0 { FALLEN } else { 0 }
                | if (r >> 8) % 8 == 0 { LOOSE } else { 0 }
                | if (r >> 16) % 4 == 0 { EXPOSED } else { 0 };
            match draw(i, 1) % 64 {
                0 | 1 => v.material[i] = MaterialId::Rust as u8,
                2 => v.material[i] = MaterialId::Ice as u8,
                _ => {}
            }
            v.growth[i] = unit(draw(i, 2)) as f32;
            v.saturation[i] = unit(draw(i, 3)) as f32;
            for a in 0..3 {
                v.pos[i][a] += (unit(draw(i, 4 + a as u64)) - 0.5) as f32 * 2e-3;
            }
            if v.flags[i] & FALLEN != 0 {
                // Fallen voxels lie far off; none of them counts.
                v.pos[i][2] += 1.0;
            }
            if draw(i, 7) % 50 == 0 {
                let j = (draw(i, 8) % n as u64) as usize;
                v.cell.swap(i, j);
            }
        }
        // The whole-wall census picks its build as the sweep does: the same either way.
        let widest = s.census();
        s.state.solver.isa_limit = Some(springs::Isa::Sse2);
        assert_eq!(s.census(), widest);
        let (v, l) = (&s.state.voxels, &s.state.lattice);
        let cx = s.centre_xs();
        let generic = s.census_of(&cx, 0..n);
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("popcnt") {
            // SAFETY: the features were detected.
            assert_eq!(unsafe { s.census_avx2(&cx, 0..n) }, generic);
        }
        // Chunks may start and end mid-row; the whole-wall census sums them as the stats row
        // does, and its water held is `water::held_l`'s.
        let k = n / 2 + 3;
        let (a, b) = (s.census_of(&cx, 0..k), s.census_of(&cx, k..n));
        assert_eq!(
            a.counts
                .iter()
                .zip(b.counts)
                .map(|(x, y)| x + y)
                .collect::<Vec<_>>(),
            generic.counts
        );
        assert_eq!(
            a.mech.loose_voxels + b.mech.loose_voxels,
            generic.mech.loose_voxels
        );
        assert_eq!(
            a.mech.max_displacement_m.max(b.mech.max_displacement_m),
            generic.mech.max_displacement_m
        );
        assert_eq!(s.census().held_l, s.water_held_l());
        let vol_l = l.h.powi(3) * 1000.0;
        let mut want = Census::default();
        let mut d2max = 0.0f64;
        for i in 0..n {
            want.intact_springs += v.springs[i].count_ones() as u64;
            if v.flags[i] & FALLEN != 0 {
                continue;
            }
            let mat = v.material[i];
            want.counts[mat as usize] += 1;
            want.held_l += v.saturation[i] as f64 * s.materials.by_code(mat).theta_s * vol_l;
            let m = &mut want.mech;
            if mat == MaterialId::Rust as u8 {
                m.rust_volume_l += v.growth[i] as f64 * vol_l;
                m.rust_exposed_voxels += (v.flags[i] & EXPOSED != 0) as u64;
            } else if mat == MaterialId::Ice as u8 {
                m.ice_volume_l += v.growth[i] as f64 * vol_l;
            }
            m.loose_voxels += (v.flags[i] & LOOSE != 0) as u64;
            let c = l.cell_centre(v.cell[i] as usize);
            d2max = d2max.max((0..3).map(|a| (v.pos[i][a] as f64 - c[a]).powi(2)).sum());
        }
        want.mech.max_displacement_m = d2max;
        let close = |got: f64, want: f64| (got - want).abs() <= 1e-12 * want.abs();
        let (g, w) = (generic, want);
        assert_eq!(
            (g.counts, g.intact_springs, g.mech.loose_voxels),
            (w.counts, w.intact_springs, w.mech.loose_voxels)
        );
        assert_eq!(g.mech.rust_exposed_voxels, w.mech.rust_exposed_voxels);
        assert_eq!(g.mech.max_displacement_m, w.mech.max_displacement_m);
        for (got, want) in [
            (g.held_l, w.held_l),
            (g.mech.rust_volume_l, w.mech.rust_volume_l),
            (g.mech.ice_volume_l, w.mech.ice_volume_l),
        ] {
            assert!(want > 0.0 && close(got, want), "{got} against {want}");
        }
    }
}
