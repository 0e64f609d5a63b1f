//! Voxels as a struct of arrays indexed by a `u32` id (DESIGN §3).
//!
//! Ids are stable: new voxels append, fallen voxels are flagged, never moved or reused.
//! Springs are lattice springs: bit `k` of `springs[v]` says the spring to the voxel whose
//! home is the neighbour of `cell[v]` in direction `k` (see [`crate::lattice::OFFSETS`]) is
//! intact. Both ends keep their bit; a spring is intact only when both bits are set.

use crate::lattice::{opposite, Lattice, EMPTY};
use crate::material::MaterialId;

/// Voxel flag: never moves (junction with the rest of the building).
pub const FIXED: u8 = 1;
/// Voxel flag: no longer linked through intact springs to a fixed voxel.
pub const LOOSE: u8 = 2;
/// Voxel flag: has a face open to the air, so rain and drying act on it.
pub const EXPOSED: u8 = 4;
/// Voxel flag: has fallen off the wall; kept for the record, out of the simulation.
pub const FALLEN: u8 = 8;
/// Voxel flag: damaged by freezing above the critical saturation (springs weakened).
pub const FROST_DAMAGED: u8 = 16;

/// Bytes of state per voxel: material, flags, piece, cell, position, velocity, saturation,
/// growth, energy, spring mask; plus the mechanics' per-voxel arrays in
/// [`crate::springs::SolverState`] (rest-length scale, stamp, touch, anchor, kernel key).
pub const BYTES_PER_VOXEL: usize = 1 + 1 + 4 + 4 + 12 + 12 + 4 + 4 + 4 + 4 + 5 * 4;

/// Identifier of a voxel.
pub type VoxelId = u32;

/// All voxels of a run.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VoxelSet {
    /// Material code (`MaterialId as u8`).
    pub material: Vec<u8>,
    /// Bit flags (`FIXED`, `LOOSE`, `EXPOSED`, `FALLEN`, `FROST_DAMAGED`).
    pub flags: Vec<u8>,
    /// Brick (rigid cluster) the voxel belongs to; 0 = none.
    pub piece: Vec<u32>,
    /// Home lattice cell.
    pub cell: Vec<u32>,
    /// Current position in patch coordinates, m.
    pub pos: Vec<[f32; 3]>,
    /// Velocity, m/s (or the last displacement of the quasi-static solver).
    pub vel: Vec<[f32; 3]>,
    /// Water saturation s ∈ [0, 1]: water volume / (θ_s·h³).
    pub saturation: Vec<f32>,
    /// Volumetric growth g ≥ 1 of a swelling voxel (rust, ice).
    pub growth: Vec<f32>,
    /// Energy e ≥ 0: product volume (in voxel volumes) the voxel may still create.
    pub energy: Vec<f32>,
    /// Intact-spring mask over the 18 lattice neighbours.
    pub springs: Vec<u32>,
}

impl VoxelSet {
    /// Number of voxels ever created (fallen included).
    #[inline]
    pub fn len(&self) -> usize {
        self.material.len()
    }

    /// Whether there are none.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.material.is_empty()
    }

    /// Material of voxel `v`.
    #[inline]
    pub fn material_of(&self, v: usize) -> MaterialId {
        MaterialId::from_u8(self.material[v]).expect("valid material code")
    }

    /// Whether `v` is still part of the wall (not fallen).
    #[inline]
    pub fn in_wall(&self, v: usize) -> bool {
        self.flags[v] & FALLEN == 0
    }

    /// Appends a voxel at rest in `cell` and returns its id. Springs are not linked; call
    /// [`VoxelSet::link_springs`].
    pub fn push(&mut self, material: MaterialId, cell: u32, pos: [f32; 3]) -> VoxelId {
        let id = self.len() as VoxelId;
        self.material.push(material as u8);
        self.flags.push(0);
        self.piece.push(0);
        self.cell.push(cell);
        self.pos.push(pos);
        self.vel.push([0.0; 3]);
        self.saturation.push(0.0);
        self.growth.push(1.0);
        self.energy.push(0.0);
        self.springs.push(0);
        id
    }

    /// Links voxel `v` by intact springs to every voxel in its 18 neighbouring cells (both
    /// ends' bits), as for a voxel newly placed in `lattice`.
    pub fn link_springs(&mut self, lattice: &Lattice, v: VoxelId) {
        let cell = self.cell[v as usize] as usize;
        for k in 0..crate::lattice::NEIGHBOURS {
            if let Some(n) = lattice.neighbour(cell, k) {
                let w = lattice.occupancy[n];
                if w != EMPTY && self.in_wall(w as usize) {
                    self.springs[v as usize] |= 1 << k;
                    self.springs[w as usize] |= 1 << opposite(k);
                }
            }
        }
    }

    /// Breaks the spring of `v` in direction `k`, whose other end is `w` (its lattice
    /// neighbour in that direction), at both ends.
    #[inline]
    pub fn break_spring(&mut self, v: VoxelId, w: VoxelId, k: usize) {
        self.springs[v as usize] &= !(1 << k);
        self.springs[w as usize] &= !(1 << opposite(k));
    }

    /// Intact springs, each counted once.
    pub fn intact_springs(&self) -> u64 {
        self.springs
            .iter()
            .map(|m| m.count_ones() as u64)
            .sum::<u64>()
            / 2
    }

    /// Bytes held by the arrays (capacity).
    pub fn heap_bytes(&self) -> usize {
        self.material.capacity()
            + self.flags.capacity()
            + 4 * (self.piece.capacity() + self.cell.capacity())
            + 12 * (self.pos.capacity() + self.vel.capacity())
            + 4 * (self.saturation.capacity()
                + self.growth.capacity()
                + self.energy.capacity()
                + self.springs.capacity())
    }
}
