//! Stage 4 — springs: relax the spring network towards equilibrium under growth and gravity
//! (paper §4.2, Eq. 1–3; DESIGN §7).
//!
//! Weathering is quasi-static, so instead of integrating Eq. 1 with a time step we solve its
//! static limit Σ f_i + m_i·g = 0 by warm-started, coloured, non-linear Gauss–Seidel: each
//! voxel in turn moves by its residual force over its summed spring stiffness,
//!
//! ```text
//! Δx_i = (Σ_j f'_ij + m_i·g) / Σ_j k'_ij,     f'_ij = t·k·(|d| − L)·d/|d|   (Eq. 2, 3)
//! ```
//!
//! with d = x_j − x_i and L the rest length (lattice offset × h × the mean of the two ends'
//! linear growth g^⅓, see [`crate::expansion`]). Σk' bounds the largest eigenvalue of the
//! voxel's 3×3 stiffness block (material part k·nnᵀ plus geometric part ≤ k·(I − nnᵀ)), so
//! the update never overshoots: it is stable for any stiffness, time step or material.
//!
//! The parity 8-colouring (ix%2, iy%2, kz%2) makes the 18-neighbour update conflict-free:
//! voxels of one colour are updated in parallel (gather only, fixed order), colours in turn.
//! Only *active* blocks of 8³ cells ([`crate::blocks`]) are swept: those holding voxels seeded
//! by the other stages (growth changed, springs broke, voxels created) and voxels whose last
//! update exceeded `mechanics.tolerance_m` (the force threshold of paper §4.2), with the
//! blocks within a spring's reach of them. Unconverged voxels carry over to the next step
//! (warm start), so the cost follows the active region, not the wall.

use rayon::prelude::*;

use crate::blocks::{BlockGrid, BLOCK};
use crate::lattice::{rest_factor, Lattice, EMPTY, NEIGHBOURS, OFFSETS};
use crate::material::{MaterialId, MaterialTable, MATERIAL_COUNT};
use crate::scene::MechanicsParams;
use crate::sim::StepContext;
use crate::state::State;
use crate::voxel::{VoxelSet, FALLEN, FIXED, FROST_DAMAGED};

/// Most non-finite reports kept (the count goes on).
const MAX_REPORTS: usize = 16;

/// A non-finite value caught in a stage: where, and for which voxel.
#[derive(Clone, Debug, PartialEq)]
pub struct NonFiniteReport {
    pub stage: &'static str,
    pub step: u64,
    pub voxel: u32,
}

/// Stiffness and break strain of every pair of materials (DESIGN §7).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairTable {
    /// Spring constant t·E_ab·h within one material (and one brick), N/m.
    pub k_same: [f32; MATERIAL_COUNT],
    /// Break strain f_t / E within one material.
    pub eps_same: [f32; MATERIAL_COUNT],
    /// Spring constant across an interface, N/m.
    pub k_iface: [[f32; MATERIAL_COUNT]; MATERIAL_COUNT],
    /// Break strain across an interface.
    pub eps_iface: [[f32; MATERIAL_COUNT]; MATERIAL_COUNT],
    /// Mass of a voxel, kg.
    pub mass: [f32; MATERIAL_COUNT],
    /// Factor on k and ε_b at frost-damaged voxels.
    pub damage: f32,
}

impl PairTable {
    /// The table for these materials, mechanics parameters and voxel edge `h` (m).
    ///
    /// k = t·E_ab·h with E_ab = 2E_aE_b/(E_a + E_b) (two half-springs in series); within one
    /// material ε_b = f_t/E; across an interface ε_b = ratio·min(ε_a, ε_b).
    pub fn new(materials: &MaterialTable, m: &MechanicsParams, h: f64) -> PairTable {
        let mut t = PairTable {
            k_same: [0.0; MATERIAL_COUNT],
            eps_same: [0.0; MATERIAL_COUNT],
            k_iface: [[0.0; MATERIAL_COUNT]; MATERIAL_COUNT],
            eps_iface: [[0.0; MATERIAL_COUNT]; MATERIAL_COUNT],
            mass: [0.0; MATERIAL_COUNT],
            damage: m.frost_damage_factor as f32,
        };
        for a in MaterialId::ALL {
            let pa = materials.get(a);
            t.k_same[a.index()] = (m.transmission_same * pa.young_modulus_pa * h) as f32;
            t.eps_same[a.index()] = pa.break_strain() as f32;
            t.mass[a.index()] = (pa.density_kg_m3 * h * h * h) as f32;
            for b in MaterialId::ALL {
                let pb = materials.get(b);
                let e = 2.0 * pa.young_modulus_pa * pb.young_modulus_pa
                    / (pa.young_modulus_pa + pb.young_modulus_pa);
                t.k_iface[a.index()][b.index()] = (m.transmission_interface * e * h) as f32;
                t.eps_iface[a.index()][b.index()] =
                    (m.interface_strength_ratio * pa.break_strain().min(pb.break_strain())) as f32;
            }
        }
        t
    }

