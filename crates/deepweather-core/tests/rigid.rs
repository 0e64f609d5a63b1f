//! Rigid bricks (issue #5, paper §4.3.3 and §5.2, DESIGN §7): above the rigidity threshold a
//! brick moves as one rigid body — it translates *and rotates* — and stays undeformed; below
//! it, bricks are stiff springs. Water transport is not used: a swelling layer is prescribed.

use deepweather_core::material::MaterialId;
use deepweather_core::rigid::fit_pose;
use deepweather_core::voxel::FALLEN;
use deepweather_core::{Scene, Simulation};

/// One course of stack-bonded bricks 0.09 × 0.04 × 0.04 m in mortar (10 mm joints, h = 5 mm),
/// fronts bare at the exterior face, symmetric about the middle brick (x 0.10–0.19 m,
/// y 0.02–0.06 m, z 0–0.04 m) which has a 10 mm mortar bed behind it. Frozen (−5 °C), dry.
fn brick_scene(rigid: &str, extra: &str) -> String {
    format!(
        r#"
[patch]
size = [0.29, 0.08, 0.06]
h = 0.005
air_margin = 0.02

[[layers]]
material = "masonry"
thickness = 0.06

[masonry]
brick_length = 0.09
brick_height = 0.04
brick_width = 0.04
joint = 0.01
bond = "stack"
y_min = 0.02
y_max = 0.06
fill_material = "mortar"

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 0.0
temperature_c = -5.0

[simulation]
dt = 1.0
rigid_bricks = {rigid}
{extra}
"#
    )
}

/// Strong joints: nothing breaks, so the brick's elastic response is measured.
const UNBREAKABLE: &str = r#"
[mechanics]
interface_strength_ratio = 10.0

[materials.mortar]
tensile_strength_pa = 1.0e9

[materials.brick]
tensile_strength_pa = 1.0e9

[materials.ice]
tensile_strength_pa = 1.0e9
"#;

fn sim(text: &str) -> Simulation {
    Simulation::new(Scene::from_toml_str(text, &[]).expect("valid scene"), 0).expect("sim")
}

/// Voxels of the middle brick of the lower course.
fn middle_brick(s: &Simulation) -> Vec<u32> {
    let v = &s.state.voxels;
    let l = &s.state.lattice;
    let piece = (0..v.len())
        .find(|&i| {
            let c = l.cell_centre(v.cell[i] as usize);
            v.material[i] == MaterialId::Brick as u8
                && (c[0] - 0.145).abs() < 0.01
                && (c[1] - 0.04).abs() < 0.01
                && c[2] < 0.02
        })
        .map(|i| v.piece[i])
        .expect("middle brick");
    (0..v.len() as u32)
        .filter(|&i| v.piece[i as usize] == piece)
        .collect()
}

/// Turns the mortar bed behind the middle brick between x0 and x1 (m) into ice of growth `g`
/// (a frozen, swollen layer pushing the brick out along −z).
fn swell_behind(s: &mut Simulation, x0: f64, x1: f64, g: f32) {
    let l = s.state.lattice.clone();
    let v = &mut s.state.voxels;
    for i in 0..v.len() {
        let c = l.cell_centre(v.cell[i] as usize);
        if v.material[i] == MaterialId::Mortar as u8
            && c[0] > x0
            && c[0] < x1
            && c[1] > 0.02
            && c[1] < 0.06
            && c[2] > 0.04
            && c[2] < 0.05
        {
            v.material[i] = MaterialId::Ice as u8;
            v.growth[i] = g;
            s.state.solver.grown.push(i as u32);
        }
    }
}

/// (rotation vector, translation of the rest centre, largest deviation from the rigid fit) of
/// `ids`, from shape matching of their positions to their home cells.
fn rigid_motion(s: &Simulation, ids: &[u32]) -> ([f64; 3], [f64; 3], f64) {
    let (l, v) = (&s.state.lattice, &s.state.voxels);
    let pose = fit_pose(l, v, ids);
    let mut dev = 0.0f64;
    for &i in ids {
        let x = v.pos[i as usize];
        let p = pose.apply(l.cell_centre(v.cell[i as usize] as usize));
        let d = ((x[0] as f64 - p[0]).powi(2)
            + (x[1] as f64 - p[1]).powi(2)
            + (x[2] as f64 - p[2]).powi(2))
        .sqrt();
        dev = dev.max(d);
    }
    let t = [
        pose.c[0] - pose.qbar[0],
        pose.c[1] - pose.qbar[1],
        pose.c[2] - pose.qbar[2],
    ];
    (pose.rotation_vector(), t, dev)
}

fn push(rigid: &str, x0: f64, x1: f64, steps: usize) -> ([f64; 3], [f64; 3], f64, f64) {
    let mut s = sim(&brick_scene(rigid, UNBREAKABLE));
    let brick = middle_brick(&s);
    swell_behind(&mut s, x0, x1, 1.3);
    for _ in 0..steps {
        s.step();
    }
    assert_eq!(s.state.events.springs_broken, 0, "nothing breaks");
    let (rot, t, dev) = rigid_motion(&s, &brick);
    (rot, t, dev, s.scene.patch.h)
}

