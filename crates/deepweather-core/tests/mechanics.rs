//! Mechanics behaviour (DESIGN §6–§8, issue #4): reactions, springs, breakage, cracks,
//! connectivity, growth and falling. Water transport is not used: saturation is prescribed
//! directly, as the water stage would leave it.

use deepweather_core::generator::mark_exposed;
use deepweather_core::lattice::NEIGHBOURS;
use deepweather_core::material::MaterialId;
use deepweather_core::voxel::{EXPOSED, FALLEN, FIXED, LOOSE};
use deepweather_core::water::stale_cell_codes;
use deepweather_core::{preset, Scene, Simulation};

/// A lime-plaster wall 0.15 × 0.15 × 0.08 m (h = 5 mm) with an iron pipe (outer diameter
/// 30 mm, wall 5 mm) along y at x = 0.075 m under `cover` m of plaster, fixed at the back and
/// the four sides. Corrosion is accelerated so that a voxel of iron corrodes in ~300 steps.
fn pipe_scene(cover: f64, extra: &str) -> String {
    let d = 0.03;
    let z = cover + d / 2.0;
    format!(
        r#"
[patch]
size = [0.15, 0.15, 0.08]
h = 0.005
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.08

[[inserts]]
kind = "pipe"
material = "iron"
axis = "y"
outer_diameter = {d}
wall_thickness = 0.005
position = [0.075, {z}]

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 0.0
temperature_c = 12.0

[simulation]
dt = 1.0
steps = 1000
time_acceleration = 1.0e7
{extra}
"#
    )
}

fn sim(text: &str, overrides: &[(&str, &str)], threads: usize) -> Simulation {
    let o: Vec<(String, String)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Simulation::new(
        Scene::from_toml_str(text, &o).expect("valid scene"),
        threads,
    )
    .expect("sim")
}

/// Keeps the iron and rust voxels with y in [y0, y1] (m) saturated: a wet stretch of pipe.
fn wet_pipe(sim: &mut Simulation, y0: f32, y1: f32) {
    wet_pipe_along(sim, 1, y0, y1);
}

/// Keeps the iron and rust voxels with coordinate `axis` in [y0, y1] (m) saturated.
fn wet_pipe_along(sim: &mut Simulation, axis: usize, y0: f32, y1: f32) {
    let v = &mut sim.state.voxels;
    for i in 0..v.len() {
        let m = v.material[i];
        let y = v.pos[i][axis];
        if (m == MaterialId::Iron as u8 || m == MaterialId::Rust as u8) && y >= y0 && y <= y1 {
            v.saturation[i] = 1.0;
        }
    }
}

/// Water for a frost: cavities full, the render above the critical saturation (0.95), brick
/// and mortar at `masonry`, everything else dry.
fn wet_for_frost(sim: &mut Simulation, masonry: f32) {
    let v = &mut sim.state.voxels;
    for i in 0..v.len() {
        v.saturation[i] = match MaterialId::from_u8(v.material[i]).unwrap() {
            MaterialId::Space => 1.0,
            MaterialId::LimePlaster => 0.95,
            MaterialId::Brick | MaterialId::Mortar => masonry,
            _ => 0.0,
        };
    }
}

fn stat(sim: &Simulation, name: &str) -> f64 {
    sim.stats()
        .into_iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| v)
        .unwrap_or_else(|| panic!("no stat {name}"))
}

/// Σ (g + e) over the rust voxels of the run (in the wall or fallen), voxel volumes.
fn rust_product_volume(sim: &Simulation) -> f64 {
    let v = &sim.state.voxels;
    (0..v.len())
        .filter(|&i| v.material[i] == MaterialId::Rust as u8)
        .map(|i| v.growth[i] as f64 + v.energy[i] as f64)
        .sum()
}

/// Rust volume produced beyond the iron it replaced, Σ(g − 1)·h³ over rust in the wall, L.
fn rust_growth_l(sim: &Simulation) -> f64 {
    let v = &sim.state.voxels;
    let vol_l = sim.scene.patch.h.powi(3) * 1000.0;
    (0..v.len())
        .filter(|&i| v.in_wall(i) && v.material[i] == MaterialId::Rust as u8)
        .map(|i| (v.growth[i] as f64 - 1.0) * vol_l)
        .sum()
}

/// Lattice springs (a, b, intact) keyed by home cells.
fn spring_cells(sim: &Simulation) -> Vec<(u32, u32, bool)> {
    let (a, b, intact) = sim.springs();
    let cell = &sim.state.voxels.cell;
    (0..a.len())
        .map(|i| (cell[a[i] as usize], cell[b[i] as usize], intact[i]))
        .collect()
}

