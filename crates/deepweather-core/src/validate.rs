//! Validation of the water stage (DESIGN §5): a ponded-face uptake experiment on a column of
//! one material, run through the real engine in both transport modes, compared with the
//! sorptivity law i = S·√t and with each other (paper Fig. 7, with numbers).

use serde::Serialize;

use crate::calibrate::{derive, linear_fit, MoistureParams, MM_MIN05};
use crate::material::{MaterialId, MaterialParams};
use crate::scene::{
    BoundaryParams, ClimateParams, LayerParams, MaterialParamsOverride, PhaseParams, RainParams,
    RainShape, Scene, Transport,
};
use crate::sim::Simulation;

/// The experiment's size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ValidationConfig {
    /// Lattice spacing, m.
    pub h: f64,
    /// Cells of the column's depth.
    pub depth_cells: usize,
    /// Depth the continuum's wetting front (θ_r = ½) reaches at the end, in cells.
    pub front_cells: f64,
    /// Lateral cells (the particle column is `lateral × lateral`, averaged per depth).
    pub lateral: usize,
    /// Particle water per voxel capacity.
    pub quantum: f64,
    /// Steps of each run.
    pub steps: u64,
    /// Profile snapshots (at equal steps of √t).
    pub snapshots: usize,
    /// Seed of the particle run.
    pub seed: u64,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        ValidationConfig {
            h: 1.0e-3,
            depth_cells: 48,
            front_cells: 24.0,
            lateral: 12,
            quantum: 0.25,
            steps: 400,
            snapshots: 4,
            seed: 1,
        }
    }
}

/// Depth profiles at the snapshot times, one row per (time, depth).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Profiles {
    pub time_s: Vec<f64>,
    pub depth_m: Vec<f64>,
    /// Volume fraction θ (laterally averaged), particles.
    pub theta_particles: Vec<f64>,
    /// Volume fraction θ, continuum.
    pub theta_continuum: Vec<f64>,
}

/// Cumulative uptake per face area, every step.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Uptake {
    pub time_s: Vec<f64>,
    pub uptake_particles_m: Vec<f64>,
    pub uptake_continuum_m: Vec<f64>,
}

/// The figures of merit.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[allow(non_snake_case)]
pub struct Summary {
    pub material: String,
    pub S_mm_min05: f64,
    pub theta_s: f64,
    pub theta_i: f64,
    pub B: f64,
    pub D0_m2_s: f64,
    pub Ds_m2_s: f64,
    /// Sorptivity fitted to i = a + S·√t over the last 15/16 of the run, mm/min^½.
    pub S_fit_particles_mm_min05: f64,
    pub S_fit_continuum_mm_min05: f64,
    /// R² of uptake against √t over the same window.
    pub r2_particles: f64,
    pub r2_continuum: f64,
    /// RMS difference of the two modes' θ profiles at the snapshot times, over (θ_s − θ_i)
    /// (points where either mode is wetter than θ_i + 1 % of Δθ).
    pub nrmse_profiles: f64,
    /// Particle absorption curve and walk constant used.
    pub absorption_curve: String,
    pub c_walk: f64,
    /// Ponded intake rate of a surface cell in the particle mode, mm/h.
    pub intake_mm_h: f64,
    /// Duration of the experiment, s.
    pub duration_s: f64,
    pub h_m: f64,
    /// Particle-steps processed and hops walked in the particle run.
    pub particles_processed: u64,
    pub hops: u64,
    /// Continuum cell updates.
    pub cell_updates: u64,
    /// Largest |water residual| / rain in over both runs.
    pub max_balance_error: f64,
}

/// The validation output.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Validation {
    pub profiles: Profiles,
    pub uptake: Uptake,
    pub summary: Summary,
}

/// Duration of the experiment: the continuum front (θ_r = ½) at `front_cells`,
/// x_½ = λ_½·√(D_s·t).
pub fn duration_s(mp: &MoistureParams, cfg: &ValidationConfig) -> f64 {
    let (_, u, lam) = crate::calibrate::similarity_solution(mp.b);
    let k = u.partition_point(|&x| x < 0.5).min(u.len() - 1);
    let x_half = cfg.front_cells * cfg.h;
    (x_half / lam[k]).powi(2) / mp.d_s_m2_s.max(1e-300)
}

