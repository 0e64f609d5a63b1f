//! Stage 1, water (paper §4.3.1, DESIGN §5): the sorptivity law, the agreement of the two
//! transport modes, ponding, cracks as water paths, conservation and determinism.

use deepweather_core::calibrate::{
    derive, linear_fit, parlange_constant, sorptivity_constant, AbsorptionCurve, MM_MIN05,
};
use deepweather_core::generator::mark_exposed;
use deepweather_core::lattice::EMPTY;
use deepweather_core::material::{default_params, MaterialId};
use deepweather_core::scene::{PhaseParams, RainParams, RainShape, Transport};
use deepweather_core::validate::{
    column_scene, duration_s, run_column, validate_moisture, ValidationConfig,
};
use deepweather_core::voxel::FALLEN;
use deepweather_core::water::face_rain;
use deepweather_core::{preset, Scene, Simulation};

fn scene(name: &str, overrides: &[(&str, &str)]) -> Scene {
    let o: Vec<(String, String)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Scene::from_toml_str(preset(name).expect("preset"), &o).expect("valid")
}

/// The exact sorptivity constants of Eq. 4 with exponential D (DESIGN §5): S/(Δθ·√D_s) =
/// 0.654, 0.552, 0.515, 0.485 for B = 4, 6, 7, 8; Parlange's closed form within 1 %.
#[test]
fn sorptivity_constant_matches_design_values() {
    for (b, c) in [(4.0, 0.654), (6.0, 0.552), (7.0, 0.515), (8.0, 0.485)] {
        let got = sorptivity_constant(b);
        assert!((got - c).abs() / c < 0.005, "B={b}: {got} vs {c}");
        assert!((parlange_constant(b) - got).abs() / got < 0.01);
    }
}

/// The continuum solver's ponded uptake follows i = S·√t with S within 2 % of the
/// material's S, for B = 6, 7, 8 (D₀ derived from S by the exact constant).
#[test]
fn continuum_sorptivity_within_2_percent_for_b_6_7_8() {
    for b in [6.0, 7.0, 8.0] {
        let mut p = default_params(MaterialId::LimePlaster);
        p.diffusivity_exponent_b = b;
        let cfg = ValidationConfig {
            h: 0.5e-3,
            depth_cells: 60,
            front_cells: 40.0,
            steps: 200,
            ..Default::default()
        };
        let mp = derive(&p, cfg.h);
        let dt = duration_s(&mp, &cfg) / cfg.steps as f64;
        let sc = column_scene(
            MaterialId::LimePlaster,
            &p,
            cfg.h,
            1,
            cfg.depth_cells,
            1e6,
            0.0,
            dt,
            cfg.steps,
            Transport::Diffusion,
            1,
        );
        let run = run_column(sc, &p, &[]);
        let from = cfg.steps as usize / 16;
        let x: Vec<f64> = (from..cfg.steps as usize)
            .map(|i| ((i + 1) as f64 * dt).sqrt())
            .collect();
        let (_, s_fit, r2) = linear_fit(&x, &run.uptake[from..]);
        let s = p.sorptivity_mm_min05 * MM_MIN05;
        assert!(
            (s_fit - s).abs() / s < 0.02,
            "B={b}: fitted S {} vs {} mm/min^½",
            s_fit / MM_MIN05,
            p.sorptivity_mm_min05
        );
        assert!(r2 > 0.999, "B={b}: R² {r2}");
        eprintln!(
            "B={b}: continuum S {:.5} mm/min^½ (R² {r2:.6})",
            s_fit / MM_MIN05
        );
        assert!(run.max_err < 1e-9, "balance {}", run.max_err);
    }
}

/// Ponded uptake is linear in √t (R² ≥ 0.99) in both modes, and the particle sorptivity is
/// within 10 % of the material's S (the walk's intake is calibrated from S).
#[test]
fn uptake_linear_in_sqrt_t_in_both_modes() {
    let m = MaterialId::LimePlaster;
    let v = validate_moisture(m, &default_params(m), &ValidationConfig::default());
    let s = &v.summary;
    assert!(s.r2_particles >= 0.99, "particles R² {}", s.r2_particles);
    assert!(s.r2_continuum >= 0.99, "continuum R² {}", s.r2_continuum);
    assert!(
        (s.S_fit_particles_mm_min05 - s.S_mm_min05).abs() / s.S_mm_min05 < 0.10,
        "particle S {} vs {}",
        s.S_fit_particles_mm_min05,
        s.S_mm_min05
    );
    assert!(s.max_balance_error < 1e-9);
}