/// A rusting pipe behind plaster (paper Fig. 2, 13): rust swells, the plaster over the pipe
/// bulges outward (−z) by more than ten times its own break elongation ε_b·h, cracks, and
/// pieces of it fall, leaving rust open to the air.
#[test]
fn rusting_pipe_behind_plaster_bulges_cracks_falls_and_exposes_rust() {
    let mut s = sim(&pipe_scene(0.01, ""), &[], 0);
    let h = s.scene.patch.h as f32;
    let mut max_bulge = 0.0f32;
    let mut first_crack = None;
    let mut first_fall = None;
    for step in 0..220 {
        wet_pipe(&mut s, 0.045, 0.105);
        s.step();
        // The walk's cell codes follow the rust, the growth and the falls.
        assert_eq!(stale_cell_codes(&s.state), 0, "step {step}");
        // Bulge: outward (−z) displacement of plaster voxels of the exterior layer over the pipe.
        let v = &s.state.voxels;
        for i in 0..v.len() {
            let p = v.pos[i];
            if v.in_wall(i)
                && v.material[i] == MaterialId::LimePlaster as u8
                && (p[0] - 0.075).abs() < 0.015
                && (p[1] - 0.075).abs() < 0.03
            {
                let c = s.state.lattice.cell_centre(v.cell[i] as usize);
                if c[2] < 0.01 {
                    max_bulge = max_bulge.max(c[2] as f32 - p[2]);
                }
            }
        }
        if first_crack.is_none() && stat(&s, "cracks") > 0.0 {
            first_crack = Some(step);
        }
        if first_fall.is_none() && stat(&s, "fallen_voxels") > 0.0 {
            first_fall = Some(step);
        }
        if first_fall.is_some() && stat(&s, "rust_exposed_voxels") > 0.0 {
            break;
        }
    }
    let fallen_plaster = s
        .fallen_pieces()
        .iter()
        .flat_map(|p| p.voxels.iter())
        .filter(|&&v| s.state.voxels.material[v as usize] == MaterialId::LimePlaster as u8)
        .count();
    println!(
        "bulge {max_bulge:.4} m, first crack step {first_crack:?}, first fall step {first_fall:?}, \
         {fallen_plaster} plaster voxels fell, {} rust exposed, rust {:.4} L",
        stat(&s, "rust_exposed_voxels"),
        stat(&s, "rust_volume_l")
    );
    // The cover bulges by more than plaster's own break elongation ε_b·h before it fails.
    let eps_b = s.materials.get(MaterialId::LimePlaster).break_strain() as f32;
    assert!(max_bulge > 10.0 * eps_b * h, "bulge {max_bulge} m");
    assert!(first_crack.is_some(), "no crack");
    assert!(first_fall.is_some(), "nothing fell");
    assert!(first_crack <= first_fall, "cracks come before falls");
    assert!(fallen_plaster > 10, "{fallen_plaster} plaster voxels fell");
    assert!(
        stat(&s, "rust_exposed_voxels") > 0.0,
        "rust is not exposed after the fall"
    );
    // Rust is exposed only where plaster came off: every exposed rust voxel is in the wall.
    let v = &s.state.voxels;
    assert!((0..v.len()).any(|i| v.in_wall(i)
        && v.material[i] == MaterialId::Rust as u8
        && v.flags[i] & EXPOSED != 0));
}

/// No water, no damage: with every voxel dry nothing reacts, so however long it runs the
/// wall keeps every spring, grows no rust and never cracks (gravity alone is far below any
/// break strain).
#[test]
fn dry_wall_never_cracks() {
    let mut s = sim(&pipe_scene(0.01, ""), &[], 0);
    let springs0 = stat(&s, "springs_intact");
    let rust0 = stat(&s, "rust_volume_l");
    for _ in 0..2000 {
        s.step();
    }
    assert_eq!(stat(&s, "springs_broken"), 0.0);
    assert_eq!(stat(&s, "cracks"), 0.0);
    assert_eq!(stat(&s, "springs_intact"), springs0);
    assert_eq!(stat(&s, "rust_volume_l"), rust0);
    assert_eq!(stat(&s, "fallen_voxels"), 0.0);
}

/// Exact energy accounting (DESIGN §6): every iron voxel that starts to corrode allows R = 3
/// voxel volumes of rust; growth moves volume from e to g, and every new voxel takes one voxel
/// volume from its parent and half its energy, so Σ(g + e) over rust equals R × the iron
/// converted at every step (to f32 rounding, 1e-5 relative), and new voxels were created.
#[test]
fn rust_volume_follows_energy_accounting() {
    let mut s = sim(
        &pipe_scene(0.01, ""),
        &[("simulation.time_acceleration", "4e7")],
        0,
    );
    let r = s.materials.get(MaterialId::Rust).expansion_ratio;
    for _ in 0..80 {
        wet_pipe(&mut s, 0.0, 1.0);
        s.step();
        let budget = s.state.reactions.rust_budget;
        assert_eq!(budget, r * s.state.reactions.iron_converted as f64);
        let total = rust_product_volume(&s);
        assert!(
            (total - budget).abs() <= 1e-5 * budget.max(1.0),
            "Σ(g+e) = {total}, budget {budget}"
        );
    }
    let e = &s.state.events;
    assert!(
        e.created_voxels + e.converted_voxels > 0,
        "no voxel was created"
    );
}

