//! Numerical safety (DESIGN §11, STYLE "non-finite state is caught, quarantined and
//! reported"): a non-finite value is caught at the stage that produced it.
//!
//! After every stage, [`check_stage`] looks at what that stage writes — not at the whole
//! state — and at the stage's own reports (`SolverState::report_nonfinite`: the springs and
//! reactions stages check their results and never store a non-finite one):
//!
//! | stage | what is checked after it |
//! |---|---|
//! | 1 water | saturation of every voxel (one parallel pass, 4 bytes a voxel); particles in flight; water ledger |
//! | 2 reactions | saturation of every voxel; growth and energy of the product voxels; water ledger |
//! | 3 expansion | rest-length scale of the voxels it seeded |
//! | 4 springs | its own reports; position and velocity of the voxels it updated |
//! | 5 breakage | the crack points it placed |
//! | 6 cracks, 7 connectivity | their own reports only (they write ids and flags) |
//! | 8 growth | growth and energy of the product voxels; every field of the voxels it created; water ledger |
//! | 9 falling | water ledger |
//!
//! A non-finite value found is quarantined (saturation 0, growth 1, energy 0, a position back
//! where the step started it, velocity 0, …) so that it cannot spread, counted in
//! `nonfinite_values`, and the first one becomes the run's [`NumericalError`]: stage, step,
//! voxel, cell, material, and the scene parameters most likely responsible. `step` still
//! cannot fail; callers ask [`crate::Simulation::numerical_error`], and
//! [`crate::Simulation::save_checkpoint`] refuses to write a state that holds a quarantined
//! value (or any non-finite value: [`first_nonfinite_in_state`] is a full pass at each
//! checkpoint), so the last checkpoint on disk is always a good one.
//!
//! Within the validated parameter ranges no stage is known to produce a non-finite value; the
//! test hook [`Fault`] (set by [`crate::Simulation::inject_nonfinite`]) writes one where a
//! stage would, so that the catching, the message and the checkpoint handling can be tested
//! end to end.

use std::time::{Duration, Instant};

use rayon::prelude::*;
use thiserror::Error;

use crate::material::MaterialId;
use crate::particles::ParticleSet;
use crate::sim::StepContext;
use crate::state::{State, WaterLedger};
use crate::stats::STAGES;
use crate::voxel::VoxelSet;

/// A quantity that can hold a non-finite value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    Saturation,
    Growth,
    Energy,
    Position,
    Velocity,
    RestScale,
    CrackPoint,
    ParticlePosition,
    ParticleVelocity,
    ParticleWater,
    /// A field of the water ledger (`State::water`), by name.
    Ledger(&'static str),
}

impl Quantity {
    /// Name in messages.
    pub fn name(self) -> String {
        match self {
            Quantity::Saturation => "saturation".into(),
            Quantity::Growth => "growth".into(),
            Quantity::Energy => "energy".into(),
            Quantity::Position => "position".into(),
            Quantity::Velocity => "velocity".into(),
            Quantity::RestScale => "rest-length scale".into(),
            Quantity::CrackPoint => "crack point position".into(),
            Quantity::ParticlePosition => "rain particle position".into(),
            Quantity::ParticleVelocity => "rain particle velocity".into(),
            Quantity::ParticleWater => "rain particle water".into(),
            Quantity::Ledger(f) => format!("water ledger {f}"),
        }
    }
}

/// A non-finite value: what, and at which voxel (when it belongs to one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Finding {
    pub quantity: Quantity,
    pub voxel: Option<u32>,
    /// The value found (NaN, inf or −inf).
    pub value: f64,
}

/// The first non-finite value of a run, with what a user needs to act on it.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("{}", self.message())]
pub struct NumericalError {
    /// Stage that produced it (a name of [`STAGES`]).
    pub stage: &'static str,
    /// Step in which it appeared (1 for the first step: the `step` column of `stats.csv`).
    pub step: u64,
    pub quantity: Quantity,
    pub value: f64,
    /// Voxel id, home cell (ix, iy, kz) and material, when the value belongs to a voxel.
    pub voxel: Option<u32>,
    pub cell: Option<[usize; 3]>,
    pub material: Option<&'static str>,
    /// Scene parameters most likely responsible, as key paths (`materials.brick.young_modulus_pa`).
    pub parameters: Vec<String>,
}