/// The particle profiles (laterally averaged θ against depth, paper Fig. 7) are within
/// NRMSE 0.10 of the continuum profiles at the same times, for brick and lime plaster.
#[test]
fn particle_profiles_within_nrmse_of_continuum() {
    for m in [MaterialId::Brick, MaterialId::LimePlaster] {
        let v = validate_moisture(m, &default_params(m), &ValidationConfig::default());
        assert!(
            v.summary.nrmse_profiles <= 0.10,
            "{}: NRMSE {}",
            m.name(),
            v.summary.nrmse_profiles
        );
        // The wetting front advances: the last profile holds more water than the first.
        let n = v.profiles.depth_m.len() / 4;
        let first: f64 = v.profiles.theta_particles[..n].iter().sum();
        let last: f64 = v.profiles.theta_particles[3 * n..].iter().sum();
        assert!(last > 2.0 * first, "{first} → {last}");
    }
}

/// Under a steady rain flux q below the ponded capacity, the surface saturates and run-off
/// starts near t_p = S²/(2q²) (time-compression approximation, DESIGN §5).
#[test]
fn ponding_time_near_s2_over_2q2() {
    let m = MaterialId::LimePlaster;
    let p = default_params(m);
    let s = p.sorptivity_mm_min05 * MM_MIN05;
    let t_p: f64 = 600.0;
    let q = s / (2.0 * t_p).sqrt(); // m/s
    let dt = 2.0;
    let steps = 900;
    let sc = column_scene(
        m,
        &p,
        0.25e-3,
        1,
        120,
        q * 3.6e6,
        0.0,
        dt,
        steps,
        Transport::Diffusion,
        1,
    );
    let mut sim = Simulation::new(sc, 1).unwrap();
    let mut ponded_at = None;
    for i in 0..steps {
        sim.step();
        if ponded_at.is_none() && sim.state.water.runoff_l > 1e-9 * sim.state.water.rain_in_l {
            ponded_at = Some((i + 1) as f64 * dt);
        }
        assert!(sim.water_residual_l().abs() <= 1e-9 * sim.state.water.rain_in_l + 1e-18);
    }
    let tp = ponded_at.expect("the surface ponds");
    let ratio = tp / t_p;
    eprintln!("ponding: t_p = {tp} s, S²/(2q²) = {t_p} s, ratio {ratio:.3}");
    assert!((0.6..1.4).contains(&ratio), "t_p {tp} s vs {t_p} s");
}

fn crack_scene(transport: &str) -> Scene {
    let text = r#"
[patch]
size = [0.06, 0.06, 0.04]
h = 0.002
air_margin = 0.004
[[layers]]
material = "lime_plaster"
thickness = 0.01
[[layers]]
material = "brick"
thickness = 0.03
[rain]
particles_per_s = 4000
[[climate.phases]]
duration_h = 10.0
rain_mm_h = 20.0
rain_direction = [0.0, -1.0, 1.0]
[simulation]
dt = 5.0
steps = 60
seed = 3
"#;
    let o = vec![(
        "simulation.transport".to_string(),
        format!("\"{transport}\""),
    )];
    Scene::from_toml_str(text, &o).expect("crack scene")
}

/// Opens a vertical slot (a crack, EMPTY cells) two cells wide through the plaster.
fn open_slot(sim: &mut Simulation) {
    let lat = &mut sim.state.lattice;
    let plaster_cells = 5;
    let mut n = 0;
    for kz in lat.margin..lat.margin + plaster_cells {
        for iy in 0..lat.ny {
            for ix in 14..16 {
                let c = lat.index(ix, iy, kz);
                let v = lat.occupancy[c];
                assert_ne!(v, EMPTY);
                sim.state.voxels.flags[v as usize] |= FALLEN;
                lat.occupancy[c] = EMPTY;
                n += 1;
            }
        }
    }
    sim.state.events.fallen_voxels += n;
    mark_exposed(&sim.state.lattice, &mut sim.state.voxels);
}