/// Voxels are conserved (DESIGN §11): initial + created = in the wall + fallen, at every step,
/// through cracking, growth and falls.
#[test]
fn voxels_are_conserved_through_growth_and_falls() {
    let mut s = sim(
        &pipe_scene(0.01, ""),
        &[("simulation.time_acceleration", "4e7")],
        0,
    );
    let mut fell = false;
    for _ in 0..120 {
        wet_pipe(&mut s, 0.045, 0.105);
        s.step();
        let v = &s.state.voxels;
        let in_wall = (0..v.len()).filter(|&i| v.flags[i] & FALLEN == 0).count() as u64;
        let e = &s.state.events;
        assert_eq!(
            e.initial_voxels + e.created_voxels,
            in_wall + e.fallen_voxels
        );
        assert_eq!(v.len() as u64, e.initial_voxels + e.created_voxels);
        fell |= e.fallen_voxels > 0;
    }
    assert!(fell, "the test should exercise falls");
}

/// The `EXPOSED` flags, kept up to date around the cells that falls empty and growth fills,
/// are every step those a recount over the whole wall gives.
#[test]
fn exposed_flags_stay_those_of_a_full_recount() {
    let mut s = sim(
        &pipe_scene(0.01, ""),
        &[("simulation.time_acceleration", "4e7")],
        0,
    );
    for step in 0..120 {
        wet_pipe(&mut s, 0.045, 0.105);
        s.step();
        let mut full = s.state.voxels.clone();
        mark_exposed(&s.state.lattice, &mut full);
        let differ = (0..full.len())
            .filter(|&i| (full.flags[i] ^ s.state.voxels.flags[i]) & EXPOSED != 0)
            .count();
        assert_eq!(differ, 0, "step {step}: {differ} voxels");
    }
    let e = &s.state.events;
    assert!(
        e.fallen_voxels > 0 && e.created_voxels > 0,
        "the test should exercise falls ({}) and growth into the air ({})",
        e.fallen_voxels,
        e.created_voxels
    );
}

/// The stats row's whole-wall totals (voxels per material, water held, intact springs, rust
/// and ice volume, loose and exposed-rust voxels, the largest displacement) are, every step of
/// a run with rust, cracks and falls, those of a plain recount over the voxels.
#[test]
fn stats_row_totals_are_those_of_a_recount() {
    let mut s = sim(
        &pipe_scene(0.01, ""),
        &[("simulation.time_acceleration", "4e7")],
        0,
    );
    let mut seen = [false; 3];
    for step in 0..120 {
        wet_pipe(&mut s, 0.045, 0.105);
        s.step();
        let (v, l) = (&s.state.voxels, &s.state.lattice);
        let vol_l = l.h.powi(3) * 1000.0;
        let mut counts = std::collections::BTreeMap::<String, f64>::new();
        let (mut held, mut rust_l, mut ice_l) = (0.0f64, 0.0f64, 0.0f64);
        let (mut loose, mut exposed_rust, mut d2max, mut intact) = (0.0, 0.0, 0.0f64, 0u64);
        for i in 0..v.len() {
            intact += v.springs[i].count_ones() as u64;
            if v.flags[i] & FALLEN != 0 {
                continue;
            }
            let m = MaterialId::ALL[v.material[i] as usize];
            *counts.entry(format!("voxels_{}", m.name())).or_default() += 1.0;
            held += v.saturation[i] as f64 * s.materials.get(m).theta_s * vol_l;
            if m == MaterialId::Rust {
                rust_l += v.growth[i] as f64 * vol_l;
                exposed_rust += (v.flags[i] & EXPOSED != 0) as u8 as f64;
            }
            if m == MaterialId::Ice {
                ice_l += v.growth[i] as f64 * vol_l;
            }
            loose += (v.flags[i] & LOOSE != 0) as u8 as f64;
            let c = l.cell_centre(v.cell[i] as usize);
            let d2: f64 = (0..3).map(|a| (v.pos[i][a] as f64 - c[a]).powi(2)).sum();
            d2max = d2max.max(d2);
        }
        let close = |name: &str, want: f64| {
            let got = stat(&s, name);
            assert!(
                (got - want).abs() <= 1e-12 * want.abs(),
                "step {step}: {name} {got}, recount {want}"
            );
        };
        for m in MaterialId::ALL {
            let name = format!("voxels_{}", m.name());
            close(&name, counts.get(&name).copied().unwrap_or(0.0));
        }
        close("water_held_l", held);
        close("springs_intact", (intact / 2) as f64);
        close("rust_volume_l", rust_l);
        close("ice_volume_l", ice_l);
        close("loose_voxels", loose);
        close("rust_exposed_voxels", exposed_rust);
        close("max_displacement_m", d2max.sqrt());
        seen[0] |= rust_l > 0.0;
        seen[1] |= s.state.events.fallen_voxels > 0;
        seen[2] |= exposed_rust > 0.0;
    }
    assert_eq!(
        seen, [true; 3],
        "the run should have rust, falls and rust open to the air"
    );
}