/// A brick pushed off-centre (ice swelling behind its right end) rotates about +y — its right
/// end moves out (−z) more than its left — and stays undeformed: every voxel within 1e-3·h of
/// the rigid fit. The rigid body also moves out as a whole.
#[test]
fn brick_pushed_off_centre_rotates_and_stays_undeformed() {
    let (rot, t, dev, h) = push("true", 0.16, 0.19, 60);
    println!("off-centre: rotation {rot:?} rad, translation {t:?} m, deviation {dev:.2e} m");
    assert!(rot[1] > 1e-4, "rotation about +y: {rot:?}");
    assert!(rot[0].abs() < 0.1 * rot[1] && rot[2].abs() < 0.1 * rot[1]);
    assert!(t[2] < 0.0, "pushed out: {t:?}");
    assert!(dev < 1e-3 * h, "deformation {dev:e} m");
}

/// Pushed centrally (ice behind its middle third, symmetric about the brick's centre), a brick
/// translates out along −z without rotating.
#[test]
fn brick_pushed_centrally_translates_without_rotating() {
    let (off, _, _, _) = push("true", 0.16, 0.19, 60);
    let (rot, t, dev, h) = push("true", 0.12, 0.17, 60);
    println!("central: rotation {rot:?} rad, translation {t:?} m, deviation {dev:.2e} m");
    let angle = (rot[0].powi(2) + rot[1].powi(2) + rot[2].powi(2)).sqrt();
    assert!(t[2] < -1e-5, "pushed out: {t:?}");
    assert!(
        angle < 0.05 * off[1],
        "central push rotates by {angle:e} rad (off-centre {:e})",
        off[1]
    );
    assert!(dev < 1e-3 * h);
}

/// Below the threshold (brick E = 1e10 Pa < 2e10 Pa) bricks are stiff springs: the same
/// off-centre push deforms the brick (it bends and is squeezed), so its voxels leave the best
/// rigid fit by far more than a rigid brick's rounding.
#[test]
fn below_the_threshold_bricks_deform() {
    let (_, _, dev_rigid, _) = push("5.0e9", 0.16, 0.19, 30);
    let (_, _, dev_soft, h) = push("2.0e10", 0.16, 0.19, 30);
    println!("deviation from the rigid fit: rigid {dev_rigid:.2e} m, springs {dev_soft:.2e} m");
    assert!(dev_rigid < 1e-3 * h);
    assert!(dev_soft > 10.0 * dev_rigid.max(1e-9), "{dev_soft:e}");
}

/// A loose rigid brick falls whole: ice swelling behind the middle brick (ordinary joint
/// strengths) breaks its joints, it comes loose, and it falls as one piece that holds every
/// voxel of it.
#[test]
fn loose_bricks_fall_whole() {
    let mut s = sim(&brick_scene("true", ""));
    let brick = middle_brick(&s);
    swell_behind(&mut s, 0.1, 0.19, 1.6);
    for _ in 0..300 {
        s.step();
        if s.state.voxels.flags[brick[0] as usize] & FALLEN != 0 {
            break;
        }
    }
    let v = &s.state.voxels;
    let fallen = brick
        .iter()
        .filter(|&&i| v.flags[i as usize] & FALLEN != 0)
        .count();
    assert_eq!(fallen, brick.len(), "the whole brick fell");
    let piece = s
        .fallen_pieces()
        .iter()
        .find(|p| p.voxels.binary_search(&brick[0]).is_ok())
        .expect("a fallen piece holds the brick");
    assert!(brick.iter().all(|i| piece.voxels.binary_search(i).is_ok()));
    // No other fallen piece holds part of this brick.
    for p in s.fallen_pieces() {
        if p.id != piece.id {
            assert!(brick.iter().all(|i| p.voxels.binary_search(i).is_err()));
        }
    }
}

/// Rigid bricks keep results independent of the thread count.
#[test]
fn rigid_bricks_are_deterministic_on_one_and_two_threads() {
    let text = brick_scene("true", UNBREAKABLE);
    let mut a = Simulation::new(Scene::from_toml_str(&text, &[]).unwrap(), 1).unwrap();
    let mut b = Simulation::new(Scene::from_toml_str(&text, &[]).unwrap(), 2).unwrap();
    swell_behind(&mut a, 0.16, 0.19, 1.3);
    swell_behind(&mut b, 0.16, 0.19, 1.3);
    for _ in 0..20 {
        a.step();
        b.step();
    }
    assert_eq!(a.digest(), b.digest());
}

/// The rigid set is rebuilt from the voxels after a checkpoint: resuming gives the digest of the
/// uninterrupted run.
#[test]
fn rigid_bricks_resume_bit_identical() {
    let text = brick_scene("true", UNBREAKABLE);
    let scene = Scene::from_toml_str(&text, &[]).unwrap();
    let mut full = Simulation::new(scene.clone(), 2).unwrap();
    let mut part = Simulation::new(scene.clone(), 2).unwrap();
    swell_behind(&mut full, 0.16, 0.19, 1.3);
    swell_behind(&mut part, 0.16, 0.19, 1.3);
    for _ in 0..16 {
        full.step();
    }
    for _ in 0..6 {
        part.step();
    }
    let bytes = part.checkpoint_bytes();
    let mut resumed = Simulation::from_checkpoint(scene, &bytes, "mem", 1).unwrap();
    for _ in 6..16 {
        resumed.step();
    }
    assert_eq!(resumed.digest(), full.digest());
}