impl NumericalError {
    /// One line: what, where, which stage and step, and what to change.
    pub fn message(&self) -> String {
        let number = STAGES
            .iter()
            .position(|&s| s == self.stage)
            .map_or(0, |i| i + 1);
        let at = match (self.voxel, self.cell, self.material) {
            (Some(v), Some([x, y, z]), Some(m)) => {
                format!(" at voxel {v} (cell {x}, {y}, {z}; {m})")
            }
            (Some(v), _, _) => format!(" at voxel {v}"),
            _ => String::new(),
        };
        format!(
            "non-finite {} ({}) produced by stage {number} ({}) in step {}{at}; most likely responsible: {}",
            self.quantity.name(),
            value_text(self.value),
            self.stage,
            self.step,
            self.parameters.join(", ")
        )
    }
}

fn value_text(x: f64) -> &'static str {
    if x.is_nan() {
        "NaN"
    } else if x > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

/// A test hook: after stage `stage` (index into [`STAGES`]) of the first step ≥ `step`
/// (0-based) in which that stage wrote something, one value it wrote becomes NaN. Not part
/// of the state (never checkpointed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fault {
    pub stage: usize,
    pub step: u64,
}

/// Stages [`Fault`] can target: the ones that write floating-point values.
pub const FAULT_STAGES: [&str; 7] = [
    "water",
    "reactions",
    "expansion",
    "springs",
    "breakage",
    "growth",
    "falling",
];

/// Numerical-safety bookkeeping of a run (not checkpointed: a checkpoint never holds a state
/// with an error).
#[derive(Clone, Debug, Default)]
pub struct NumericsState {
    /// The first non-finite value caught.
    pub error: Option<NumericalError>,
    /// Test hook, see [`Fault`].
    pub fault: Option<Fault>,
    /// Time spent in the checks, all steps.
    pub check_time: Duration,
}

/// What a stage started from: lengths and counters, to tell what it added.
#[derive(Clone, Copy, Debug)]
pub struct Mark {
    voxels: usize,
    crack_points: usize,
    reports: u64,
}

impl Mark {
    pub fn of(state: &State) -> Mark {
        Mark {
            voxels: state.voxels.len(),
            crack_points: state.cracks.points.len(),
            reports: state.solver.nonfinite_count,
        }
    }
}

/// Index of the first non-finite value of `xs`: one parallel pass over fixed chunks (a
/// branch-free fold per chunk), then a search inside the first bad chunk.
pub fn first_nonfinite(xs: &[f32]) -> Option<usize> {
    const CHUNK: usize = 1 << 14;
    let bad = |c: &[f32]| c.iter().fold(false, |a, x| a | !x.is_finite());
    let chunk = if xs.len() <= CHUNK {
        bad(xs).then_some(0)?
    } else {
        xs.par_chunks(CHUNK).position_first(bad)?
    };
    let start = chunk * CHUNK;
    xs[start..]
        .iter()
        .position(|x| !x.is_finite())
        .map(|i| start + i)
}

fn bad3(p: [f32; 3]) -> Option<f64> {
    p.iter().find(|x| !x.is_finite()).map(|&x| x as f64)
}

/// Checks what stage `stage` (index into [`STAGES`]) wrote since `mark`, quarantines every
/// non-finite value found and records the first one as the run's error (see the module doc).
pub fn check_stage(stage: usize, state: &mut State, mark: &Mark, ctx: &StepContext) {
    let t0 = Instant::now();
    let name = STAGES[stage];
    if let Some(f) = state.numerics.fault {
        if f.stage == stage && ctx.step >= f.step && inject(name, state, mark) {
            state.numerics.fault = None;
        }
    }
    // The stage's own reports first: it found (and did not store) a non-finite result.
    let mut first = None;
    if state.solver.nonfinite_count > mark.reports {
        let r = state
            .solver
            .nonfinite
            .iter()
            .find(|r| r.step == ctx.step && r.stage == name);
        first = Some(Finding {
            quantity: if name == "reactions" {
                Quantity::Saturation
            } else {
                Quantity::Position
            },
            voxel: r.map(|r| r.voxel),
            value: f64::NAN,
        });
    }
    let found = scan(name, state, mark);
    for f in &found {
        state
            .solver
            .report_nonfinite(name, ctx.step, f.voxel.unwrap_or(u32::MAX));
    }
    if let Some(f) = first.or_else(|| found.first().copied()) {
        if state.numerics.error.is_none() {
            state.numerics.error = Some(describe(name, f, state, ctx));
        }
    }
    state.numerics.check_time += t0.elapsed();
}