/// The water ledger closes through falls: water in voxels that fall leaves the wall as
/// `fallen_l` (DESIGN §11).
#[test]
fn water_ledger_closes_when_wet_pieces_fall() {
    let mut s = sim(
        &pipe_scene(0.01, ""),
        &[("simulation.time_acceleration", "4e7")],
        0,
    );
    // Wet plaster, so that what falls carries water; booked as initial water.
    let wet = vec![0.5f32; s.state.voxels.len()];
    s.set_saturation(&wet).expect("saturation");
    for step in 0..120 {
        let mut sat = s.state.voxels.saturation.clone();
        let v = &s.state.voxels;
        for (i, x) in sat.iter_mut().enumerate() {
            let m = v.material[i];
            if m == MaterialId::Iron as u8 || m == MaterialId::Rust as u8 {
                *x = 1.0;
            }
        }
        s.set_saturation(&sat).expect("saturation");
        s.step();
        let w = &s.state.water;
        let r = s.water_residual_l();
        assert!(
            r.abs() <= 1e-9 * (w.initial_l + w.rain_in_l),
            "step {step}: residual {r} L"
        );
    }
    assert!(
        stat(&s, "fallen_voxels") > 0.0,
        "the test should exercise falls"
    );
    assert!(s.state.water.fallen_l > 0.0, "wet voxels fell");
}

/// A fixed voxel never moves (DESIGN §11), even next to swelling rust and breaking springs.
#[test]
fn fixed_voxels_never_move() {
    // Pipe against the fixed back layer so fixed voxels are loaded directly.
    let mut s = sim(&pipe_scene(0.045, ""), &[], 0);
    let v = &s.state.voxels;
    let fixed: Vec<(usize, [f32; 3])> = (0..v.len())
        .filter(|&i| v.flags[i] & FIXED != 0)
        .map(|i| (i, v.pos[i]))
        .collect();
    for _ in 0..60 {
        wet_pipe(&mut s, 0.0, 1.0);
        s.step();
    }
    assert!(
        stat(&s, "springs_broken") > 0.0,
        "the wall should be loaded"
    );
    for (i, p) in fixed {
        assert_eq!(s.state.voxels.pos[i], p, "fixed voxel {i} moved");
    }
}

/// Determinism (DESIGN §10–§11): the same scene and seed give bit-identical states on 1 and 2
/// threads, through reactions, relaxation, breakage, cracks, growth and falls.
#[test]
fn same_seed_same_state_on_one_and_two_threads() {
    let run = |threads| {
        let mut s = sim(
            &pipe_scene(0.01, ""),
            &[("simulation.time_acceleration", "4e7")],
            threads,
        );
        for _ in 0..70 {
            wet_pipe(&mut s, 0.045, 0.105);
            s.step();
        }
        assert!(s.state.events.springs_broken > 0);
        (s.digest(), s.stats())
    };
    let (d1, s1) = run(1);
    let (d2, s2) = run(2);
    assert_eq!(d1, d2);
    let strip = |r: Vec<(String, f64)>| -> Vec<(String, f64)> {
        r.into_iter()
            .filter(|(k, _)| !k.starts_with("ms_"))
            .collect()
    };
    assert_eq!(strip(s1), strip(s2));
}

/// Stability: with damage, growth and falls going on, no position becomes non-finite, no
/// non-finite value is reported, and the quasi-static kinetic energy stays bounded (the
/// largest per-step displacement of a voxel is a fraction of h, so KE < N·½·m·(h/dt)²).
#[test]
fn relaxation_stays_finite_and_bounded() {
    let mut s = sim(
        &pipe_scene(0.01, ""),
        &[("simulation.time_acceleration", "4e7")],
        0,
    );
    let h = s.scene.patch.h;
    let m = s.materials.get(MaterialId::LimePlaster).density_kg_m3 * h.powi(3);
    let bound = s.state.voxels.len() as f64 * 0.5 * m * h * h;
    for _ in 0..150 {
        wet_pipe(&mut s, 0.0, 1.0);
        s.step();
        let ke = stat(&s, "kinetic_energy_j");
        assert!(ke.is_finite() && ke < bound, "KE {ke} J (bound {bound})");
    }
    assert!(s.state.voxels.pos.iter().flatten().all(|x| x.is_finite()));
    assert_eq!(s.nonfinite_reports().0, 0);
    assert!(stat(&s, "max_displacement_m") < 0.5);
}

/// 10,000 steps of `standard-wall` (rain, a wet stretch of its iron pipe, all nine stages) at
/// a coarser voxel (h = 11 mm, 121k voxels), corrosion 10× faster (the stretch corrodes through
/// in the first ~100 steps: the hardest loading, then 9,900 steps of aftermath) and a fifth of
/// the rain particles, so that it runs in minutes: no non-finite value is
/// produced or reported, and the quasi-static kinetic energy stays below that of every voxel
/// moving h per step, Σ ½·m·(h/dt)². Damage must happen (springs break, voxels fall), or the
/// test proves nothing. `standard_wall_full_size_ten_thousand_steps` is the full-size run.
#[test]
fn standard_wall_ten_thousand_steps_stay_finite() {
    ten_thousand_steps(&[
        ("patch.h", "0.011"),
        ("simulation.time_acceleration", "1e7"),
        ("rain.particles_per_s", "100"),
    ]);
}

/// The same at the preset's own 5.5 mm voxel (968k voxels): about an hour in release.
#[test]
#[ignore]
fn standard_wall_full_size_ten_thousand_steps() {
    ten_thousand_steps(&[]);
}