    /// (k, ε_b) of the spring between voxels `a` and `b`.
    #[inline(always)]
    pub fn pair(&self, v: &VoxelSet, a: usize, b: usize) -> (f32, f32) {
        let (ma, mb) = (mech_material(v, a), mech_material(v, b));
        let (mut k, mut eps) = if ma == mb && v.piece[a] == v.piece[b] {
            (self.k_same[ma], self.eps_same[ma])
        } else {
            (self.k_iface[ma][mb], self.eps_iface[ma][mb])
        };
        if (v.flags[a] | v.flags[b]) & FROST_DAMAGED != 0 {
            k *= self.damage;
            eps *= self.damage;
        }
        (k, eps)
    }
}

/// The material whose stiffness and strength voxel `i` has: a corroding voxel (rust that
/// still holds iron, energy > 0) is carried by its steel core and counts as iron; fully
/// corroded rust counts as rust (docs/MODEL.md, "Corroding voxels").
#[inline]
pub fn mech_material(v: &VoxelSet, i: usize) -> usize {
    let m = v.material[i];
    if m == MaterialId::Rust as u8 && v.energy[i] > 0.0 {
        MaterialId::Iron as usize
    } else {
        m as usize
    }
}

/// Persistent state of the solver and the per-voxel scratch the mechanics stages share.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct SolverState {
    /// Linear growth g^⅓ per voxel (the rest-length scale), kept by [`crate::expansion`].
    pub rest_scale: Vec<f32>,
    /// Dedupe stamp per voxel (active-set building, connectivity searches).
    pub stamp: Vec<u32>,
    /// Current value of `stamp` meaning "seen".
    pub epoch: u32,
    /// Step stamp (step + 1) of the last step each voxel was updated in.
    pub touch: Vec<u32>,
    /// Step stamp of the last step each voxel was found anchored (connectivity).
    pub anchor: Vec<u32>,
    /// Voxels whose growth g changed since the last expansion stage (reactions, growth).
    pub grown: Vec<u32>,
    /// Voxels whose forces changed outside the solver (growth, breaks, new voxels); they and
    /// their neighbours are updated next.
    pub seeds: Vec<u32>,
    /// Voxels left unconverged at the end of the last step.
    pub residual: Vec<u32>,
    /// Voxels updated in the current step (ascending), and where each started the step.
    pub touched: Vec<u32>,
    pub touched_start: Vec<[f32; 3]>,
    /// Voxels updated in the previous step (their velocity is reset when not updated now).
    pub prev_touched: Vec<u32>,
    /// Ends of the springs broken in the current step (for connectivity).
    pub broken_ends: Vec<u32>,
    /// Springs debonded by stages before breakage in this step (rust's host bonds), and
    /// their ends; breakage counts them with its own so that connectivity sees them.
    pub debonded: u64,
    pub debonded_ends: Vec<u32>,
    /// Material pair table, built on first use.
    #[serde(skip)]
    pub pairs: Option<PairTable>,
    /// Non-finite values caught so far, and the first few reports.
    pub nonfinite_count: u64,
    #[serde(skip)]
    pub nonfinite: Vec<NonFiniteReport>,
    /// Sweeps done and voxels updated in the last step (diagnostics).
    pub last_sweeps: u32,
    pub last_updates: u64,
    /// Springs and contacts whose force the solver evaluated in the last step.
    #[serde(skip)]
    pub last_spring_evals: u64,
    /// Per-voxel key of the relaxation kernel (material, flags, piece), rebuilt each step.
    #[serde(skip)]
    pub key: Vec<u32>,
    /// The block grid of the active region (and its marks).
    #[serde(skip)]
    pub blocks: Option<BlockGrid>,
}

