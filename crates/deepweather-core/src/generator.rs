//! The wall generator (paper §4.1): layers, masonry, inserts and the fixed boundary, built
//! deterministically from the scene and its seed into a [`VoxelSet`] and [`Lattice`].
//!
//! Every wall cell becomes a voxel (cavities are `space` voxels); the air margin starts empty.
//! The material of a cell is decided at its centre: the layer by depth, the brick or joint by
//! the bond, then inserts in the order given (a later insert overrides an earlier one).

use rayon::prelude::*;

use crate::lattice::{Lattice, NEIGHBOURS};
use crate::material::{MaterialId, MaterialTable};
use crate::rng::{Rng, Stream};
use crate::scene::{Axis, Bond, Face, InsertParams, Scene};
use crate::voxel::{VoxelSet, FIXED};

/// A pipe placed in the wall (explicit or drawn at random), in patch coordinates.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlacedPipe {
    pub material: MaterialId,
    pub axis: Axis,
    /// Centre of the cross-section: (y, z) for an x pipe, (x, z) for a y pipe, m.
    pub centre: [f64; 2],
    pub outer_radius: f64,
    pub inner_radius: f64,
}

/// What the generator decided, besides the voxels.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Layout {
    /// Pipes actually placed.
    pub pipes: Vec<PlacedPipe>,
    /// Number of bricks (pieces).
    pub bricks: u32,
}

/// Pipes of the scene with random ones placed from the seed.
pub fn place_pipes(scene: &Scene) -> Vec<PlacedPipe> {
    let [w, hgt, t] = scene.patch.size;
    let mut pipes = Vec::new();
    for (i, ins) in scene.inserts.iter().enumerate() {
        if let InsertParams::Pipe {
            material,
            axis,
            outer_diameter,
            wall_thickness,
            position,
            count,
            depth_range,
        } = ins
        {
            let material = MaterialId::from_name(material).expect("validated");
            let r = outer_diameter * 0.5;
            let make = |centre| PlacedPipe {
                material,
                axis: *axis,
                centre,
                outer_radius: r,
                inner_radius: r - wall_thickness,
            };
            match (position, count) {
                (Some(c), _) => pipes.push(make(*c)),
                (None, Some(n)) => {
                    let across = match axis {
                        Axis::X => hgt,
                        Axis::Y => w,
                    };
                    let [z0, z1] = depth_range.unwrap_or([r, t - r]);
                    let mut rng = Rng::new(scene.simulation.seed, Stream::Generator, 0, i as u64);
                    for _ in 0..*n {
                        let a = rng.range(r, across - r);
                        let z = if z1 > z0 { rng.range(z0, z1) } else { z0 };
                        pipes.push(make([a, z]));
                    }
                }
                (None, None) => unreachable!("validated"),
            }
        }
    }
    pipes
}

/// Material and brick key of the cell centred at patch point (x, y, z).
fn material_at(
    scene: &Scene,
    pipes: &[PlacedPipe],
    p: [f64; 3],
    layer_bounds: &[(f64, f64, MaterialKind)],
) -> (MaterialId, u64) {
    let [x, y, z] = p;
    let mut result = (MaterialId::LimePlaster, 0u64);
    let last = layer_bounds.len() - 1;
    for (i, &(d0, d1, kind)) in layer_bounds.iter().enumerate() {
        if z < d1 || i == last {
            result = match kind {
                MaterialKind::Plain(m) => (m, 0),
                MaterialKind::Masonry => masonry_at(scene, x, y, z - d0),
            };
            let _ = d0;
            break;
        }
    }
    let mut pipe_index = 0;
    for ins in &scene.inserts {
        match ins {
            InsertParams::Pipe { count, .. } => {
                let n = count.unwrap_or(1) as usize;
                for pipe in &pipes[pipe_index..pipe_index + n] {
                    let (a, along_ok) = match pipe.axis {
                        Axis::X => (y, true),
                        Axis::Y => (x, true),
                    };
                    let _ = along_ok;
                    let da = a - pipe.centre[0];
                    let dz = z - pipe.centre[1];
                    let r = (da * da + dz * dz).sqrt();
                    if r <= pipe.inner_radius {
                        result = (MaterialId::Space, 0);
                    } else if r <= pipe.outer_radius {
                        result = (pipe.material, 0);
                    }
                }
                pipe_index += n;
            }
            InsertParams::Rebar {
                material,
                diameter,
                spacing,
                cover,
            } => {
                let m = MaterialId::from_name(material).expect("validated");
                let rad = diameter * 0.5;
                // Bars along x (outer layer) at depth cover + r, spaced in y; bars along y
                // (inner layer) at depth cover + 3r, spaced in x.
                let near = |u: f64| {
                    let k = ((u - spacing * 0.5) / spacing).round();
                    u - (spacing * 0.5 + k * spacing)
                };
                let dy = near(y);
                let dz1 = z - (cover + rad);
                let dx = near(x);
                let dz2 = z - (cover + 3.0 * rad);
                if dy * dy + dz1 * dz1 <= rad * rad || dx * dx + dz2 * dz2 <= rad * rad {
                    result = (m, 0);
                }
            }
            InsertParams::Cavity { min, max } => {
                if (0..3).all(|k| p[k] >= min[k] && p[k] <= max[k]) {
                    result = (MaterialId::Space, 0);
                }
            }
        }
    }
    result
}