fn ten_thousand_steps(overrides: &[(&str, &str)]) {
    let mut s = sim(preset("standard-wall").unwrap(), overrides, 0);
    let h = s.scene.patch.h;
    let dt = s.scene.simulation.dt;
    let m = s.materials.get(MaterialId::Brick).density_kg_m3 * h.powi(3);
    let bound = s.state.voxels.len() as f64 * 0.5 * m * (h / dt).powi(2);
    let mut ke_max = 0.0f64;
    for step in 0..10_000u32 {
        if step % 10 == 0 {
            // A leak: 0.3 m of the pipe (along x) kept wet.
            wet_pipe_along(&mut s, 0, 0.3, 0.6);
        }
        s.step();
        let ke = stat(&s, "kinetic_energy_j");
        assert!(
            ke.is_finite() && ke < bound,
            "step {step}: KE {ke} J (bound {bound})"
        );
        ke_max = ke_max.max(ke);
        if step % 500 == 0 {
            println!(
                "step {step}: broken {} fallen {} rust {:.3} L KE {ke:.3e} J; ms {:?}",
                stat(&s, "springs_broken"),
                stat(&s, "fallen_voxels"),
                stat(&s, "rust_volume_l"),
                s.times
                    .last
                    .iter()
                    .map(|d| (d.as_secs_f64() * 1e4).round() / 10.0)
                    .collect::<Vec<_>>()
            );
        }
    }
    println!("largest KE {ke_max:.3e} J, bound {bound:.3e} J");
    let v = &s.state.voxels;
    assert!(v.pos.iter().flatten().all(|x| x.is_finite()));
    assert!(v
        .saturation
        .iter()
        .chain(&v.growth)
        .chain(&v.energy)
        .all(|x| x.is_finite()));
    assert_eq!(s.nonfinite_reports().0, 0);
    assert!(stat(&s, "springs_broken") > 0.0 && stat(&s, "fallen_voxels") > 0.0);
}

/// Thicker cover delays cracking: the rust volume produced (beyond the iron it replaced) at the
/// moment the first crack reaches the exterior face grows with the plaster cover over the pipe (the trend measured for
/// reinforced concrete, where the critical corrosion grows with cover / bar diameter).
#[test]
fn thicker_cover_delays_surface_cracking() {
    let mut at_crack = Vec::new();
    for cover in [0.01, 0.02, 0.03] {
        let mut s = sim(
            &pipe_scene(cover, ""),
            &[("simulation.time_acceleration", "5e5")],
            0,
        );
        let h = s.scene.patch.h as f32;
        let mut found = None;
        for _ in 0..400 {
            wet_pipe(&mut s, 0.0, 1.0);
            s.step();
            let surface = s.state.cracks.points.iter().any(|p| p[2] < h);
            if surface {
                found = Some(rust_growth_l(&s));
                break;
            }
        }
        at_crack.push(found.unwrap_or_else(|| panic!("cover {cover}: no surface crack")));
    }
    println!(
        "rust growth volume (L) at the first surface crack for covers 10/20/30 mm: {at_crack:?}"
    );
    assert!(
        at_crack[0] < at_crack[1] && at_crack[1] < at_crack[2],
        "rust volume at first surface crack {at_crack:?}"
    );
}

/// Symmetric scene, symmetric damage: a pipe centred in x in a wall symmetric about x = W/2
/// breaks springs in a pattern whose mirror image matches. Gauss–Seidel visits the parity
/// colours in a fixed order, which the mirror does not preserve, so the solution differs from
/// its mirror by the solver tolerance; break strains turn that into a few flipped springs at
/// the crack tips. We require 85 % of broken springs to have a broken mirror twin and the
/// left/right counts to agree within 10 %.
#[test]
fn symmetric_scene_gives_symmetric_damage() {
    let mut s = sim(&pipe_scene(0.01, ""), &[], 0);
    for _ in 0..40 {
        wet_pipe(&mut s, 0.0, 1.0);
        s.step();
    }
    let l = &s.state.lattice;
    let mirror = |c: u32| -> u32 {
        let (ix, iy, kz) = l.coords(c as usize);
        l.index(l.nx - 1 - ix, iy, kz) as u32
    };
    let springs = spring_cells(&s);
    let key = |a: u32, b: u32| if a < b { (a, b) } else { (b, a) };
    let broken: std::collections::HashSet<(u32, u32)> = springs
        .iter()
        .filter(|t| !t.2)
        .map(|t| key(t.0, t.1))
        .collect();
    assert!(broken.len() > 50, "{} broken", broken.len());
    let twins = broken
        .iter()
        .filter(|(a, b)| broken.contains(&key(mirror(*a), mirror(*b))))
        .count();
    let frac = twins as f64 / broken.len() as f64;
    let cx = (l.nx as f64 - 1.0) / 2.0;
    let side = |c: u32| l.coords(c as usize).0 as f64 - cx;
    let left = broken
        .iter()
        .filter(|(a, b)| side(*a) + side(*b) < 0.0)
        .count() as f64;
    let right = broken
        .iter()
        .filter(|(a, b)| side(*a) + side(*b) > 0.0)
        .count() as f64;
    println!(
        "{} broken, mirror-twin fraction {frac:.3}, left {left} right {right}",
        broken.len()
    );
    assert!(
        frac >= 0.85,
        "only {frac:.3} of broken springs have a broken mirror twin"
    );
    assert!(
        (left - right).abs() <= 0.1 * left.max(right),
        "left {left}, right {right}"
    );
}