impl SolverState {
    /// Grows the per-voxel arrays to `n` voxels.
    pub fn sync(&mut self, voxels: &VoxelSet) {
        let n = voxels.len();
        if self.rest_scale.len() < n {
            let start = self.rest_scale.len();
            self.rest_scale
                .extend((start..n).map(|v| voxels.growth[v].max(1.0).cbrt()));
        }
        self.stamp.resize(n, 0);
        self.touch.resize(n, 0);
        self.anchor.resize(n, 0);
    }

    /// Records a non-finite value found by `stage` at `voxel`.
    pub fn report_nonfinite(&mut self, stage: &'static str, step: u64, voxel: u32) {
        self.nonfinite_count += 1;
        if self.nonfinite.len() < MAX_REPORTS {
            self.nonfinite.push(NonFiniteReport { stage, step, voxel });
        }
    }

    /// A fresh stamp value.
    pub fn next_epoch(&mut self) -> u32 {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.stamp.iter_mut().for_each(|s| *s = 0);
            self.epoch = 1;
        }
        self.epoch
    }
}

/// Breaks the springs between rust voxel `v` and its neighbours that are neither rust nor
/// iron: corrosion products have no tensile bond to the host (they push it through contact,
/// see [`run`]), while rust stays bonded to rust and to the steel it grows from.
pub fn debond_rust(lattice: &Lattice, voxels: &mut VoxelSet, solver: &mut SolverState, v: u32) {
    let stride = strides(lattice);
    for k in 0..NEIGHBOURS {
        if let Some(w) = partner(lattice, voxels, &stride, v as usize, k) {
            let m = voxels.material[w];
            if m != MaterialId::Rust as u8 && m != MaterialId::Iron as u8 {
                voxels.break_spring(lattice, v, k);
                solver.debonded += 1;
                solver.debonded_ends.push(v);
                solver.debonded_ends.push(w as u32);
                solver.seeds.push(w as u32);
            }
        }
    }
}

/// Cell-index offset of each lattice direction.
pub fn strides(lattice: &Lattice) -> [isize; NEIGHBOURS] {
    let mut s = [0isize; NEIGHBOURS];
    for (k, o) in OFFSETS.iter().enumerate() {
        s[k] = o[0] as isize
            + lattice.nx as isize * (o[1] as isize + lattice.ny as isize * o[2] as isize);
    }
    s
}

/// The partner of voxel `v` across its intact spring `k`, if that spring is intact at both ends.
#[inline]
pub fn partner(
    lattice: &Lattice,
    voxels: &VoxelSet,
    stride: &[isize; NEIGHBOURS],
    v: usize,
    k: usize,
) -> Option<usize> {
    if voxels.springs[v] & (1 << k) == 0 {
        return None;
    }
    let c = (voxels.cell[v] as isize + stride[k]) as usize;
    let w = *lattice.occupancy.get(c)?;
    if w == crate::lattice::EMPTY || voxels.springs[w as usize] & (1 << (k ^ 1)) == 0 {
        return None;
    }
    Some(w as usize)
}

/// Whether the solver moves voxel `v` (not fixed or fallen).
#[inline]
pub fn movable(voxels: &VoxelSet, v: usize) -> bool {
    voxels.flags[v] & (FIXED | FALLEN) == 0
}

/// The voxel (in the wall) whose home is the lattice neighbour of `cell` — at lattice
/// coordinates `(ix, iy, kz)` — in direction `k`, bounds checked.
#[inline]
pub fn contact(
    lattice: &Lattice,
    voxels: &VoxelSet,
    stride: &[isize; NEIGHBOURS],
    cell: usize,
    (ix, iy, kz): (usize, usize, usize),
    k: usize,
) -> Option<usize> {
    let o = OFFSETS[k];
    let ok = |i: usize, d: i32, n: usize| (d >= 0 || i > 0) && (d <= 0 || i + 1 < n);
    if !(ok(ix, o[0], lattice.nx) && ok(iy, o[1], lattice.ny) && ok(kz, o[2], lattice.nk())) {
        return None;
    }
    let w = lattice.occupancy[(cell as isize + stride[k]) as usize];
    (w != crate::lattice::EMPTY && voxels.flags[w as usize] & FALLEN == 0).then_some(w as usize)
}