fn brick_water_l(sim: &Simulation) -> f64 {
    let v = &sim.state.voxels;
    let p = sim.materials.get(MaterialId::Brick);
    let vol = sim.scene.patch.h.powi(3) * 1000.0;
    (0..v.len())
        .filter(|&i| v.material[i] == MaterialId::Brick as u8 && v.flags[i] & FALLEN == 0)
        .map(|i| v.saturation[i] as f64 * p.theta_s * vol)
        .sum()
}

fn first_wet_step(sim: &mut Simulation) -> u64 {
    let steps = sim.scene.simulation.steps;
    for i in 0..steps {
        sim.step();
        assert!(sim.water_residual_l().abs() <= 1e-9 * sim.state.water.rain_in_l + 1e-18);
        if brick_water_l(sim) > 1e-4 * sim.state.water.rain_in_l.max(1e-30) {
            return i + 1;
        }
    }
    steps + 1
}

/// A crack (an EMPTY slot) through the plaster lets rain reach the brick behind it sooner
/// than intact plaster does, in both transport modes (water flies through empty cells).
#[test]
fn crack_brings_water_to_brick_sooner() {
    for mode in ["particles", "diffusion"] {
        let mut intact = Simulation::new(crack_scene(mode), 1).unwrap();
        let mut cracked = Simulation::new(crack_scene(mode), 1).unwrap();
        open_slot(&mut cracked);
        let a = first_wet_step(&mut intact);
        let b = first_wet_step(&mut cracked);
        assert!(
            b < a,
            "{mode}: cracked wets the brick at step {b}, intact at {a}"
        );
        assert!(
            b <= 3,
            "{mode}: through the crack the brick wets at once (step {b})"
        );
    }
}

/// Water is conserved at every step, wet and dry phases, both modes: initial + rain in =
/// held + in flight + run-off + drained + evaporated (+ reacted + fallen), to 1e-9.
#[test]
fn water_conserved_every_step() {
    for mode in ["particles", "diffusion"] {
        let t = format!("\"{mode}\"");
        let mut sim = Simulation::new(
            scene(
                "small-wall",
                &[
                    ("simulation.transport", &t),
                    ("simulation.dt", "10.0"),
                    ("climate.phases.0.duration_h", "0.1"),
                    ("climate.phases.1.duration_h", "0.05"),
                    ("materials.lime_plaster.theta_i", "0.02"),
                ],
            ),
            0,
        )
        .unwrap();
        let mut evaporated = false;
        for _ in 0..120 {
            sim.step();
            let w = &sim.state.water;
            let scale = (w.initial_l + w.rain_in_l).max(1e-30);
            let r = sim.water_residual_l();
            assert!(r.abs() <= 1e-9 * scale, "{mode}: residual {r} of {scale}");
            evaporated |= w.evaporated_l > 0.0;
        }
        assert!(sim.water_held_l() > sim.state.water.initial_l, "{mode}");
        assert!(evaporated, "{mode}: dry phases dry the surface");
    }
}

/// Results are bit-identical on 1 and 2 threads (the digest includes particle state).
#[test]
fn water_identical_on_1_and_2_threads() {
    for mode in ["particles", "diffusion"] {
        let t = format!("\"{mode}\"");
        let s = scene(
            "small-wall",
            &[("simulation.transport", &t), ("simulation.dt", "10.0")],
        );
        let mut a = Simulation::new(s.clone(), 1).unwrap();
        let mut b = Simulation::new(s, 2).unwrap();
        for _ in 0..40 {
            a.step();
            b.step();
        }
        assert!(a.water_held_l() > 0.0);
        assert_eq!(a.digest(), b.digest(), "{mode}");
        assert_eq!(a.state.particles, b.state.particles);
    }
}

/// Eq. 6 oriented: the absorption probability falls as the voxel fills and is zero when it
/// is saturated, for every candidate and every material's fitted curve.
#[test]
fn saturated_voxels_never_absorb() {
    let mut curves = deepweather_core::calibrate::candidate_curves();
    curves.push(derive(&default_params(MaterialId::Brick), 0.005).walk.curve);
    for c in curves {
        assert_eq!(c.eval(1.0), 0.0, "{c:?}");
        assert!((c.eval(0.0) - 1.0).abs() < 1e-12, "{c:?}");
        let t = c.table();
        assert_eq!(*t.last().unwrap(), 0.0);
        assert!(t.windows(2).all(|w| w[1] <= w[0]), "{c:?} not decreasing");
    }
    let _ = AbsorptionCurve::Power { m: 1.0, n: 5.0 };
}

