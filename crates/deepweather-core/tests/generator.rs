//! The generator builds what the scene describes: analytic voxel counts, whole bricks
//! separated by mortar, fixed voxels exactly on the fixed faces, determinism from the seed.

use deepweather_core::lattice::OFFSETS;
use deepweather_core::material::MaterialId;
use deepweather_core::voxel::FIXED;
use deepweather_core::{preset, Scene, Simulation};

fn scene(name: &str, overrides: &[(&str, &str)]) -> Scene {
    let o: Vec<(String, String)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Scene::from_toml_str(preset(name).expect("preset"), &o).expect("valid")
}

fn count(sim: &Simulation, m: MaterialId) -> usize {
    sim.state
        .voxels
        .material
        .iter()
        .filter(|&&c| c == m as u8)
        .count()
}

/// Standard wall: ~1M voxels; pipe iron and space volumes match π r² L within one voxel
/// layer of the pipe's surfaces; 21 bricks.
#[test]
fn standard_wall_counts_match_geometry() {
    let sim = Simulation::new(scene("standard-wall", &[]), 0).unwrap();
    let n = sim.state.voxels.len();
    assert!((900_000..=1_100_000).contains(&n), "{n} voxels");
    let h = sim.scene.patch.h;
    let (nx, ..) = sim.scene.lattice_dims();
    let length = nx as f64 * h;
    let v = h * h * h;
    let (ro, ri) = (0.075, 0.069);
    let iron = count(&sim, MaterialId::Iron) as f64;
    let space = count(&sim, MaterialId::Space) as f64;
    let iron_exact = std::f64::consts::PI * (ro * ro - ri * ri) * length / v;
    let space_exact = std::f64::consts::PI * ri * ri * length / v;
    // One voxel layer over both pipe surfaces: 2π(ro + ri)·L·h / h³.
    let tol = 2.0 * std::f64::consts::PI * (ro + ri) * length * h / v;
    assert!(
        (iron - iron_exact).abs() < tol,
        "iron {iron} vs {iron_exact} ± {tol}"
    );
    assert!((space - space_exact).abs() < 2.0 * std::f64::consts::PI * ri * length * h / v);
    assert_eq!(sim.layout.bricks, 21);
    // Bricks: 6 courses in y ∈ [0.24, 0.9): 3 full-length units per even course and 2 full +
    // 2 part units per odd course, 0.1 m high, 0.15 m deep.
    let brick = count(&sim, MaterialId::Brick) as f64;
    let brick_exact = 6.0 * 0.9 * (0.1 * 0.15) * (0.3 / 0.31) / v; // joints take 1/31 of each course
    assert!(
        (brick - brick_exact).abs() / brick_exact < 0.06,
        "brick {brick} vs {brick_exact}"
    );
}

/// Every brick is a solid box of brick voxels, and no two bricks touch across a face: mortar
/// separates them.
#[test]
fn bricks_are_whole_and_separated_by_mortar() {
    let sim = Simulation::new(scene("plaster-on-brick", &[("patch.h", "0.006")]), 0).unwrap();
    let vox = &sim.state.voxels;
    let lat = &sim.state.lattice;
    let bricks = sim.layout.bricks as usize;
    assert!(bricks > 20);
    let mut lo = vec![[usize::MAX; 3]; bricks + 1];
    let mut hi = vec![[0usize; 3]; bricks + 1];
    let mut n = vec![0usize; bricks + 1];
    for v in 0..vox.len() {
        let p = vox.piece[v] as usize;
        if p == 0 {
            continue;
        }
        assert_eq!(vox.material[v], MaterialId::Brick as u8);
        let (x, y, z) = lat.coords(vox.cell[v] as usize);
        for (k, c) in [x, y, z].into_iter().enumerate() {
            lo[p][k] = lo[p][k].min(c);
            hi[p][k] = hi[p][k].max(c);
        }
        n[p] += 1;
        for off in OFFSETS.iter().take(6).enumerate().map(|(k, _)| k) {
            if let Some(w) = lat.neighbour_voxel(vox.cell[v] as usize, off) {
                let q = vox.piece[w as usize];
                assert!(q == 0 || q as usize == p, "bricks {p} and {q} touch");
            }
        }
    }
    for p in 1..=bricks {
        let boxed: usize = (0..3).map(|k| hi[p][k] - lo[p][k] + 1).product();
        assert_eq!(boxed, n[p], "brick {p} is not a solid box");
    }
}

