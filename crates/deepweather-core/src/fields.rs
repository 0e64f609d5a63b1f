//! Per-cell fields of a snapshot: the wall's voxels splatted onto their home cells, for the
//! ParaView fields file and the smoothed meshes (`python/deepweather/fields.py`, `meshes.py`).
//!
//! One value per lattice cell, in lattice order (x fastest, then y, then kz: the order of
//! VTK image data; numpy's `[ix, iy, kz]` view is the transpose). Voxels that have fallen
//! are not splatted; their cells read as empty.

use rayon::prelude::*;

use crate::lattice::{Lattice, NEIGHBOURS};
use crate::voxel::{VoxelSet, FALLEN};

/// Material code of an empty cell in [`CellFields::material`].
pub const NO_MATERIAL: i16 = -1;

/// The fields of every lattice cell.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellFields {
    /// Material code of the voxel homed in the cell, [`NO_MATERIAL`] for none.
    pub material: Vec<i16>,
    /// The voxel's displacement from its home cell's centre, m (patch axes); 0 for none.
    pub displacement: Vec<[f32; 3]>,
    /// |displacement|, m.
    pub displacement_magnitude: Vec<f32>,
    /// Water saturation, 0–1.
    pub saturation: Vec<f32>,
    /// Broken fraction of the springs the voxel had: of its 18 lattice neighbours that are
    /// the home of some voxel (fallen ones included), the share whose spring bit is cleared;
    /// 0 for an empty cell or a voxel with no such neighbour.
    pub damage: Vec<f32>,
}

/// The fields of `voxels` on `lattice`.
///
/// The displacement is `pos − centre` in f32 of the centre `((i + ½)·h, (j + ½)·h,
/// (k + ½)·h − margin·h)` worked out in f64 (the numpy expression the Python package used
/// before, so the same bits); the damage is `broken / possible` in f64, then f32.
pub fn cell_fields(lattice: &Lattice, voxels: &VoxelSet) -> CellFields {
    let cells = lattice.cells();
    if cells == 0 {
        return CellFields::default();
    }
    let (nx, ny) = (lattice.nx, lattice.ny);
    let h = lattice.h;
    let margin_h = lattice.margin as f64 * h;
    // The cells that are some voxel's home, fallen voxels included.
    let mut homed = vec![0u64; cells.div_ceil(64)];
    for &c in &voxels.cell {
        homed[c as usize / 64] |= 1 << (c % 64);
    }
    let is_homed = |c: usize| homed[c / 64] >> (c % 64) & 1 != 0;
    // The voxel in the wall homed in each cell (a cell homes one voxel in the wall).
    let mut resident = vec![u32::MAX; cells];
    for (v, (&c, &f)) in voxels.cell.iter().zip(&voxels.flags).enumerate() {
        if f & FALLEN == 0 {
            resident[c as usize] = v as u32;
        }
    }
    let mut out = CellFields {
        material: vec![NO_MATERIAL; cells],
        displacement: vec![[0.0; 3]; cells],
        displacement_magnitude: vec![0.0; cells],
        saturation: vec![0.0; cells],
        damage: vec![0.0; cells],
    };
    let plane = nx * ny;
    // One z plane of cells per task: every write is to the task's own cells.
    out.material
        .par_chunks_mut(plane)
        .zip(out.displacement.par_chunks_mut(plane))
        .zip(out.displacement_magnitude.par_chunks_mut(plane))
        .zip(out.saturation.par_chunks_mut(plane))
        .zip(out.damage.par_chunks_mut(plane))
        .enumerate()
        .for_each(|(kz, ((((mat, disp), mag), sat), dmg))| {
            for iy in 0..ny {
                for ix in 0..nx {
                    let local = ix + nx * iy;
                    let v = resident[local + plane * kz];
                    if v == u32::MAX {
                        continue;
                    }
                    let v = v as usize;
                    mat[local] = voxels.material[v] as i16;
                    let centre = [
                        ((ix as f64 + 0.5) * h) as f32,
                        ((iy as f64 + 0.5) * h) as f32,
                        ((kz as f64 + 0.5) * h - margin_h) as f32,
                    ];
                    let p = voxels.pos[v];
                    let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
                    disp[local] = d;
                    mag[local] = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    sat[local] = voxels.saturation[v];
                    let mask = voxels.springs[v];
                    let (mut possible, mut broken) = (0u32, 0u32);
                    for k in 0..NEIGHBOURS {
                        if let Some(n) = lattice.neighbour_at((ix, iy, kz), k) {
                            if is_homed(n) {
                                possible += 1;
                                broken += (mask >> k & 1 == 0) as u32;
                            }
                        }
                    }
                    dmg[local] = (broken as f64 / possible.max(1) as f64) as f32;
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::OFFSETS;
    use crate::material::MaterialId;

    /// Three voxels in a row on a 4×3×3 lattice (margin 1), springs linked: one with a broken spring, one
    /// fallen.
    #[test]
    fn fields_of_a_row_of_voxels() {
        let mut l = Lattice::new(4, 3, 2, 1, 0.01);
        let mut voxels = VoxelSet::default();
        for ix in 0..3 {
            let c = l.index(ix, 1, 1);
            let mut p = l.cell_centre(c).map(|x| x as f32);
            p[0] += 0.001 * ix as f32;
            let v = voxels.push(MaterialId::Brick, c as u32, p);
            voxels.saturation[v as usize] = 0.5;
            l.occupancy[c] = v;
            voxels.link_springs(&l, v);
        }
        let dir = |d: [i32; 3]| OFFSETS.iter().position(|&o| o == d).unwrap();
        // Voxel 1 broke its spring towards +x (voxel 2); voxel 2 has fallen.
        voxels.springs[1] &= !(1 << dir([1, 0, 0]));
        voxels.flags[2] |= FALLEN;
        let f = cell_fields(&l, &voxels);
        assert_eq!(f.material.len(), l.cells());
        let at = |ix, iy, kz| l.index(ix, iy, kz);
        assert_eq!(f.material[at(0, 1, 1)], MaterialId::Brick as i16);
        assert_eq!(
            f.material[at(2, 1, 1)],
            NO_MATERIAL,
            "a fallen voxel is not in the wall"
        );
        assert_eq!(f.material[at(3, 1, 1)], NO_MATERIAL);
        assert!((f.displacement[at(1, 1, 1)][0] - 0.001).abs() < 1e-7);
        assert!((f.displacement_magnitude[at(1, 1, 1)] - 0.001).abs() < 1e-7);
        assert_eq!(f.saturation[at(0, 1, 1)], 0.5);
        // Voxel 0 has one homed neighbour (voxel 1), spring intact; voxel 1 has two (0 and
        // the fallen 2, whose home still counts), one broken.
        assert_eq!(f.damage[at(0, 1, 1)], 0.0);
        assert_eq!(f.damage[at(1, 1, 1)], 0.5);
        assert_eq!(f.damage[at(2, 1, 1)], 0.0);
        // An empty lattice has no cells, and no fields.
        let empty = cell_fields(&Lattice::new(0, 0, 0, 0, 0.01), &VoxelSet::default());
        assert_eq!(empty, CellFields::default());
    }
}