/// A column scene of `material` with parameters `p` (only its water fields are overridden),
/// ponded or rained on at `rain_mm_h`.
#[allow(clippy::too_many_arguments)]
pub fn column_scene(
    material: MaterialId,
    p: &MaterialParams,
    h: f64,
    lateral: usize,
    depth_cells: usize,
    rain_mm_h: f64,
    particles_per_s: f64,
    dt: f64,
    steps: u64,
    transport: Transport,
    seed: u64,
) -> Scene {
    let mut scene = Scene::default();
    scene.patch.size = [
        lateral as f64 * h,
        lateral as f64 * h,
        depth_cells as f64 * h,
    ];
    scene.patch.h = h;
    scene.patch.air_margin = h;
    scene.layers = vec![LayerParams {
        material: material.name().into(),
        thickness: depth_cells as f64 * h,
    }];
    scene.boundary = BoundaryParams { fixed: vec![] };
    scene.climate = ClimateParams {
        phases: vec![PhaseParams {
            duration_h: 1e6,
            rain_mm_h,
            rain_direction: [0.0, -1.0, 1.0],
            wind_speed_m_s: 0.0,
            wind_angle_deg: 0.0,
            temperature_c: 15.0,
        }],
    };
    scene.rain = RainParams {
        particles_per_s,
        shape: RainShape::Face,
        ..Default::default()
    };
    scene.simulation.dt = dt;
    scene.simulation.steps = steps;
    scene.simulation.transport = transport;
    scene.simulation.seed = seed;
    scene.simulation.threads = 1;
    scene.materials.insert(
        material.name().into(),
        MaterialParamsOverride {
            theta_s: Some(p.theta_s),
            theta_i: Some(p.theta_i),
            sorptivity_mm_min05: Some(p.sorptivity_mm_min05),
            diffusivity_exponent_b: Some(p.diffusivity_exponent_b),
            drying_rate_per_h: Some(0.0),
            ..Default::default()
        },
    );
    scene
}

/// θ per depth cell, averaged over the lateral cells.
fn profile(sim: &Simulation, p: &MaterialParams) -> Vec<f64> {
    let lat = &sim.state.lattice;
    let v = &sim.state.voxels;
    let mut out = vec![0.0; lat.nz];
    for (iz, o) in out.iter_mut().enumerate() {
        let mut sum = 0.0;
        for iy in 0..lat.ny {
            for ix in 0..lat.nx {
                let w = lat.occupancy[lat.index(ix, iy, iz + lat.margin)];
                sum += v.saturation[w as usize] as f64 * p.theta_s;
            }
        }
        *o = sum / (lat.nx * lat.ny) as f64;
    }
    out
}

/// One transport mode's ponded run.
#[derive(Clone, Debug, Default)]
pub struct ModeRun {
    /// θ per depth cell at each snapshot.
    pub profiles: Vec<Vec<f64>>,
    /// Cumulative uptake per face area after each step, m.
    pub uptake: Vec<f64>,
    pub processed: u64,
    pub hops: u64,
    pub cells: u64,
    /// Largest |water residual| / rain in over the run.
    pub max_err: f64,
}

/// Runs `scene` (a column scene), recording uptake every step and profiles at `snap_steps`.
pub fn run_column(scene: Scene, p: &MaterialParams, snap_steps: &[u64]) -> ModeRun {
    let mut sim = Simulation::new(scene, 1).expect("column scene");
    let area = (sim.state.lattice.nx * sim.state.lattice.ny) as f64 * sim.scene.patch.h.powi(2);
    let initial = sim.water_held_l();
    let mut uptake = Vec::new();
    let mut profiles = Vec::new();
    let mut max_err: f64 = 0.0;
    for step in 1..=sim.scene.simulation.steps {
        sim.step();
        let held = sim.water_held_l();
        uptake.push((held - initial) / 1000.0 / area);
        let rain = sim.state.water.rain_in_l.max(1e-30);
        max_err = max_err.max(sim.water_residual_l().abs() / rain);
        if snap_steps.contains(&step) {
            profiles.push(profile(&sim, p));
        }
    }
    let c = sim.state.moisture.counters;
    ModeRun {
        profiles,
        uptake,
        processed: c.particles_processed,
        hops: c.hops,
        cells: c.cell_updates,
        max_err,
    }
}