/// ISO 15927-3 driving rain: I = (2/9)·U·R^(8/9)·cos θ; a direction vector gives R·d_z/|d_y|.
#[test]
fn driving_rain_follows_iso_15927_3() {
    let rain = RainParams::default();
    let ph = PhaseParams {
        rain_mm_h: 5.0,
        wind_speed_m_s: 8.0,
        wind_angle_deg: 30.0,
        ..Default::default()
    };
    let f = face_rain(&ph, &rain);
    let want = 2.0 / 9.0 * 8.0 * 5.0f64.powf(8.0 / 9.0) * 30f64.to_radians().cos();
    assert!((f.intensity_mm_h - want).abs() < 1e-12);
    assert!(f.direction[2] > 0.0 && f.direction[1] < 0.0);
    let behind = PhaseParams {
        wind_angle_deg: 90.0,
        ..ph.clone()
    };
    assert!(face_rain(&behind, &rain).intensity_mm_h.abs() < 1e-9);
    let vec_rain = PhaseParams {
        rain_mm_h: 10.0,
        rain_direction: [0.0, -1.0, 1.0],
        ..Default::default()
    };
    assert!((face_rain(&vec_rain, &rain).intensity_mm_h - 10.0).abs() < 1e-9);
}

/// A PNG mask shapes the rain area: rain falls only where the mask is white; a missing
/// mask file is a SceneError naming rain.mask.
#[test]
fn rain_mask_png_shapes_the_rain_area() {
    let dir = std::env::temp_dir().join(format!("dw-mask-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mask.png");
    {
        // 4×4 greyscale: left half white, right half black.
        let file = std::fs::File::create(&path).unwrap();
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), 4, 4);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        let px: Vec<u8> = (0..16).map(|i| if i % 4 < 2 { 255 } else { 0 }).collect();
        w.write_image_data(&px).unwrap();
    }
    let mut s = scene("small-wall", &[]);
    s.rain.shape = RainShape::Mask;
    s.rain.mask = path.to_string_lossy().into_owned();
    let mut sim = Simulation::new(s.clone(), 1).unwrap();
    let face = s.patch.size[0] * s.patch.size[1];
    assert!((sim.state.moisture.area_m2 - 0.5 * face).abs() < 0.05 * face);
    for _ in 0..20 {
        sim.step();
    }
    let v = &sim.state.voxels;
    let half = s.patch.size[0] / 2.0;
    let (mut left, mut right) = (0.0, 0.0);
    for i in 0..v.len() {
        if v.pos[i][0] < half as f32 {
            left += v.saturation[i] as f64;
        } else {
            right += v.saturation[i] as f64;
        }
    }
    assert!(
        left > 0.0 && right < 0.05 * left,
        "left {left} right {right}"
    );

    s.rain.mask = dir.join("missing.png").to_string_lossy().into_owned();
    let err = Simulation::new(s.clone(), 1).err().expect("missing mask");
    assert_eq!(err.path, "rain.mask");
    std::fs::write(dir.join("bad.png"), b"not a png").unwrap();
    s.rain.mask = dir.join("bad.png").to_string_lossy().into_owned();
    let err = Simulation::new(s, 1).err().expect("bad mask");
    assert_eq!(err.path, "rain.mask");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Once plaster has fallen, the material behind it gets the rain: with the plaster layer
/// removed over the whole face, the brick holds the water.
#[test]
fn rain_reaches_material_behind_fallen_plaster() {
    let mut sim = Simulation::new(crack_scene("particles"), 1).unwrap();
    let lat = &mut sim.state.lattice;
    let mut n = 0;
    for kz in lat.margin..lat.margin + 5 {
        for iy in 0..lat.ny {
            for ix in 0..lat.nx {
                let c = lat.index(ix, iy, kz);
                let v = lat.occupancy[c];
                sim.state.voxels.flags[v as usize] |= FALLEN;
                lat.occupancy[c] = EMPTY;
                n += 1;
            }
        }
    }
    sim.state.events.fallen_voxels += n;
    mark_exposed(&sim.state.lattice, &mut sim.state.voxels);
    for _ in 0..10 {
        sim.step();
    }
    let brick = brick_water_l(&sim);
    assert!(brick > 0.5 * sim.state.water.rain_in_l, "brick {brick}");
    assert!(sim.water_residual_l().abs() <= 1e-9 * sim.state.water.rain_in_l);
}