#[derive(Clone, Copy, Debug)]
enum MaterialKind {
    Plain(MaterialId),
    Masonry,
}

/// Brick or mortar at (x, y) and depth `zl` within the masonry layer. The key identifies the
/// brick uniquely (0 for mortar and fill).
fn masonry_at(scene: &Scene, x: f64, y: f64, zl: f64) -> (MaterialId, u64) {
    let m = &scene.masonry;
    let brick = MaterialId::from_name(&m.brick_material).expect("validated");
    let mortar = MaterialId::from_name(&m.mortar_material).expect("validated");
    let fill = MaterialId::from_name(&m.fill_material).expect("validated");
    if y < m.y_min || y > m.y_max {
        return (fill, 0);
    }
    let j = m.joint;
    let course_h = m.brick_height + j;
    let yl = y - m.y_min;
    let course = (yl / course_h).floor();
    if yl - course * course_h >= m.brick_height {
        return (mortar, 0);
    }
    let wythe_w = m.brick_width + j;
    let wythe = (zl / wythe_w).floor();
    if zl - wythe * wythe_w >= m.brick_width {
        return (mortar, 0);
    }
    let odd = (course as i64).rem_euclid(2) == 1;
    let (unit_len, offset, pattern): (f64, f64, &[f64]) = match m.bond {
        Bond::Running => (
            m.brick_length + j,
            if odd { (m.brick_length + j) * 0.5 } else { 0.0 },
            &[],
        ),
        Bond::Stack => (m.brick_length + j, 0.0, &[]),
        Bond::Flemish => {
            let u = m.brick_length + m.brick_width + 2.0 * j;
            (u, if odd { u * 0.5 } else { 0.0 }, &[0.0])
        }
    };
    let xs = x + offset;
    let unit = (xs / unit_len).floor();
    let xc = xs - unit * unit_len;
    let sub = if pattern.is_empty() {
        if xc >= m.brick_length {
            return (mortar, 0);
        }
        0
    } else if xc < m.brick_length {
        0
    } else if xc < m.brick_length + j {
        return (mortar, 0);
    } else if xc < m.brick_length + j + m.brick_width {
        1
    } else {
        return (mortar, 0);
    };
    // Unique key: (wythe, course, unit, sub), each shifted into its own range.
    let key = 1
        + (((wythe as u64) << 48)
            | (((course as u64) & 0xFFFF) << 32)
            | (((unit as i64 + 1) as u64 & 0x0FFF_FFFF) << 2)
            | sub);
    (brick, key)
}