/// Runs the ponded uptake experiment for `material` with parameters `p`.
pub fn validate_moisture(
    material: MaterialId,
    p: &MaterialParams,
    cfg: &ValidationConfig,
) -> Validation {
    let mp: MoistureParams = derive(p, cfg.h);
    let h = cfg.h;
    let duration = duration_s(&mp, cfg);
    let dt = duration / cfg.steps as f64;
    let snap_steps: Vec<u64> = (1..=cfg.snapshots)
        .map(|j| {
            let f = j as f64 / cfg.snapshots as f64;
            ((f * f * cfg.steps as f64).round() as u64).max(1)
        })
        .collect();
    // Continuum: a single column, ponded (rain far above the intake capacity).
    let cont_scene = column_scene(
        material,
        p,
        h,
        1,
        cfg.depth_cells,
        1.0e6,
        0.0,
        dt,
        cfg.steps,
        Transport::Diffusion,
        cfg.seed,
    );
    // Particles: offered exactly the ponded intake rate, quantum of a voxel's capacity.
    let area = (cfg.lateral * cfg.lateral) as f64 * h * h;
    let cap_l = p.theta_s * h * h * h * 1000.0;
    let rain_mm_h = mp.intake_mm_h;
    let nps = area * rain_mm_h / (3600.0 * cfg.quantum * cap_l);
    let part_scene = column_scene(
        material,
        p,
        h,
        cfg.lateral,
        cfg.depth_cells,
        rain_mm_h,
        nps,
        dt,
        cfg.steps,
        Transport::Particles,
        cfg.seed,
    );
    let rc = run_column(cont_scene, p, &snap_steps);
    let rp = run_column(part_scene, p, &snap_steps);

    let mut profiles = Profiles::default();
    let mut se = 0.0;
    let mut count = 0.0;
    let dth = mp.delta_theta.max(1e-12);
    for (j, &st) in snap_steps.iter().enumerate() {
        for iz in 0..cfg.depth_cells {
            let (tp, tc) = (rp.profiles[j][iz], rc.profiles[j][iz]);
            profiles.time_s.push(st as f64 * dt);
            profiles.depth_m.push((iz as f64 + 0.5) * h);
            profiles.theta_particles.push(tp);
            profiles.theta_continuum.push(tc);
            if tp.max(tc) > p.theta_i + 0.01 * dth {
                se += ((tp - tc) / dth).powi(2);
                count += 1.0;
            }
        }
    }
    let mut uptake = Uptake::default();
    for (i, (a, b)) in rp.uptake.iter().zip(&rc.uptake).enumerate() {
        uptake.time_s.push((i + 1) as f64 * dt);
        uptake.uptake_particles_m.push(*a);
        uptake.uptake_continuum_m.push(*b);
    }
    let from = (cfg.steps as usize / 16).max(1);
    let sqrt_t: Vec<f64> = uptake.time_s[from..].iter().map(|t| t.sqrt()).collect();
    let (_, sp, r2p) = linear_fit(&sqrt_t, &uptake.uptake_particles_m[from..]);
    let (_, sc, r2c) = linear_fit(&sqrt_t, &uptake.uptake_continuum_m[from..]);
    let summary = Summary {
        material: material.name().into(),
        S_mm_min05: p.sorptivity_mm_min05,
        theta_s: p.theta_s,
        theta_i: p.theta_i,
        B: p.diffusivity_exponent_b,
        D0_m2_s: mp.d0_m2_s,
        Ds_m2_s: mp.d_s_m2_s,
        S_fit_particles_mm_min05: sp / MM_MIN05,
        S_fit_continuum_mm_min05: sc / MM_MIN05,
        r2_particles: r2p,
        r2_continuum: r2c,
        nrmse_profiles: if count > 0.0 {
            (se / count).sqrt()
        } else {
            0.0
        },
        absorption_curve: format!("{:?}", mp.walk.curve),
        c_walk: mp.walk.c_walk,
        intake_mm_h: mp.intake_mm_h,
        duration_s: duration,
        h_m: h,
        particles_processed: rp.processed,
        hops: rp.hops,
        cell_updates: rc.cells,
        max_balance_error: rp.max_err.max(rc.max_err),
    };
    Validation {
        profiles,
        uptake,
        summary,
    }
}

/// What `deepweather calibrate MATERIAL` reports: the derived parameters and the sorptivity
/// each transport mode then achieves in a short ponded-uptake run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationReport {
    pub material: String,
    pub params: MoistureParams,
    /// The experiment the achieved figures come from.
    pub config: ValidationConfig,
    pub achieved: Summary,
}

/// Derives `material`'s water parameters for lattice spacing `h` and measures what both
/// transport modes achieve (a quick validation run at the validation's own spacing).
pub fn calibration_report(material: MaterialId, p: &MaterialParams, h: f64) -> CalibrationReport {
    let cfg = ValidationConfig::default();
    let v = validate_moisture(material, p, &cfg);
    CalibrationReport {
        material: material.name().into(),
        params: derive(p, h),
        config: cfg,
        achieved: v.summary,
    }
}