/// Strain (|d| − L)/L of the spring between `v` and `w` in direction `k`.
#[inline]
pub fn strain(voxels: &VoxelSet, rest_scale: &[f32], h: f32, v: usize, w: usize, k: usize) -> f32 {
    let (a, b) = (voxels.pos[v], voxels.pos[w]);
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let rest = rest_factor(k) * h * 0.5 * (rest_scale[v] + rest_scale[w]);
    (len - rest) / rest
}

/// The force on voxel `v` (at its position) from its neighbour `w` in direction `k`, and the
/// spring constant: paper Eq. 2 with the transmission factor of Eq. 3 folded into k. A broken
/// spring still carries compression (cracked material in contact); `None` when it carries
/// nothing.
#[inline(always)]
pub fn spring_force(
    voxels: &VoxelSet,
    pairs: &PairTable,
    rest_scale: &[f32],
    h: f32,
    v: usize,
    w: usize,
    k: usize,
) -> Option<([f32; 3], f32)> {
    let intact = voxels.springs[v] & (1 << k) != 0 && voxels.springs[w] & (1 << (k ^ 1)) != 0;
    let (kk, _) = pairs.pair(voxels, v, w);
    let rest = rest_factor(k) * h * 0.5 * (rest_scale[v] + rest_scale[w]);
    pair_force(voxels.pos[v], voxels.pos[w], rest, kk, intact).map(|f| (f, kk))
}