/// Scans what stage `name` writes; quarantines and returns every non-finite value.
fn scan(name: &str, state: &mut State, mark: &Mark) -> Vec<Finding> {
    let mut found = Vec::new();
    match name {
        "water" => {
            saturation(state, &mut found);
            particles(&mut state.particles, &mut found);
            ledger(&mut state.water, &mut found);
        }
        "reactions" => {
            saturation(state, &mut found);
            let products = state.reactions.products.iter().map(|&v| v as usize);
            growth_energy(&mut state.voxels, products, &mut found);
            ledger(&mut state.water, &mut found);
        }
        "expansion" => {
            let State { voxels, solver, .. } = state;
            for &v in &solver.seeds {
                let s = &mut solver.rest_scale[v as usize];
                if !s.is_finite() {
                    found.push(finding(Quantity::RestScale, v as usize, *s));
                    let g = voxels.growth[v as usize];
                    *s = if g.is_finite() {
                        g.max(1.0).cbrt()
                    } else {
                        1.0
                    };
                }
            }
        }
        "springs" => {
            let State { voxels, solver, .. } = state;
            for (i, &v) in solver.touched.iter().enumerate() {
                let v = v as usize;
                if let Some(x) = bad3(voxels.pos[v]) {
                    found.push(Finding {
                        quantity: Quantity::Position,
                        voxel: Some(v as u32),
                        value: x,
                    });
                    voxels.pos[v] = solver.touched_start.get(i).copied().unwrap_or([0.0; 3]);
                    voxels.vel[v] = [0.0; 3];
                }
                if let Some(x) = bad3(voxels.vel[v]) {
                    found.push(Finding {
                        quantity: Quantity::Velocity,
                        voxel: Some(v as u32),
                        value: x,
                    });
                    voxels.vel[v] = [0.0; 3];
                }
            }
        }
        "breakage" => {
            let State { voxels, cracks, .. } = state;
            for p in mark.crack_points..cracks.points.len() {
                if let Some(x) = bad3(cracks.points[p]) {
                    let v = cracks.voxel[p];
                    found.push(Finding {
                        quantity: Quantity::CrackPoint,
                        voxel: Some(v),
                        value: x,
                    });
                    cracks.points[p] = voxels.pos[v as usize];
                }
            }
        }
        "growth" => {
            let created = mark.voxels..state.voxels.len();
            let products = state.reactions.products.iter().map(|&v| v as usize);
            growth_energy(&mut state.voxels, products.chain(created), &mut found);
            let v = &mut state.voxels;
            for i in mark.voxels..v.len() {
                if !v.saturation[i].is_finite() {
                    found.push(finding(Quantity::Saturation, i, v.saturation[i]));
                    v.saturation[i] = 0.0;
                }
                for (q, a) in [
                    (Quantity::Position, &mut v.pos),
                    (Quantity::Velocity, &mut v.vel),
                ] {
                    if let Some(x) = bad3(a[i]) {
                        found.push(Finding {
                            quantity: q,
                            voxel: Some(i as u32),
                            value: x,
                        });
                        a[i] = [0.0; 3];
                    }
                }
            }
            ledger(&mut state.water, &mut found);
        }
        "falling" => ledger(&mut state.water, &mut found),
        _ => {}
    }
    found
}

fn finding(quantity: Quantity, v: usize, x: f32) -> Finding {
    Finding {
        quantity,
        voxel: Some(v as u32),
        value: x as f64,
    }
}

fn saturation(state: &mut State, found: &mut Vec<Finding>) {
    let s = &mut state.voxels.saturation;
    if first_nonfinite(s).is_none() {
        return;
    }
    for (i, x) in s.iter_mut().enumerate() {
        if !x.is_finite() {
            found.push(finding(Quantity::Saturation, i, *x));
            *x = 0.0;
        }
    }
}

