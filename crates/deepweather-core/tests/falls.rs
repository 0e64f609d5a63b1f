//! Animated falls (issue #5, DESIGN §8): with `simulation.animate_falls`, fallen pieces fall as
//! rigid bodies (rapier3d) under gravity, land on the ground plane, never pass through the wall
//! and come to rest; the motion is a deterministic function of the run's fall record.

use deepweather_core::fall_dynamics::{advance, FallTrack};
use deepweather_core::voxel::LOOSE;
use deepweather_core::{Scene, Simulation};

/// A plaster wall 0.1 m wide and 1 m tall (h = 10 mm, 20 mm thick), dry, animated falls on.
fn tall_wall(extra: &str) -> Simulation {
    let text = format!(
        r#"
[patch]
size = [0.1, 1.0, 0.02]
h = 0.01
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.02

[[climate.phases]]
duration_h = 100.0
rain_mm_h = 0.0

[simulation]
dt = 1.0
animate_falls = true
{extra}
"#
    );
    Simulation::new(Scene::from_toml_str(&text, &[]).unwrap(), 0).unwrap()
}

/// Makes the front-layer voxels of columns ix in `xs`, iy in `ys` a loose piece (as if its
/// cracks had cut it out): the falling stage drops it in the next step.
fn cut_out(s: &mut Simulation, xs: std::ops::Range<usize>, ys: std::ops::Range<usize>) -> Vec<u32> {
    let l = &s.state.lattice;
    let mut piece: Vec<u32> = Vec::new();
    for iy in ys {
        for ix in xs.clone() {
            piece.push(l.occupancy[l.index(ix, iy, l.margin)]);
        }
    }
    piece.sort_unstable();
    for &v in &piece {
        s.state.voxels.flags[v as usize] |= LOOSE;
    }
    s.state.pieces.loose.push(piece.clone());
    piece
}

/// Lowest voxel corner (y) of `piece` at key `i` of its track, m.
fn lowest(s: &Simulation, piece: &[u32], t: &FallTrack, i: usize) -> f64 {
    let h = s.scene.patch.h as f32;
    let q = t.rotations[i];
    let (qv, w) = ([q[0], q[1], q[2]], q[3]);
    let rot = |v: [f32; 3]| {
        // v' = v + 2w(q×v) + 2 q×(q×v)
        let c = |a: [f32; 3], b: [f32; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let u = c(qv, v);
        let uu = c(qv, u);
        [
            v[0] + 2.0 * (w * u[0] + uu[0]),
            v[1] + 2.0 * (w * u[1] + uu[1]),
            v[2] + 2.0 * (w * u[2] + uu[2]),
        ]
    };
    let mut y = f64::MAX;
    for &v in piece {
        let x = s.state.voxels.pos[v as usize];
        for c in 0..8 {
            let o = |b: usize| if c & b != 0 { 0.5 * h } else { -0.5 * h };
            let r = rot([
                x[0] + o(1) - t.com[0],
                x[1] + o(2) - t.com[1],
                x[2] + o(4) - t.com[2],
            ]);
            y = y.min((r[1] + t.translations[i][1]) as f64);
        }
    }
    y
}

/// A piece dropped from height H reaches the ground √(2H/g) after its release (within 2 %),
/// and ends at rest on the ground.
#[test]
fn dropped_piece_reaches_the_ground_in_free_fall_time_and_rests_there() {
    let mut s = tall_wall("");
    let piece = cut_out(&mut s, 4..7, 60..63);
    s.step();
    assert_eq!(s.fallen_pieces().len(), 1);
    let g = s.scene.mechanics.gravity_m_s2;
    let t = advance(&mut s, true)[0].clone();
    let release = t.release_s.expect("released");
    let landed = t.landed_s.expect("landed");
    let h = t.release_height_m;
    let expected = (2.0 * h / g).sqrt();
    println!(
        "fell at {:.4} s, released {release:.4} s from {h:.4} m, landed {landed:.4} s (free fall {expected:.4} s), rest {:?}",
        t.start_s, t.rest_s
    );
    assert!((h - 0.6).abs() < 0.01, "released from {h} m");
    assert!(
        ((landed - release) - expected).abs() < 0.02 * expected,
        "fall took {} s, free fall {expected} s",
        landed - release
    );
    assert!(t.rest_s.is_some(), "comes to rest");
    let last = t.times.len() - 1;
    let y = lowest(&s, &piece, &t, last);
    assert!(y.abs() < 1e-3, "rests on the ground: lowest point at {y} m");
    assert!(
        t.times.windows(2).all(|w| w[1] > w[0]),
        "key times increase"
    );
    assert!((t.start_s - s.scene.falls.seconds_per_step).abs() < 1e-12);
}

/// Pieces never pass through the wall: once out of its socket, every voxel of every falling
/// piece stays in front of the wall's face (z < h/4 into it) at every key, also when the ground lies below the patch and
/// pieces fall along the wall's continuation.
#[test]
fn falling_pieces_never_pass_through_the_wall() {
    let mut s = tall_wall("[falls]\nground_y_m = -0.5\n");
    let a = cut_out(&mut s, 0..10, 80..84);
    s.step();
    let b = cut_out(&mut s, 2..6, 40..43);
    s.step();
    let tracks = advance(&mut s, true).to_vec();
    assert_eq!(tracks.len(), 2);
    let h = s.scene.patch.h as f32;
    for (t, piece) in tracks.iter().zip([&a, &b]) {
        assert!(t.rest_s.is_some());
        let release = t.release_s.expect("released") as f32;
        for i in 0..t.times.len() {
            if t.times[i] < release {
                continue;
            }
            let q = t.rotations[i];
            for &v in piece.iter() {
                let x = s.state.voxels.pos[v as usize];
                let r = [x[0] - t.com[0], x[1] - t.com[1], x[2] - t.com[2]];
                // z of the rotated offset (quaternion rotation, z row).
                let (qx, qy, qz, qw) = (q[0], q[1], q[2], q[3]);
                let zr = 2.0 * (qx * qz - qw * qy) * r[0]
                    + 2.0 * (qy * qz + qw * qx) * r[1]
                    + (1.0 - 2.0 * (qx * qx + qy * qy)) * r[2];
                let z = zr + t.translations[i][2];
                assert!(
                    z < h / 4.0,
                    "piece {} voxel {v} at z = {z} m at key {i}",
                    t.piece
                );
            }
        }
        let last = t.times.len() - 1;
        let y = lowest(&s, piece, t, last);
        assert!(
            (y + 0.5).abs() < 2e-3 || y > -0.5,
            "rests on the ground or on a piece: {y}"
        );
    }
}

/// The fall world is a function of the fall record: advanced step by step during a run, or
/// rebuilt from scratch at its end (as after a checkpoint), the tracks are identical.
#[test]
fn fall_tracks_do_not_depend_on_when_they_are_computed() {
    let mut live = tall_wall("");
    let mut later = tall_wall("");
    for s in [&mut live, &mut later] {
        cut_out(s, 3..8, 70..74);
    }
    for step in 0..60 {
        if step == 5 {
            cut_out(&mut live, 0..4, 30..33);
            cut_out(&mut later, 0..4, 30..33);
        }
        live.step();
        later.step();
        advance(&mut live, false);
    }
    let a = advance(&mut live, true).to_vec();
    let b = advance(&mut later, true).to_vec();
    assert_eq!(a.len(), 2);
    assert_eq!(a, b);
}
