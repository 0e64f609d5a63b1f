//! Determinism (DESIGN §11, issue #9): for every preset, the same scene and seed give a
//! bit-identical state digest after every step on 1 and 2 threads. Each preset is coarsened to
//! about `TARGET_VOXELS` voxels and made to weather at once — frost from the first step with
//! water-filled cavities (ice), and iron kept wet (rust) — so that reactions, expansion,
//! relaxation, breakage, cracks and falls happen within the few steps compared wherever the
//! preset has iron or cavities; rain keeps the water stage busy in all of them.
//! `tests/test_determinism.py` checks the same across separate `deepweather run` processes.
//! The solver's narrower vector builds (SSE2, AVX2 without AVX-512) give the same digests as
//! the one the CPU runs by default.

use deepweather_core::material::MaterialId;
use deepweather_core::springs::Isa;
use deepweather_core::stats::STAGES;
use deepweather_core::voxel::FROST_DAMAGED;
use deepweather_core::{Scene, Simulation, PRESETS};

/// Voxels to coarsen each preset to (as close as its inserts allow).
const TARGET_VOXELS: f64 = 15_000.0;
/// Steps compared.
const STEPS: usize = 6;
/// Overrides that make any preset weather at once.
const WEATHER: [(&str, &str); 2] = [
    ("materials.space.theta_i", "1.0"),
    ("climate.phases.0.temperature_c", "-5"),
];

/// Preset `text` coarsened to about `TARGET_VOXELS` voxels, weathering at once.
fn small(text: &str) -> Scene {
    let base = Scene::from_toml_str(text, &[]).expect("preset");
    let [x, y, z] = base.patch.size;
    let mut h = base.patch.h.max((x * y * z / TARGET_VOXELS).cbrt());
    loop {
        let mut o: Vec<(String, String)> = vec![("patch.h".into(), format!("{h:.4}"))];
        o.extend(WEATHER.iter().map(|(k, v)| (k.to_string(), v.to_string())));
        match Scene::from_toml_str(text, &o) {
            Ok(s) => return s,
            // Too coarse for a layer, brick or pipe wall: a finer lattice.
            Err(_) if h > base.patch.h => h = (h * 0.85).max(base.patch.h),
            Err(e) => panic!("{e}"),
        }
    }
}

/// Keeps iron and rust saturated (a leak), so that rust keeps growing.
fn wet_iron(s: &mut Simulation) {
    let v = &mut s.state.voxels;
    for i in 0..v.len() {
        if v.material[i] == MaterialId::Iron as u8 || v.material[i] == MaterialId::Rust as u8 {
            v.saturation[i] = 1.0;
        }
    }
}

#[test]
fn every_preset_same_digest_every_step_on_one_and_two_threads() {
    for (name, text) in PRESETS {
        let scene = small(text);
        let run = |threads, isa| {
            let mut s = Simulation::new(scene.clone(), threads).expect("sim");
            s.state.solver.isa_limit = isa;
            let mut digests = vec![s.digest()];
            for _ in 0..STEPS {
                wet_iron(&mut s);
                s.step();
                digests.push(s.digest());
            }
            (digests, s)
        };
        let (d1, s1) = run(1, None);
        let (d2, s2) = run(2, None);
        assert_eq!(d1, d2, "{name}: digests per step on 1 and 2 threads");
        // Each narrower vector build of the solver's sweep than the CPU's widest gives the
        // same bits.
        for isa in [Isa::Sse2, Isa::Avx2] {
            if isa < Isa::detect() {
                let (d, _) = run(2, Some(isa));
                assert_eq!(d, d1, "{name}: digests per step with the {isa:?} sweep");
            }
        }
        assert!(
            d1.windows(2).all(|w| w[0] != w[1]),
            "{name}: the state changes every step"
        );
        let v = &s1.state.voxels;
        let swelling = v.material.iter().any(|&m| {
            m == MaterialId::Rust as u8 || m == MaterialId::Ice as u8 || m == MaterialId::Iron as u8
        });
        if swelling {
            assert!(
                s1.state.events.springs_broken > 0 && !s1.state.cracks.points.is_empty(),
                "{name}: the mechanics ran"
            );
        }
        assert!(s1.state.water.rain_in_l > 0.0, "{name}: rain fell");
        assert!(s1.numerical_error().is_none() && s2.numerical_error().is_none());
        println!(
            "{name}: {} voxels, {} springs broken, {} crack points, {} fallen, digest {:016x}",
            v.len(),
            s1.state.events.springs_broken,
            s1.state.cracks.points.len(),
            s1.state.events.fallen_voxels,
            d1[STEPS]
        );
    }
}

/// The breakage stage reads what a spring's stiffness and strength depend on at its ends
/// (material, frost damage, piece) from the keys this step's springs stage built
/// (`SolverState::pair_keys`), and from the voxels' arrays where there are none: the same
/// springs break either way, in every preset, at every step compared.
#[test]
fn breakage_breaks_the_same_springs_from_the_keys_as_from_the_arrays() {
    let stage = |name| STAGES.iter().position(|&s| s == name).expect("a stage");
    let (springs, breakage) = (stage("springs"), stage("breakage"));
    let (mut compared, mut frost) = (0u64, false);
    for (name, text) in PRESETS {
        let mut s = Simulation::new(small(text), 2).expect("sim");
        // Frost damage (which a few steps do not make) on every third voxel, and pieces cut
        // across the materials (voxels of one material in different pieces meet across an
        // interface): the springs take every kind of pair value.
        let v = &mut s.state.voxels;
        for f in v.flags.iter_mut().step_by(3) {
            *f |= FROST_DAMAGED;
        }
        for (i, p) in v.piece.iter_mut().enumerate() {
            *p = 1 + (i / 2 % 3) as u32;
        }
        for step in 0..STEPS {
            wet_iron(&mut s);
            let start = s.state.clone();
            for i in 0..=springs {
                s.run_stage(i);
            }
            assert!(
                s.state.solver.touched.is_empty()
                    || s.state
                        .solver
                        .pair_keys(step as u64, s.state.voxels.len())
                        .is_some(),
                "{name}: the springs stage of step {step} left its keys"
            );
            let mut arrays = s.state.clone();
            arrays.solver.key_step = None;
            s.run_stage(breakage);
            let (with_keys, broken) = (s.digest(), s.state.events.broken_this_step);
            let v = &arrays.voxels;
            for &t in &arrays.solver.touched {
                frost |= v.flags[t as usize] & FROST_DAMAGED != 0;
            }
            compared += broken - arrays.solver.debonded;
            s.state = arrays;
            s.run_stage(breakage);
            assert_eq!(
                s.digest(),
                with_keys,
                "{name}, step {step}: the springs broken"
            );
            assert_eq!(
                s.state.events.broken_this_step, broken,
                "{name}, step {step}"
            );
            // On from the step's start as a run goes.
            s.state = start;
            s.step();
        }
    }
    assert!(compared > 0 && frost, "breaks {compared}, frost {frost}");
}