/// The force on an end at `x` from the other end at `y` of a spring of constant `kk` and
/// rest length `rest` (Eq. 2); a broken spring (`intact` false) only pushes.
#[inline(always)]
pub fn pair_force(x: [f32; 3], y: [f32; 3], rest: f32, kk: f32, intact: bool) -> Option<[f32; 3]> {
    let d = [y[0] - x[0], y[1] - x[1], y[2] - x[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if !intact && len >= rest {
        return None;
    }
    let s = kk * (len - rest) / len;
    Some([s * d[0], s * d[1], s * d[2]])
}

/// Bits of the solver's per-voxel key ([`build_keys`]): the mechanical material
/// ([`mech_material`]), frost damage, whether the voxel is out of the wall or held still,
/// whether it is relaxed with a rigid brick, and the brick (piece) id in the high bits. Two
/// ends share k_same when their keys agree on material and piece.
const KEY_MAT: u32 = 0xF;
const KEY_FROST: u32 = 1 << 4;
const KEY_GONE: u32 = 1 << 5;
const KEY_STILL: u32 = 1 << 6;
const KEY_RIGID: u32 = 1 << 7;
const KEY_PIECE_SHIFT: u32 = 8;
const KEY_PIECE_MAX: u32 = u32::MAX >> KEY_PIECE_SHIFT;
const KEY_SAME: u32 = KEY_MAT | (KEY_PIECE_MAX << KEY_PIECE_SHIFT);

/// Spring constants by the low five key bits of the two ends (material and frost damage),
/// from the [`PairTable`]: the same products, so the solver sees the same k bit for bit.
#[derive(Clone, Debug)]
struct Stiffness {
    same: [f32; 32],
    iface: [[f32; 32]; 32],
}

impl Stiffness {
    fn new(p: &PairTable) -> Stiffness {
        let mut s = Stiffness {
            same: [0.0; 32],
            iface: [[0.0; 32]; 32],
        };
        for a in 0..32usize {
            let (ma, fa) = (a & KEY_MAT as usize, a & KEY_FROST as usize != 0);
            if ma >= MATERIAL_COUNT {
                continue;
            }
            s.same[a] = if fa {
                p.k_same[ma] * p.damage
            } else {
                p.k_same[ma]
            };
            for b in 0..32usize {
                let (mb, fb) = (b & KEY_MAT as usize, b & KEY_FROST as usize != 0);
                if mb >= MATERIAL_COUNT {
                    continue;
                }
                let k = p.k_iface[ma][mb];
                s.iface[a][b] = if fa || fb { k * p.damage } else { k };
            }
        }
        s
    }
}

/// Rebuilds the per-voxel keys (in parallel); `rigid` says which voxels a rigid brick carries.
/// Returns whether some piece id is too large for the key, in which case piece equality is
/// checked on the piece array itself.
fn build_keys(
    voxels: &VoxelSet,
    is_rigid: impl Fn(usize) -> bool + Sync,
    key: &mut Vec<u32>,
) -> bool {
    key.resize(voxels.len(), 0);
    key.par_chunks_mut(4096)
        .enumerate()
        .map(|(c, chunk)| {
            let mut wide = false;
            for (j, kv) in chunk.iter_mut().enumerate() {
                let v = c * 4096 + j;
                let f = voxels.flags[v];
                let p = voxels.piece[v];
                wide |= p > KEY_PIECE_MAX;
                *kv = mech_material(voxels, v) as u32
                    | if f & FROST_DAMAGED != 0 { KEY_FROST } else { 0 }
                    | if f & FALLEN != 0 { KEY_GONE } else { 0 }
                    | if f & (FIXED | FALLEN) != 0 {
                        KEY_STILL
                    } else {
                        0
                    }
                    | if is_rigid(v) { KEY_RIGID } else { 0 }
                    | (p & KEY_PIECE_MAX) << KEY_PIECE_SHIFT;
            }
            wide
        })
        .reduce(|| false, |a, b| a | b)
}

/// A raw pointer shared by the workers of one pass over the blocks of one parity colour. Each
/// voxel is written only by the worker that owns its block, and a block reads only its own
/// voxels and those of its neighbour blocks, which have other colours and are not swept in
/// the same pass, so the writes of a pass never alias a read or another write.
#[derive(Clone, Copy)]
struct Shared<T>(*mut T);
// SAFETY: see the type's doc; the pointer is used only inside one colour pass, during which
// the owning vectors are not otherwise accessed.
unsafe impl<T> Send for Shared<T> {}
unsafe impl<T> Sync for Shared<T> {}

/// Bits of the lattice directions that stay inside the lattice, by the position class of a
/// cell along one axis (bit 0: first cell, bit 1: last cell).
fn inside_masks(axis: usize) -> [u32; 4] {
    let mut m = [0u32; 4];
    for (c, mask) in m.iter_mut().enumerate() {
        for (k, o) in OFFSETS.iter().enumerate() {
            let out = (c & 1 != 0 && o[axis] < 0) || (c & 2 != 0 && o[axis] > 0);
            if !out {
                *mask |= 1 << k;
            }
        }
    }
    m
}

/// What one block's pass over one colour produced.
#[derive(Default)]
struct BlockOut {
    /// Marks for the next sweep (see [`crate::blocks`]).
    mask: u32,
    /// Voxels updated for the first time this step, with their start positions.
    touched: Vec<(u32, [f32; 3])>,
    /// Voxels of rigid bricks met in the block (relaxed with their brick).
    rigid: Vec<u32>,
    /// Voxels whose update was not finite (left where they were).
    bad: Vec<u32>,
    /// Voxels that moved by more than the tolerance (kept only in the last sweep).
    moved: Vec<u32>,
    updates: u64,
    evals: u64,
}

/// The per-voxel relaxation kernel and what it reads.
struct Kernel<'a> {
    lattice: &'a Lattice,
    blocks: &'a BlockGrid,
    key: &'a [u32],
    springs: &'a [u32],
    material: &'a [u8],
    piece: &'a [u32],
    rest_scale: &'a [f32],
    pos: Shared<[f32; 3]>,
    touch: Shared<u32>,
    stiff: &'a Stiffness,
    mass: [f32; MATERIAL_COUNT],
    stride: [isize; NEIGHBOURS],
    /// Rest length per direction over the sum of the ends' rest scales: rest_factor·h/2.
    half_rest: [f32; NEIGHBOURS],
    inside: [[u32; 4]; 3],
    wide_pieces: bool,
    g: f32,
    tol: f32,
    step_stamp: u32,
}

impl Kernel<'_> {
    /// Position of voxel `w`.
    #[inline(always)]
    fn pos(&self, w: usize) -> [f32; 3] {
        // SAFETY: w < voxels.len(); see [`Shared`] for why the read does not race.
        unsafe { *self.pos.0.add(w) }
    }

    /// Spring constant between ends with keys `kv`, `kw`.
    #[inline(always)]
    fn stiffness(&self, kv: u32, kw: u32, v: usize, w: usize) -> f32 {
        let (a, b) = ((kv & 0x1F) as usize, (kw & 0x1F) as usize);
        let same =
            (kv ^ kw) & KEY_SAME == 0 && (!self.wide_pieces || self.piece[v] == self.piece[w]);
        if same {
            self.stiff.same[a | b]
        } else {
            self.stiff.iface[a][b]
        }
    }

    /// One update of voxel `v` at `cell`, whose in-lattice directions are `inside`: the new
    /// position, the update's length and the forces evaluated (as [`spring_force`]).
    #[inline(always)]
    fn relax(&self, v: usize, cell: usize, inside: u32) -> ([f32; 3], f32, u32) {
        let kv = self.key[v];
        let x = self.pos(v);
        let rv = self.rest_scale[v];
        let sv = self.springs[v];
        let mut f = [0.0f32, -self.mass[self.material[v] as usize] * self.g, 0.0];
        let mut ksum = 0.0f32;
        let mut evals = 0u32;
        let occ = &self.lattice.occupancy;
        let mut dirs = inside;
        while dirs != 0 {
            let k = dirs.trailing_zeros() as usize;
            dirs &= dirs - 1;
            let w = occ[(cell as isize + self.stride[k]) as usize];
            if w == EMPTY {
                continue;
            }
            let w = w as usize;
            let kw = self.key[w];
            if kw & KEY_GONE != 0 {
                continue;
            }
            let intact = (sv >> k) & (self.springs[w] >> (k ^ 1)) & 1 != 0;
            let rest = self.half_rest[k] * (rv + self.rest_scale[w]);
            let kk = self.stiffness(kv, kw, v, w);
            let Some(fk) = pair_force(x, self.pos(w), rest, kk, intact) else {
                continue;
            };
            f[0] += fk[0];
            f[1] += fk[1];
            f[2] += fk[2];
            ksum += kk;
            evals += 1;
        }
        if ksum <= 0.0 {
            return (x, 0.0, evals);
        }
        let dx = [f[0] / ksum, f[1] / ksum, f[2] / ksum];
        let n = (dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]).sqrt();
        ([x[0] + dx[0], x[1] + dx[1], x[2] + dx[2]], n, evals)
    }

    /// Updates, in place, the movable voxels of block `b`: a Gauss–Seidel sweep over the
    /// block, parity colour by parity colour, each in lattice order.
    fn sweep_block(&self, b: usize, keep_moved: bool) -> BlockOut {
        let l = self.lattice;
        let (bx, by, bz) = self.blocks.coords(b);
        let (x0, y0, z0) = (bx * BLOCK, by * BLOCK, bz * BLOCK);
        let (x1, y1, z1) = (
            (x0 + BLOCK).min(l.nx),
            (y0 + BLOCK).min(l.ny),
            (z0 + BLOCK).min(l.nk()),
        );
        let class = |i: usize, n: usize| (i == 0) as usize | ((i + 1 == n) as usize) << 1;
        let mut out = BlockOut::default();
        for colour in 0..8 {
            for kz in (z0 + ((colour >> 2) & 1)..z1).step_by(2) {
                let mz = self.inside[2][class(kz, l.nk())];
                for iy in (y0 + ((colour >> 1) & 1)..y1).step_by(2) {
                    let myz = mz & self.inside[1][class(iy, l.ny)];
                    let row = l.nx * (iy + l.ny * kz);
                    for ix in (x0 + (colour & 1)..x1).step_by(2) {
                        let cell = row + ix;
                        let v = l.occupancy[cell];
                        if v == EMPTY {
                            continue;
                        }
                        let v = v as usize;
                        let kv = self.key[v];
                        if kv & (KEY_STILL | KEY_RIGID) != 0 {
                            if kv & KEY_STILL == 0 {
                                out.rigid.push(v as u32);
                            }
                            continue;
                        }
                        let inside = myz & self.inside[0][class(ix, l.nx)];
                        let (p, n, e) = self.relax(v, cell, inside);
                        out.updates += 1;
                        out.evals += e as u64;
                        if !(p[0].is_finite()
                            && p[1].is_finite()
                            && p[2].is_finite()
                            && n.is_finite())
                        {
                            out.bad.push(v as u32);
                            continue;
                        }
                        if n <= 0.0 {
                            continue;
                        }
                        // SAFETY: voxel v is in block b and of this colour: only this worker
                        // touches its position and stamp in this pass (see [`Shared`]).
                        unsafe {
                            let t = self.touch.0.add(v);
                            if *t != self.step_stamp {
                                *t = self.step_stamp;
                                out.touched.push((v as u32, self.pos(v)));
                            }
                            *self.pos.0.add(v) = p;
                        }
                        if n > self.tol {
                            out.mask |= self.blocks.near_mask((ix, iy, kz));
                            if keep_moved {
                                out.moved.push(v as u32);
                            }
                        }
                    }
                }
            }
        }
        out
    }
}