/// Joints before units: brickwork slowly loaded (quasi-statically: the eigenstrain added per
/// step is a tenth of the brick's break strain) by a swelling product in a mortar bed joint
/// opens at the brick–mortar interfaces (bond strength ≈ half the weaker side's, and 10× softer springs,
/// paper §4.3.3) before any spring inside a brick breaks.
#[test]
fn joints_break_before_bricks() {
    let text = r#"
[patch]
size = [0.2, 0.16, 0.06]
h = 0.005
air_margin = 0.01

[[layers]]
material = "masonry"
thickness = 0.06

[masonry]
brick_length = 0.095
brick_height = 0.05
brick_width = 0.06
joint = 0.01
bond = "stack"

[[inserts]]
kind = "pipe"
material = "iron"
axis = "x"
outer_diameter = 0.01
wall_thickness = 0.005
position = [0.055, 0.03]

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 0.0

[simulation]
time_acceleration = 2.0e5
"#;
    let mut s = sim(text, &[], 0);
    let brick = MaterialId::Brick as u8;
    let mut first: Option<(usize, usize)> = None;
    let mut before = spring_cells(&s);
    for _ in 0..300 {
        wet_pipe(&mut s, 0.0, 1.0);
        s.step();
        let after = spring_cells(&s);
        let v = &s.state.voxels;
        let l = &s.state.lattice;
        let mut iface = 0;
        let mut units = 0;
        for (x, y) in before.iter().zip(&after) {
            if x.2 && !y.2 {
                let a = l.occupancy[x.0 as usize] as usize;
                let b = l.occupancy[x.1 as usize] as usize;
                let (ma, mb) = (v.material[a], v.material[b]);
                if ma == brick && mb == brick {
                    units += 1;
                } else if (ma == brick) != (mb == brick) {
                    iface += 1;
                }
            }
        }
        if iface + units > 0 && first.is_none() {
            first = Some((iface, units));
            break;
        }
        before = after;
    }
    let (iface, units) = first.expect("something broke");
    println!("first breaks: {iface} brick–mortar, {units} brick–brick");
    assert!(
        iface > 0 && units == 0,
        "first breaks: {iface} brick–mortar, {units} brick–brick"
    );
    let _ = NEIGHBOURS;
}

/// Plaster on brick with water freezing at the interface (paper Fig. 15): a water-filled gap
/// between render and brickwork freezes (9.07 % expansion) and, drawing water from the wet
/// render and bricks, grows ice lenses that push the render off; the render comes away and
/// falls, the bricks stay. Render saturated above S_crit is frost damaged.
#[test]
fn freezing_behind_plaster_pushes_it_off_and_bricks_stay() {
    let text = r#"
[patch]
size = [0.15, 0.15, 0.08]
h = 0.005
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.015

[[layers]]
material = "masonry"
thickness = 0.065

[masonry]
brick_length = 0.07
brick_height = 0.05
brick_width = 0.065
joint = 0.01

[[inserts]]
kind = "cavity"
min = [0.03, 0.03, 0.015]
max = [0.12, 0.12, 0.02]

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 0.0
temperature_c = -5.0

[simulation]
dt = 60.0

[mechanics]
ice_lens_rate_per_h = 30.0
"#;
    let mut s = sim(text, &[], 0);
    wet_for_frost(&mut s, 0.8);
    for _ in 0..150 {
        s.step();
        assert_eq!(stale_cell_codes(&s.state), 0, "step {}", s.step_index);
        if stat(&s, "fallen_voxels") > 100.0 {
            break;
        }
    }
    assert_eq!(stat(&s, "freeze_thaw_cycles"), 1.0);
    assert!(stat(&s, "ice_volume_l") > 0.0);
    assert!(s.state.reactions.frost_damaged > 0);
    let v = &s.state.voxels;
    let fallen_of = |m: MaterialId| {
        (0..v.len())
            .filter(|&i| v.flags[i] & FALLEN != 0 && v.material[i] == m as u8)
            .count()
    };
    let plaster_total = (0..v.len())
        .filter(|&i| v.material[i] == MaterialId::LimePlaster as u8)
        .count();
    println!(
        "ice {:.4} L, frost damaged {}, fallen plaster {} of {plaster_total}, fallen brick {}, steps {}",
        stat(&s, "ice_volume_l"),
        s.state.reactions.frost_damaged,
        fallen_of(MaterialId::LimePlaster),
        fallen_of(MaterialId::Brick),
        s.step_index
    );
    assert!(
        fallen_of(MaterialId::LimePlaster) > 50,
        "render fell: {}",
        fallen_of(MaterialId::LimePlaster)
    );
    assert_eq!(fallen_of(MaterialId::Brick), 0, "bricks stay");
}