/// Fixed voxels are exactly the outermost layer of the faces asked for.
#[test]
fn fixed_voxels_are_exactly_on_fixed_faces() {
    for (faces, expect) in [
        (r#"["back"]"#, "back"),
        (r#"["back", "left", "right", "bottom", "top"]"#, "default"),
    ] {
        let sim = Simulation::new(scene("small-wall", &[("boundary.fixed", faces)]), 0).unwrap();
        let lat = &sim.state.lattice;
        let vox = &sim.state.voxels;
        for v in 0..vox.len() {
            let (x, y, k) = lat.coords(vox.cell[v] as usize);
            let z = k - lat.margin;
            let back = z + 1 == lat.nz;
            let side = x == 0 || x + 1 == lat.nx || y == 0 || y + 1 == lat.ny;
            let want = if expect == "back" { back } else { back || side };
            assert_eq!(
                vox.flags[v] & FIXED != 0,
                want,
                "voxel {v} at ({x},{y},{z})"
            );
        }
    }
}

/// Same scene and seed, same digest; other seeds move random pipes.
#[test]
fn seed_determines_random_pipes() {
    let text = r#"
        [patch]
        size = [0.2, 0.2, 0.08]
        h = 0.005
        [[layers]]
        material = "concrete"
        thickness = 0.08
        [[inserts]]
        kind = "pipe"
        outer_diameter = 0.02
        wall_thickness = 0.004
        count = 2
    "#;
    let make = |seed: u64| {
        let s =
            Scene::from_toml_str(text, &[("simulation.seed".into(), seed.to_string())]).unwrap();
        Simulation::new(s, 0).unwrap()
    };
    let a = make(1);
    let b = make(1);
    let c = make(2);
    assert_eq!(a.digest(), b.digest());
    assert_eq!(a.layout.pipes, b.layout.pipes);
    assert_ne!(a.layout.pipes, c.layout.pipes);
    assert_ne!(a.digest(), c.digest());
    // Same on one and two threads.
    let s = Scene::from_toml_str(text, &[]).unwrap();
    assert_eq!(
        Simulation::new(s.clone(), 1).unwrap().digest(),
        Simulation::new(s, 2).unwrap().digest()
    );
}

/// Every preset parses, validates and generates.
#[test]
fn every_preset_generates() {
    for (name, _) in deepweather_core::PRESETS {
        let s = scene(name, &[("patch.h", "0.01")]);
        let sim = Simulation::new(s, 0).unwrap();
        assert!(sim.state.voxels.len() > 100, "{name}");
    }
}

/// The voxel size the memory refusal suggests fits the memory it was given, and is within a
/// few per cent of the smallest that does, although the kept copies' part of the estimate
/// does not grow as 1/h³; where nothing fits there is no suggestion.
#[test]
fn the_suggested_voxel_size_fits_the_memory() {
    let s = scene("large-wall", &[]);
    let need = s.memory_estimate_bytes();
    for fraction in [0.9, 0.5, 0.2] {
        let avail = (need as f64 * fraction) as u64;
        let h = s.smallest_h_within(avail).unwrap();
        let at = |h: f64| {
            let mut t = s.clone();
            t.patch.h = h;
            t.memory_estimate_bytes()
        };
        assert!(
            at(h) <= avail,
            "{fraction}: h {h} needs {} > {avail}",
            at(h)
        );
        assert!(
            at(h / 1.03) > avail,
            "{fraction}: h {h} is not near the smallest"
        );
    }
    assert_eq!(s.smallest_h_within(1000), None);
}