fn growth_energy(v: &mut VoxelSet, ids: impl Iterator<Item = usize>, found: &mut Vec<Finding>) {
    for i in ids {
        if !v.growth[i].is_finite() {
            found.push(finding(Quantity::Growth, i, v.growth[i]));
            v.growth[i] = 1.0;
        }
        if !v.energy[i].is_finite() {
            found.push(finding(Quantity::Energy, i, v.energy[i]));
            v.energy[i] = 0.0;
        }
    }
}

fn particles(p: &mut ParticleSet, found: &mut Vec<Finding>) {
    for i in 0..p.len() {
        let bad = [
            (Quantity::ParticlePosition, bad3(p.pos[i])),
            (Quantity::ParticleVelocity, bad3(p.vel[i])),
            (
                Quantity::ParticleWater,
                (!p.water_l[i].is_finite()).then_some(p.water_l[i]),
            ),
        ];
        for (q, x) in bad {
            if let Some(x) = x {
                found.push(Finding {
                    quantity: q,
                    voxel: None,
                    value: x,
                });
                // Quarantined: the particle stops where it started, carrying nothing.
                p.pos[i] = [0.0; 3];
                p.vel[i] = [0.0; 3];
                p.water_l[i] = 0.0;
            }
        }
    }
}

fn ledger(w: &mut WaterLedger, found: &mut Vec<Finding>) {
    let fields: [(&'static str, &mut f64); 8] = [
        ("initial_l", &mut w.initial_l),
        ("rain_in_l", &mut w.rain_in_l),
        ("runoff_l", &mut w.runoff_l),
        ("drained_l", &mut w.drained_l),
        ("evaporated_l", &mut w.evaporated_l),
        ("reacted_l", &mut w.reacted_l),
        ("fallen_l", &mut w.fallen_l),
        ("carry_l", &mut w.carry_l),
    ];
    for (name, x) in fields {
        if !x.is_finite() {
            found.push(Finding {
                quantity: Quantity::Ledger(name),
                voxel: None,
                value: *x,
            });
            *x = 0.0;
        }
    }
}

/// The first non-finite value anywhere in the voxels, particles and water ledger (a full
/// pass, run before each checkpoint).
pub fn first_nonfinite_in_state(state: &State) -> Option<Finding> {
    let v = &state.voxels;
    let scalars = [
        (Quantity::Saturation, &v.saturation),
        (Quantity::Growth, &v.growth),
        (Quantity::Energy, &v.energy),
    ];
    for (q, a) in scalars {
        if let Some(i) = first_nonfinite(a) {
            return Some(finding(q, i, a[i]));
        }
    }
    for (q, a) in [(Quantity::Position, &v.pos), (Quantity::Velocity, &v.vel)] {
        if let Some(i) = first_nonfinite(a.as_flattened()) {
            return Some(finding(q, i / 3, a[i / 3][i % 3]));
        }
    }
    if let Some(i) = first_nonfinite(&state.solver.rest_scale) {
        return Some(finding(Quantity::RestScale, i, state.solver.rest_scale[i]));
    }
    if let Some(i) = first_nonfinite(state.cracks.points.as_flattened()) {
        return Some(Finding {
            quantity: Quantity::CrackPoint,
            voxel: state.cracks.voxel.get(i / 3).copied(),
            value: state.cracks.points[i / 3][i % 3] as f64,
        });
    }
    // Scanned on copies: the scans quarantine what they find.
    let mut found = Vec::new();
    particles(&mut state.particles.clone(), &mut found);
    let mut water = state.water;
    ledger(&mut water, &mut found);
    found.first().copied()
}

/// The error for finding `f` of stage `stage`: where it is and which parameters to look at.
fn describe(stage: &'static str, f: Finding, state: &State, ctx: &StepContext) -> NumericalError {
    let v = f.voxel.filter(|&v| (v as usize) < state.voxels.len());
    let material = v.and_then(|v| MaterialId::from_u8(state.voxels.material[v as usize]));
    let cell = v.map(|v| {
        let (x, y, z) = state.lattice.coords(state.voxels.cell[v as usize] as usize);
        [x, y, z]
    });
    NumericalError {
        stage,
        step: ctx.step + 1,
        quantity: f.quantity,
        value: f.value,
        voxel: v,
        cell,
        material: material.map(|m| m.name()),
        parameters: suspects(stage, f.quantity, material, ctx),
    }
}

/// The scene parameters that feed what `stage` computes for `quantity` (at a voxel of
/// `material`), most direct first.
pub fn suspects(
    stage: &str,
    quantity: Quantity,
    material: Option<MaterialId>,
    ctx: &StepContext,
) -> Vec<String> {
    let m = material.map_or("MATERIAL", |m| m.name());
    let phase = format!("climate.phases[{}]", ctx.phase_index);
    let mut p: Vec<String> = match (stage, quantity) {
        ("water", Quantity::Saturation) => match ctx.scene.simulation.transport {
            crate::scene::Transport::Diffusion => vec![
                format!("materials.{m}.sorptivity_mm_min05"),
                format!("materials.{m}.diffusivity_exponent_b"),
                format!("materials.{m}.theta_s"),
                format!("materials.{m}.drying_rate_per_h"),
            ],
            crate::scene::Transport::Particles => vec![
                format!("materials.{m}.theta_s"),
                format!("materials.{m}.sorptivity_mm_min05"),
                format!("materials.{m}.drying_rate_per_h"),
                "rain.particles_per_s".into(),
            ],
        },
        ("water", _) => vec![
            format!("{phase}.rain_mm_h"),
            format!("{phase}.rain_direction"),
            "rain.speed_m_s".into(),
            "rain.particles_per_s".into(),
        ],
        ("reactions", _) => match material {
            Some(MaterialId::Ice) | Some(MaterialId::Space) => vec![
                "mechanics.ice_lens_rate_per_h".into(),
                "materials.ice.expansion_ratio".into(),
                "materials.space.theta_s".into(),
            ],
            Some(MaterialId::Rust) | Some(MaterialId::Iron) => vec![
                "mechanics.corrosion_rate_um_per_year".into(),
                "simulation.time_acceleration".into(),
                "materials.rust.expansion_ratio".into(),
                "materials.rust.theta_s".into(),
            ],
            _ => vec![
                "mechanics.ice_lens_rate_per_h".into(),
                format!("materials.{m}.theta_s"),
            ],
        },
        ("expansion", _) | ("growth", _) => match material {
            Some(MaterialId::Rust) | Some(MaterialId::Ice) => {
                vec![format!("materials.{m}.expansion_ratio")]
            }
            _ => vec![
                "materials.rust.expansion_ratio".into(),
                "materials.ice.expansion_ratio".into(),
            ],
        },
        ("springs", _) => vec![
            format!("materials.{m}.young_modulus_pa"),
            format!("materials.{m}.density_kg_m3"),
            "mechanics.iterations".into(),
            "mechanics.gravity_m_s2".into(),
        ],
        ("breakage", _) => vec![
            format!("materials.{m}.tensile_strength_pa"),
            format!("materials.{m}.young_modulus_pa"),
            "mechanics.interface_strength_ratio".into(),
        ],
        ("cracks", _) => vec!["mechanics.crack_radius_h".into()],
        _ => vec![],
    };
    p.push("simulation.dt".into());
    p
}

/// The test hook of [`Fault`]: writes NaN into one value stage `name` wrote this step (the
/// first of the set [`check_stage`] scans). Returns whether there was one.
fn inject(name: &str, state: &mut State, mark: &Mark) -> bool {
    let n = state.voxels.len();
    match name {
        "water" | "reactions" if n > 0 => {
            // The first voxel in the wall from the middle of the id range on.
            let v = (0..n)
                .map(|i| (i + n / 2) % n)
                .find(|&i| state.voxels.in_wall(i))
                .unwrap_or(0);
            state.voxels.saturation[v] = f32::NAN;
            true
        }
        "expansion" => match state.solver.seeds.first() {
            Some(&v) => {
                state.solver.rest_scale[v as usize] = f32::NAN;
                true
            }
            None => false,
        },
        "springs" => match state.solver.touched.first() {
            Some(&v) => {
                state.voxels.pos[v as usize][1] = f32::NAN;
                true
            }
            None => false,
        },
        "breakage" => match state.cracks.points.get_mut(mark.crack_points) {
            Some(p) => {
                p[0] = f32::INFINITY;
                true
            }
            None => false,
        },
        "growth" if n > mark.voxels => {
            state.voxels.growth[mark.voxels] = f32::NAN;
            true
        }
        "falling" => {
            state.water.fallen_l = f64::NAN;
            true
        }
        _ => false,
    }
}