/// Runs the springs stage for one step.
///
/// Active blocks ([`crate::blocks`]) are swept in eight passes, one per parity colour of the
/// block coordinates; within a pass, blocks are swept in parallel and in place (no two blocks
/// of a pass are neighbours, so none reads what another writes), each block in a fixed
/// order, so the result does not depend on the thread count.
pub fn run(state: &mut State, ctx: &StepContext) {
    let mp = &ctx.scene.mechanics;
    let State {
        lattice,
        voxels,
        solver,
        rigid,
        ..
    } = state;
    solver.sync(voxels);
    if solver.pairs.is_none() {
        solver.pairs = Some(PairTable::new(ctx.materials, mp, lattice.h));
    }
    if !solver.blocks.as_ref().is_some_and(|b| b.fits(lattice)) {
        solver.blocks = Some(BlockGrid::new(lattice));
    }
    let stride = strides(lattice);
    let h = lattice.h as f32;
    let g = mp.gravity_m_s2 as f32;
    // Positions are f32 in patch coordinates, so they resolve ~ε·extent (6e-8 m at 0.9 m):
    // below that, updates are rounding noise and would keep the whole wall active.
    let extent = lattice.nx.max(lattice.ny).max(lattice.nk()) as f32 * h;
    let tol = (mp.tolerance_m as f32).max(f32::EPSILON * extent);
    let step_stamp = (ctx.step as u32).wrapping_add(1);
    let pairs = solver.pairs.as_ref().expect("built above").clone();
    let stiff = Stiffness::new(&pairs);

    rigid.build(ctx, lattice, voxels);
    let mut key = std::mem::take(&mut solver.key);
    let wide_pieces = build_keys(voxels, |v| rigid.brick_of(voxels, v).is_some(), &mut key);

    // The first step: every block is swept once (gravity and any initial growth); later,
    // the blocks of the voxels left unconverged and of those changed by other stages.
    let mut grid = solver.blocks.take().expect("built above");
    if ctx.step == 0 && solver.residual.is_empty() {
        grid.mark_all();
    }
    for &v in solver.residual.iter().chain(&solver.seeds) {
        if let Some(&c) = voxels.cell.get(v as usize) {
            grid.mark_cell(lattice.coords(c as usize));
        }
    }
    solver.seeds.clear();
    let mut active = grid.take_active();

    let prev = std::mem::take(&mut solver.touched);
    solver.touched_start.clear();
    let mut touched: Vec<u32> = Vec::new();
    let mut residual: Vec<u32> = Vec::new();
    let mut sweeps = 0;
    let mut updates = 0u64;
    let mut evals = 0u64;
    let mut mass = [0.0f32; MATERIAL_COUNT];
    for (m, p) in mass.iter_mut().zip(&pairs.mass) {
        *m = *p;
    }
    let mut half_rest = [0.0f32; NEIGHBOURS];
    for (k, r) in half_rest.iter_mut().enumerate() {
        *r = rest_factor(k) * h * 0.5;
    }
    let inside = [inside_masks(0), inside_masks(1), inside_masks(2)];
    for sweep in 0..mp.iterations {
        if active.is_empty() {
            break;
        }
        sweeps += 1;
        let last = sweep + 1 == mp.iterations;
        let mut rigid_voxels: Vec<u32> = Vec::new();
        let mut by_colour: [Vec<u32>; 8] = Default::default();
        for &b in &active {
            let (x, y, z) = grid.coords(b as usize);
            by_colour[(x & 1) | (y & 1) << 1 | (z & 1) << 2].push(b);
        }
        for blocks in &by_colour {
            let outs: Vec<BlockOut> = {
                let kern = Kernel {
                    lattice,
                    blocks: &grid,
                    key: &key,
                    springs: &voxels.springs,
                    material: &voxels.material,
                    piece: &voxels.piece,
                    rest_scale: &solver.rest_scale,
                    pos: Shared(voxels.pos.as_mut_ptr()),
                    touch: Shared(solver.touch.as_mut_ptr()),
                    stiff: &stiff,
                    mass,
                    stride,
                    half_rest,
                    inside,
                    wide_pieces,
                    g,
                    tol,
                    step_stamp,
                };
                blocks
                    .par_iter()
                    .map(|&b| kern.sweep_block(b as usize, last))
                    .collect()
            };
            for (&b, o) in blocks.iter().zip(outs) {
                grid.mark(b as usize, o.mask);
                updates += o.updates;
                evals += o.evals;
                for (v, p) in o.touched {
                    touched.push(v);
                    solver.touched_start.push(p);
                }
                for v in o.bad {
                    solver.report_nonfinite("springs", ctx.step, v);
                }
                rigid_voxels.extend_from_slice(&o.rigid);
                residual.extend_from_slice(&o.moved);
            }
        }
        // Rigid bricks (crate::rigid) are relaxed whole after the sweep.
        let bricks = rigid.take_active(ctx, lattice, voxels, &mut rigid_voxels);
        let mut moved: Vec<u32> = Vec::new();
        rigid.relax(
            ctx,
            &bricks,
            lattice,
            voxels,
            solver,
            &pairs,
            tol,
            &mut touched,
            &mut moved,
        );
        for &v in &moved {
            grid.mark_cell(lattice.coords(voxels.cell[v as usize] as usize));
        }
        if last {
            residual.extend_from_slice(&moved);
        }
        active = grid.take_active();
    }
    if active.is_empty() {
        residual.clear();
    }
    residual.sort_unstable();
    residual.dedup();
    solver.residual = residual;
    solver.last_sweeps = sweeps;
    solver.last_updates = updates;
    solver.last_spring_evals = evals;
    solver.key = key;
    solver.blocks = Some(grid);

    // Velocities: the displacement over the step for updated voxels, zero for the rest.
    let dt = ctx.dt as f32;
    for &v in &prev {
        if solver.touch[v as usize] != step_stamp {
            voxels.vel[v as usize] = [0.0; 3];
        }
    }
    for (i, &v) in touched.iter().enumerate() {
        let (a, b) = (solver.touched_start[i], voxels.pos[v as usize]);
        voxels.vel[v as usize] = [(b[0] - a[0]) / dt, (b[1] - a[1]) / dt, (b[2] - a[2]) / dt];
    }
    // Keep `touched` ascending for breakage, with the start positions alongside.
    let mut order: Vec<usize> = (0..touched.len()).collect();
    order.par_sort_unstable_by_key(|&i| touched[i]);
    solver.touched_start = order.iter().map(|&i| solver.touched_start[i]).collect();
    solver.touched = order.iter().map(|&i| touched[i]).collect();
    solver.prev_touched = prev;
}

/// Kinetic energy Σ ½·m·|v|² of the voxels updated in the last step, J (the quasi-static
/// solver's velocity is the step's displacement over dt).
pub fn kinetic_energy_j(state: &State, materials: &MaterialTable) -> f64 {
    let v = &state.voxels;
    let h3 = state.lattice.h.powi(3);
    state
        .solver
        .touched
        .iter()
        .map(|&i| {
            let i = i as usize;
            let m = materials.by_code(v.material[i]).density_kg_m3 * h3;
            let u = v.vel[i];
            0.5 * m
                * (u[0] as f64 * u[0] as f64
                    + u[1] as f64 * u[1] as f64
                    + u[2] as f64 * u[2] as f64)
        })
        .sum()
}