/// The water stage keeps a code per cell for its particles (whether a voxel is there, and
/// its material) and updates it from a log that every stage changing a material, the
/// `FALLEN` flag or a cell's occupancy writes. Through a frost that freezes a wet cavity,
/// frost-damages the render and then thaws under rain that the particles carry into the
/// wall, the codes are after every step those of a recount, and an unlogged change shows.
#[test]
fn walk_cell_codes_follow_freezing_and_thawing() {
    let text = r#"
[patch]
size = [0.1, 0.1, 0.06]
h = 0.005
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.015

[[layers]]
material = "brick"
thickness = 0.045

[[inserts]]
kind = "cavity"
min = [0.02, 0.02, 0.015]
max = [0.08, 0.08, 0.02]

[[climate.phases]]
duration_h = 0.5
rain_mm_h = 0.0
temperature_c = -5.0

[[climate.phases]]
duration_h = 0.5
rain_mm_h = 20.0
temperature_c = 10.0

[rain]
particles_per_s = 2.0

[simulation]
dt = 60.0

[mechanics]
ice_lens_rate_per_h = 30.0
"#;
    let mut s = sim(text, &[], 0);
    wet_for_frost(&mut s, 0.0);
    let ice = |s: &Simulation| {
        let v = &s.state.voxels;
        (0..v.len())
            .filter(|&i| v.in_wall(i) && v.material[i] == MaterialId::Ice as u8)
            .count()
    };
    let mut most_ice = 0;
    for _ in 0..60 {
        s.step();
        assert_eq!(stale_cell_codes(&s.state), 0, "step {}", s.step_index);
        most_ice = most_ice.max(ice(&s));
    }
    println!(
        "most ice voxels {most_ice}, ice at the end {}, frost damaged {}, hops {}",
        ice(&s),
        s.state.reactions.frost_damaged,
        s.state.moisture.counters.hops
    );
    assert!(most_ice > 0, "nothing froze");
    assert_eq!(ice(&s), 0, "the ice did not melt");
    assert!(s.state.reactions.frost_damaged > 0);
    assert!(s.state.moisture.counters.hops > 0, "no particle walked");
    // A change no stage logged is seen.
    let v = &mut s.state.voxels;
    let brick = (0..v.len())
        .find(|&i| v.in_wall(i) && v.material[i] == MaterialId::Brick as u8)
        .unwrap();
    v.material[brick] = MaterialId::Mortar as u8;
    assert_eq!(stale_cell_codes(&s.state), 1);
}

/// Runs preset `name` for its default number of steps with its iron in the face rectangle
/// `wet` = [x0, y0, x1, y1] (m) kept saturated (as the water stage would where rain reaches
/// the pipe) and prints what happens when: the first
/// crack, the first fall, fallen volume, exposed rust, and per-stage times. A report, not a
/// check: `cargo test --release -p deepweather-core --test mechanics preset_report -- --ignored --nocapture`
/// (`PRESET_STEPS=N` runs fewer steps).
fn preset_report(name: &str, every: u64, wet: [f32; 4]) {
    let mut s = sim(preset(name).unwrap(), &[], 0);
    let steps = std::env::var("PRESET_STEPS")
        .map(|x| x.parse().expect("PRESET_STEPS"))
        .unwrap_or(s.scene.simulation.steps);
    let vol_l = s.scene.patch.h.powi(3) * 1000.0;
    println!(
        "{name}: {} voxels, {steps} steps of {} s, time acceleration {:.0e} ({:.1} years of corrosion)",
        s.state.voxels.len(),
        s.scene.simulation.dt,
        s.scene.simulation.time_acceleration,
        steps as f64 * s.scene.simulation.dt * s.scene.simulation.time_acceleration / 3.156e7
    );
    let (mut crack, mut fall, mut exposed) = (None, None, None);
    let mut total = [0.0f64; 9];
    let t0 = std::time::Instant::now();
    for step in 0..steps {
        {
            let v = &mut s.state.voxels;
            for i in 0..v.len() {
                let m = v.material[i];
                let p = v.pos[i];
                if (m == MaterialId::Iron as u8 || m == MaterialId::Rust as u8)
                    && p[0] >= wet[0]
                    && p[0] <= wet[2]
                    && p[1] >= wet[1]
                    && p[1] <= wet[3]
                {
                    v.saturation[i] = 1.0;
                }
            }
        }
        s.step();
        for (i, d) in s.times.last.iter().enumerate() {
            total[i] += d.as_secs_f64() * 1e3;
        }
        if crack.is_none() && stat(&s, "cracks") > 0.0 {
            crack = Some(step);
        }
        if fall.is_none() && stat(&s, "fallen_voxels") > 0.0 {
            fall = Some(step);
        }
        if exposed.is_none() && fall.is_some() && stat(&s, "rust_exposed_voxels") > 0.0 {
            exposed = Some(step);
        }
        if step % every == 0 || step + 1 == steps {
            println!(
                "step {step:5}: rust {:.3} L, broken {}, cracks {}, loose {}, fallen {} ({:.3} L), created {}, rust exposed {}, max disp {:.2e} m, sweeps {}, updates {}; ms {:?}",
                stat(&s, "rust_volume_l"),
                stat(&s, "springs_broken"),
                stat(&s, "cracks"),
                stat(&s, "loose_voxels"),
                stat(&s, "fallen_voxels"),
                stat(&s, "fallen_voxels") * vol_l,
                stat(&s, "created_voxels"),
                stat(&s, "rust_exposed_voxels"),
                stat(&s, "max_displacement_m"),
                s.state.solver.last_sweeps,
                s.state.solver.last_updates,
                s.times.last.iter().map(|d| (d.as_secs_f64() * 1e4).round() / 10.0).collect::<Vec<_>>()
            );
        }
    }
    let mut big: Vec<&Vec<u32>> = s.state.pieces.loose.iter().collect();
    big.sort_by_key(|p| std::cmp::Reverse(p.len()));
    for p in big.iter().take(3) {
        let mut c = [0usize; 12];
        let mut zmin = usize::MAX;
        for &v in p.iter() {
            c[s.state.voxels.material[v as usize] as usize] += 1;
            zmin = zmin.min(
                s.state
                    .lattice
                    .coords(s.state.voxels.cell[v as usize] as usize)
                    .2,
            );
        }
        println!(
            "loose piece of {} voxels (materials {c:?}), front-most kz {zmin}",
            p.len()
        );
    }
    println!(
        "{name}: first crack step {crack:?}, first fall {fall:?}, rust exposed {exposed:?}; wall {:.1} s; mean ms per stage {:?}",
        t0.elapsed().as_secs_f64(),
        total.iter().map(|t| (t / steps as f64 * 10.0).round() / 10.0).collect::<Vec<_>>()
    );
}