/// Builds the lattice and voxels of `scene`.
pub fn generate(scene: &Scene, materials: &MaterialTable) -> (Lattice, VoxelSet, Layout) {
    let (nx, ny, nz, margin) = scene.lattice_dims();
    let h = scene.patch.h;
    let mut lattice = Lattice::new(nx, ny, nz, margin, h);
    let pipes = place_pipes(scene);

    let mut bounds = Vec::with_capacity(scene.layers.len());
    let mut d = 0.0;
    for layer in &scene.layers {
        let kind = if layer.material == "masonry" {
            MaterialKind::Masonry
        } else {
            MaterialKind::Plain(MaterialId::from_name(&layer.material).expect("validated"))
        };
        bounds.push((d, d + layer.thickness, kind));
        d += layer.thickness;
    }

    let n = nx * ny * nz;
    let plane = nx * ny;
    let decided: Vec<(MaterialId, u64)> = (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            let ix = i % nx;
            let iy = (i / nx) % ny;
            let iz = i / plane;
            let p = [
                (ix as f64 + 0.5) * h,
                (iy as f64 + 0.5) * h,
                (iz as f64 + 0.5) * h,
            ];
            material_at(scene, &pipes, p, &bounds)
        })
        .collect();

    // Brick keys → compact piece ids 1.. in key order (deterministic).
    let mut keys: Vec<u64> = decided
        .iter()
        .map(|&(_, k)| k)
        .filter(|&k| k != 0)
        .collect();
    keys.par_sort_unstable();
    keys.dedup();
    let bricks = keys.len() as u32;

    let mut voxels = VoxelSet::default();
    let reserve = n + n / 10;
    voxels.material.reserve(reserve);
    voxels.flags.reserve(reserve);
    voxels.piece.reserve(reserve);
    voxels.cell.reserve(reserve);
    voxels.pos.reserve(reserve);
    voxels.vel.reserve(reserve);
    voxels.saturation.reserve(reserve);
    voxels.growth.reserve(reserve);
    voxels.energy.reserve(reserve);
    voxels.springs.reserve(reserve);

    let fixed: Vec<Face> = scene.boundary.fixed.clone();
    for (i, &(m, key)) in decided.iter().enumerate() {
        let ix = i % nx;
        let iy = (i / nx) % ny;
        let iz = i / plane;
        let cell = lattice.index(ix, iy, iz + margin);
        let c = lattice.cell_centre(cell);
        let v = voxels.push(m, cell as u32, [c[0] as f32, c[1] as f32, c[2] as f32]);
        lattice.occupancy[cell] = v;
        if key != 0 {
            voxels.piece[v as usize] = 1 + keys.binary_search(&key).expect("key present") as u32;
        }
        let on = |f: Face| match f {
            Face::Front => iz == 0,
            Face::Back => iz + 1 == nz,
            Face::Left => ix == 0,
            Face::Right => ix + 1 == nx,
            Face::Bottom => iy == 0,
            Face::Top => iy + 1 == ny,
        };
        if fixed.iter().any(|&f| on(f)) {
            voxels.flags[v as usize] |= FIXED;
        }
        let p = materials.get(m);
        if p.theta_s > 0.0 {
            voxels.saturation[v as usize] = (p.theta_i / p.theta_s) as f32;
        }
    }

    // Springs: every in-bounds occupied neighbour (all wall cells are occupied at start).
    let lat = &lattice;
    let cells = &voxels.cell;
    voxels
        .springs
        .par_iter_mut()
        .enumerate()
        .with_min_len(4096)
        .for_each(|(v, mask)| {
            let cell = cells[v] as usize;
            let mut m = 0u32;
            for k in 0..NEIGHBOURS {
                if lat.neighbour_voxel(cell, k).is_some() {
                    m |= 1 << k;
                }
            }
            *mask = m;
        });
    mark_exposed(&lattice, &mut voxels);
    (lattice, voxels, Layout { pipes, bricks })
}

/// Sets the `EXPOSED` flag on every in-wall voxel with a face neighbour cell that is empty
/// (air) or holds a fallen voxel, and clears it elsewhere.
pub fn mark_exposed(lattice: &Lattice, voxels: &mut VoxelSet) {
    let cells = &voxels.cell;
    let flags_src: Vec<u8> = voxels.flags.clone();
    voxels
        .flags
        .par_iter_mut()
        .enumerate()
        .with_min_len(4096)
        .for_each(|(v, f)| {
            if flags_src[v] & crate::voxel::FALLEN != 0 {
                return;
            }
            if open_to_air(lattice, &flags_src, cells[v] as usize) {
                *f |= crate::voxel::EXPOSED;
            } else {
                *f &= !crate::voxel::EXPOSED;
            }
        });
}

/// Brings the `EXPOSED` flags up to date after the cells `changed` were emptied (falls) or
/// filled (growth): only the voxels in those cells and in their face neighbours can have
/// changed. When the flags were those of [`mark_exposed`] before, they are after.
pub fn refresh_exposed(lattice: &Lattice, voxels: &mut VoxelSet, changed: &[usize]) {
    for &c in changed {
        let near = (0..6).filter_map(|k| lattice.neighbour(c, k));
        for cell in std::iter::once(c).chain(near) {
            let w = lattice.occupancy[cell];
            if w == crate::lattice::EMPTY || !voxels.in_wall(w as usize) {
                continue;
            }
            let open = open_to_air(lattice, &voxels.flags, cell);
            let f = &mut voxels.flags[w as usize];
            if open {
                *f |= crate::voxel::EXPOSED;
            } else {
                *f &= !crate::voxel::EXPOSED;
            }
        }
    }
}

/// Whether the voxel in `cell` has a face neighbour cell that is empty or holds a fallen
/// voxel (`flags`); without an air margin, the front of the lattice is open too.
#[inline]
fn open_to_air(lattice: &Lattice, flags: &[u8], cell: usize) -> bool {
    (0..6).any(|k| match lattice.neighbour(cell, k) {
        None => k == 5 && lattice.margin == 0,
        Some(n) => {
            let w = lattice.occupancy[n];
            w == crate::lattice::EMPTY || flags[w as usize] & crate::voxel::FALLEN != 0
        }
    })
}