/// A run resumed from a checkpoint continues bit for bit, particles in flight and the
/// continuum's wet region included.
#[test]
fn water_resume_from_checkpoint_is_bit_identical() {
    for mode in ["particles", "diffusion"] {
        let t = format!("\"{mode}\"");
        let s = scene(
            "small-wall",
            &[("simulation.transport", &t), ("simulation.dt", "10.0")],
        );
        let mut full = Simulation::new(s.clone(), 1).unwrap();
        let mut part = Simulation::new(s.clone(), 1).unwrap();
        for _ in 0..30 {
            full.step();
        }
        for _ in 0..12 {
            part.step();
        }
        let bytes = part.checkpoint_bytes();
        let mut resumed = Simulation::from_checkpoint(s, &bytes, "mem", 2).unwrap();
        for _ in 12..30 {
            resumed.step();
        }
        assert_eq!(resumed.digest(), full.digest(), "{mode}");
    }
}

/// Rain soaks through the plaster and saturates the surface of the iron pipe behind it (the
/// precondition of rust, paper §4.3.2), in both transport modes, and no water gets through the
/// iron into the pipe's hollow.
#[test]
fn rain_saturates_iron_pipe_behind_plaster() {
    for mode in ["particles", "diffusion"] {
        let t = format!("\"{mode}\"");
        let mut sim = Simulation::new(
            scene(
                "small-wall",
                &[("simulation.transport", &t), ("simulation.dt", "10.0")],
            ),
            0,
        )
        .unwrap();
        for _ in 0..300 {
            sim.step();
        }
        let v = &sim.state.voxels;
        let iron_sat = (0..v.len())
            .filter(|&i| {
                // Saturated iron rusts (stage 2), so rust counts as iron that was saturated.
                (v.material[i] == MaterialId::Iron as u8 && v.saturation[i] >= 0.999)
                    || v.material[i] == MaterialId::Rust as u8
            })
            .count();
        assert!(iron_sat > 0, "{mode}: no saturated iron");
        let lat = &sim.state.lattice;
        let pipe = sim.layout.pipes[0];
        let hollow_wet = (0..v.len()).any(|i| {
            let c = lat.cell_centre(v.cell[i] as usize);
            let (dy, dz) = (c[1] - pipe.centre[0], c[2] - pipe.centre[1]);
            v.material[i] == MaterialId::Space as u8
                && (dy * dy + dz * dz).sqrt() < pipe.inner_radius - sim.scene.patch.h
                && v.saturation[i] > 0.0
        });
        // Intact iron passes no water; once it has rusted (porous rust, cracks), water may
        // legitimately reach the hollow, so the check applies to an unrusted pipe only.
        let rusted = v.material.contains(&(MaterialId::Rust as u8));
        assert!(
            rusted || !hollow_wet,
            "{mode}: water crossed the intact iron"
        );
    }
}

/// The walks guessed in parallel (2 and 3 threads) are the walks in order: in heavy rain on
/// a small wall many guesses are applied and many come out otherwise at a saturation an
/// earlier particle of the wave changed and are walked again, and the state is the 1-thread
/// state bit for bit.
#[test]
fn guessed_walks_are_the_walks_in_order() {
    let s = scene(
        "small-wall",
        &[
            ("simulation.transport", "\"particles\""),
            ("simulation.dt", "10.0"),
            ("rain.particles_per_s", "2000.0"),
        ],
    );
    let mut a = Simulation::new(s.clone(), 1).unwrap();
    let mut b = Simulation::new(s.clone(), 2).unwrap();
    let mut c = Simulation::new(s, 3).unwrap();
    for _ in 0..20 {
        a.step();
        b.step();
        c.step();
        assert_eq!(a.digest(), b.digest(), "2 threads");
        assert_eq!(a.digest(), c.digest(), "3 threads");
    }
    assert_eq!(a.state.particles, b.state.particles);
    assert_eq!(
        a.state.moisture.guesses,
        Default::default(),
        "1 thread walks in order"
    );
    let g = b.state.moisture.guesses;
    assert!(g.applied > 1000 && g.redone > 10, "{g:?}");
}