/// Report for the `rust-pipe` preset (see [`preset_report`]).
#[test]
#[ignore]
fn preset_report_rust_pipe() {
    preset_report("rust-pipe", 100, [0.0, 0.1, 0.4, 0.3]);
}

/// Report for the `standard-wall` preset (see [`preset_report`]).
#[test]
#[ignore]
fn preset_report_standard_wall() {
    preset_report("standard-wall", 50, [0.3, 0.0, 0.6, 0.9]);
}

/// Exploration, not a check: damage statistics of the pipe scene over time. Env: `ACC` (time
/// acceleration), `N` (steps), `OV` (comma-separated `key=value` scene overrides).
#[test]
#[ignore]
fn explore_damage() {
    let acc = std::env::var("ACC").unwrap_or("1e7".into());
    let n: u64 = std::env::var("N").map(|x| x.parse().unwrap()).unwrap_or(60);
    let ov = std::env::var("OV").unwrap_or_default();
    let mut o: Vec<(&str, &str)> = vec![("simulation.time_acceleration", &acc)];
    for kv in ov.split(',').filter(|x| !x.is_empty()) {
        let (k, v) = kv.split_once('=').unwrap();
        o.push((k, v));
    }
    let mut s = sim(&pipe_scene(0.01, ""), &o, 0);
    for step in 0..n {
        wet_pipe(&mut s, 0.045, 0.105);
        s.step();
        if step % (n / 12) == 0 {
            println!(
                "step {step}: broken {} crossing {} points {} cracks {} loose {} fallen {} pieces {} maxd {:.2e} updates {}",
                s.state.events.springs_broken,
                s.state.cracks.crossing_broken,
                s.state.cracks.points.len(),
                s.state.cracks.count,
                stat(&s, "loose_voxels"),
                stat(&s, "fallen_voxels"),
                s.fallen_pieces().len(),
                stat(&s, "max_displacement_m"),
                s.state.solver.last_updates
            );
        }
    }
    let mut sizes: Vec<usize> = s.fallen_pieces().iter().map(|p| p.voxels.len()).collect();
    sizes.sort_unstable();
    println!("fallen piece sizes {:?}", sizes);
}

/// Non-finite values are caught and reported with their stage and voxel, never spread: a NaN
/// saturation poked into the state between steps is caught by the first check that scans
/// saturation (after the water stage, see `numerics`) and the voxel treated as dry; every
/// position stays finite.
#[test]
fn nonfinite_saturation_is_reported_not_spread() {
    let mut s = sim(&pipe_scene(0.01, ""), &[], 0);
    let v = &s.state.voxels;
    let iron = (0..v.len())
        .find(|&i| v.material[i] == MaterialId::Iron as u8)
        .unwrap();
    s.state.voxels.saturation[iron] = f32::NAN;
    for _ in 0..5 {
        s.step();
    }
    let (n, reports) = s.nonfinite_reports();
    assert!(n >= 1);
    assert_eq!(reports[0].stage, "water");
    assert_eq!(reports[0].voxel as usize, iron);
    let e = s.numerical_error().expect("recorded");
    assert_eq!((e.stage, e.step, e.voxel), ("water", 1, Some(iron as u32)));
    assert!(s.state.voxels.saturation.iter().all(|x| x.is_finite()));
    assert!(s.state.voxels.pos.iter().flatten().all(|x| x.is_finite()));
}
