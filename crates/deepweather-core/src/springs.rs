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

use crate::bits::ones;
use crate::blocks::{BlockGrid, CellMask, BLOCK};
use crate::lattice::{opposite, rest_factor, Lattice, EMPTY, NEIGHBOURS, OFFSETS};
use crate::material::{MaterialId, MaterialTable, MATERIAL_COUNT};
use crate::phases;
use crate::prefetch::{prefetch, prefetch_raw};
use crate::scene::MechanicsParams;
use crate::sim::StepContext;
#[cfg(target_arch = "x86_64")]
use crate::simd::{Avx2, Simd, Sse};
use crate::state::{EventCounters, State};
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
        self.pair_of(PairEnd::of(v, a), PairEnd::of(v, b))
    }

    /// [`PairTable::pair`] of two ends read beforehand (one end's read once for all its
    /// springs).
    #[inline(always)]
    pub fn pair_of(&self, a: PairEnd, b: PairEnd) -> (f32, f32) {
        let (ma, mb) = (a.material, b.material);
        let (mut k, mut eps) = if ma == mb && a.piece == b.piece {
            (self.k_same[ma], self.eps_same[ma])
        } else {
            (self.k_iface[ma][mb], self.eps_iface[ma][mb])
        };
        if a.frost || b.frost {
            k *= self.damage;
            eps *= self.damage;
        }
        (k, eps)
    }
}

/// What [`PairTable::pair`] reads of one end of a spring.
#[derive(Clone, Copy, Debug)]
pub struct PairEnd {
    material: usize,
    piece: u32,
    frost: bool,
}

impl PairEnd {
    /// Voxel `i`'s.
    #[inline(always)]
    pub fn of(v: &VoxelSet, i: usize) -> PairEnd {
        PairEnd {
            material: mech_material(v, i),
            piece: v.piece[i],
            frost: v.flags[i] & FROST_DAMAGED != 0,
        }
    }

    /// The end a solver key `key` describes (one of [`SolverState::pair_keys`]): the same as
    /// [`PairEnd::of`] its voxel, from one word instead of four arrays.
    #[inline(always)]
    pub fn of_key(key: u32) -> PairEnd {
        PairEnd {
            material: (key & KEY_MAT) as usize,
            piece: key >> KEY_PIECE_SHIFT,
            frost: key & KEY_FROST != 0,
        }
    }
}

/// The material whose stiffness and strength voxel `i` has: a corroding voxel (rust that
/// still holds iron, energy > 0) is carried by its steel core and counts as iron; fully
/// corroded rust counts as rust (docs/MODEL.md, "Corroding voxels").
#[inline]
pub fn mech_material(v: &VoxelSet, i: usize) -> usize {
    mech_of(v.material[i], v.energy[i])
}

/// [`mech_material`] of a voxel of material code `m` and growth energy `e`.
#[inline]
fn mech_of(m: u8, e: f32) -> usize {
    if m == MaterialId::Rust as u8 && e > 0.0 {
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
    /// Voxels left unconverged at the end of the last step, each once, in the order the last
    /// sweep met them.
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
    /// The step whose springs stage built `key`, when every piece id fitted it (then a key
    /// holds all of a voxel's [`PairEnd`], [`SolverState::pair_keys`]).
    #[serde(skip)]
    pub key_step: Option<u64>,
    /// The block grid of the active region (and its marks).
    #[serde(skip)]
    pub blocks: Option<BlockGrid>,
    /// Block copies kept over the sweeps of a step.
    #[serde(skip)]
    cache: BlockCache,
    /// The widest vector build the sweep and the stats row's census may use (`None`: the
    /// CPU's widest, [`Isa::detect`]); every build gives the same bits, so this only lets
    /// tests and A/B measurements run the narrower ones on a CPU that has the wider.
    #[serde(skip)]
    pub isa_limit: Option<Isa>,
}

/// Most memory the kept block copies ([`BlockCache`]) take, bytes: 4,744 copies with their
/// [`Pre`]. The pool grows only to the blocks a step sweeps: ~31 MB in the standard-wall
/// bench, ~110 MB in large-wall's, where 78 MB (the budget until the seventeenth sitting)
/// left 7,768 of the 36,271 block sweeps of step 3 to copy their block whole (2,397 now).
const CACHE_BYTES: usize = 192 << 20;

/// Most memory the kept block copies take in a lattice of `blocks` blocks, bytes: a copy per
/// block the solver sweeps, within [`CACHE_BYTES`].
pub fn kept_copies_bytes(blocks: usize) -> usize {
    (blocks * Local::KEPT_BYTES).min(CACHE_BYTES / Local::KEPT_BYTES * Local::KEPT_BYTES)
}

/// Copies of blocks ([`Local`]) kept over the sweeps of one step: the first sweep of a block
/// in a step copies it whole ([`Kernel::fill`]); later ones re-read only the positions its
/// neighbours or the rigid bricks may have moved ([`Kernel::refresh`]), since what else it
/// holds does not change during the stage and its own cells are written through the copy.
/// Up to [`CACHE_BYTES`]; blocks beyond it are copied whole each time, with the same
/// result. Not part of the state: a clone starts empty.
#[derive(Default)]
struct BlockCache {
    /// Slot in `pool` per block, or `u32::MAX`.
    slot: Vec<u32>,
    pool: Vec<Local>,
    /// Slots handed out this step.
    used: usize,
}

impl Clone for BlockCache {
    fn clone(&self) -> BlockCache {
        BlockCache::default()
    }
}

impl std::fmt::Debug for BlockCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BlockCache({} copies)", self.pool.len())
    }
}

impl BlockCache {
    /// Forgets the copies of the last step (keeping the buffers) for `blocks` blocks.
    fn begin(&mut self, blocks: usize) {
        self.slot.clear();
        self.slot.resize(blocks, u32::MAX);
        self.used = 0;
    }

    /// The slot of block `b` and whether it is new (to be filled); `None` when the block has
    /// none and gets none (`keep` false, or the cache is full).
    fn slot_for(&mut self, b: usize, keep: bool) -> Option<(usize, bool)> {
        let s = self.slot[b];
        if s != u32::MAX {
            return Some((s as usize, false));
        }
        if !keep || self.used >= CACHE_BYTES / Local::KEPT_BYTES {
            return None;
        }
        if self.used == self.pool.len() {
            self.pool.push(Local::kept());
        }
        self.slot[b] = self.used as u32;
        self.used += 1;
        Some((self.used - 1, true))
    }
}

impl SolverState {
    /// Takes over the kept block copies' buffers of `from` (a state this one replaces), as a
    /// run keeps them from step to step: for measurements that restore a state and run a
    /// stage again ([`Clone`] leaves them behind).
    pub fn reuse_buffers(&mut self, from: &mut SolverState) {
        self.cache = std::mem::take(&mut from.cache);
    }

    /// The keys of step `step`'s springs stage, where they hold every voxel's [`PairEnd`]
    /// ([`PairEnd::of_key`]): built in that step, with every piece id in the key. The stages
    /// after the springs in a step change no material, energy, piece or frost damage before
    /// the growth stage, so until then the keys are the voxels'.
    pub fn pair_keys(&self, step: u64, voxels: usize) -> Option<&[u32]> {
        (self.key_step == Some(step) && self.key.len() == voxels).then_some(&self.key[..])
    }

    /// The vector build to use: the CPU's widest, within [`SolverState::isa_limit`].
    pub fn isa(&self) -> Isa {
        let widest = Isa::detect();
        self.isa_limit.map_or(widest, |l| l.min(widest))
    }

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
                voxels.break_spring(v, w as u32, k);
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

/// A spring listed to break: the voxel it is listed from, its direction there and the voxel
/// at its other end (the lattice neighbour in that direction).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Listed {
    pub v: u32,
    pub w: u32,
    pub k: u8,
}

/// Breaks the intact springs of `found`, one by one in order: a spring met again, from
/// either end, is already broken and skipped. Counts them in `events` (the run's and the
/// step's) and hands their ends to the solver (its broken ends and next seeds). Returns the
/// two ends of each spring broken, in order (the listed voxel first), flat.
///
/// The listings carry the other end, so a spring is intact when both ends' bits are set, as
/// [`partner`] finds it, without looking the other end up again.
pub fn break_springs(
    voxels: &mut VoxelSet,
    found: &[Vec<Listed>],
    events: &mut EventCounters,
    solver: &mut SolverState,
) -> Vec<u32> {
    let mut ends = Vec::new();
    for &Listed { v, w, k } in found.iter().flatten() {
        let k = k as usize;
        let s = &voxels.springs;
        if s[v as usize] >> k & 1 != 0 && s[w as usize] >> opposite(k) & 1 != 0 {
            voxels.break_spring(v, w, k);
            ends.extend_from_slice(&[v, w]);
        }
    }
    let n = ends.len() as u64 / 2;
    events.springs_broken += n;
    events.broken_this_step += n;
    solver.broken_ends.extend_from_slice(&ends);
    solver.seeds.extend_from_slice(&ends);
    ends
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

/// Rest length L of the spring between `v` and `w` in direction `k`, m: the lattice
/// spacing scaled by the mean of the two ends' rest scales (their growth).
#[inline(always)]
pub fn rest_length(rest_scale: &[f32], h: f32, v: usize, w: usize, k: usize) -> f32 {
    rest_length_of(k, h, rest_scale[v], rest_scale[w])
}

/// [`rest_length`] from the two ends' rest scales `rv` and `rw`.
#[inline(always)]
pub fn rest_length_of(k: usize, h: f32, rv: f32, rw: f32) -> f32 {
    rest_factor(k) * h * 0.5 * (rv + rw)
}

/// Squared length |d|² of the spring between `v` and `w`, m².
#[inline(always)]
pub fn length2(voxels: &VoxelSet, v: usize, w: usize) -> f32 {
    length2_between(voxels.pos[v], voxels.pos[w])
}

/// Squared length |b − a|² of the spring between ends at `a` and `b`, m².
#[inline(always)]
pub fn length2_between(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// Strain (|d| − L)/L of the spring between `v` and `w` in direction `k`.
#[inline]
pub fn strain(voxels: &VoxelSet, rest_scale: &[f32], h: f32, v: usize, w: usize, k: usize) -> f32 {
    let rest = rest_length(rest_scale, h, v, w, k);
    (length2(voxels, v, w).sqrt() - rest) / rest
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
    let rest = rest_length(rest_scale, h, v, w, k);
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

/// Rebuilds the per-voxel keys (in parallel); `rigid` says which pieces rigid bricks are.
/// Returns whether some piece id is too large for the key, in which case piece equality is
/// checked on the piece array itself.
fn build_keys(
    voxels: &VoxelSet,
    rigid: &crate::rigid::RigidSet,
    isa: Isa,
    key: &mut Vec<u32>,
) -> bool {
    const CHUNK: usize = 4096;
    debug_assert!(isa <= Isa::detect(), "{isa:?} on a CPU without it");
    key.resize(voxels.len(), 0);
    // Without rigid bricks (their rule is off by default) no voxel looks its piece up, and
    // the loop is compiled a second time with AVX2 where the sweep's build (`isa`) is AVX2
    // or wider (eight keys a vector); the same keys either way.
    let bricks = rigid.index_of_piece.iter().any(|&i| i > 0);
    #[cfg(target_arch = "x86_64")]
    let avx2 = !bricks && isa >= Isa::Avx2;
    #[cfg(not(target_arch = "x86_64"))]
    let _ = isa;
    // Over the arrays' chunks side by side, without an index per voxel (no bounds checks).
    key.par_chunks_mut(CHUNK)
        .zip(voxels.flags.par_chunks(CHUNK))
        .zip(voxels.piece.par_chunks(CHUNK))
        .zip(voxels.material.par_chunks(CHUNK))
        .zip(voxels.energy.par_chunks(CHUNK))
        .map(|((((key, flags), piece), material), energy)| {
            let arrays = (key, flags, piece, material, energy);
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: the CPU has AVX2 (`Isa::detect`).
                return unsafe { keys_avx2(arrays) };
            }
            if bricks {
                keys_of(arrays, |p| rigid.brick_of_piece(p).is_some())
            } else {
                keys_of(arrays, |_| false)
            }
        })
        .reduce(|| false, |a, b| a | b)
}

/// The key arrays of [`build_keys`]: keys out; flags, pieces, materials and energies in.
type KeyArrays<'a> = (&'a mut [u32], &'a [u8], &'a [u32], &'a [u8], &'a [f32]);

/// [`build_keys`] over one chunk, pieces of rigid bricks told by `rigid`; whether a piece id
/// does not fit the key.
#[inline(always)]
fn keys_of((key, flags, piece, material, energy): KeyArrays, rigid: impl Fn(u32) -> bool) -> bool {
    let mut wide = false;
    for ((((kv, &f), &p), &m), &e) in key
        .iter_mut()
        .zip(flags)
        .zip(piece)
        .zip(material)
        .zip(energy)
    {
        wide |= p > KEY_PIECE_MAX;
        *kv = mech_of(m, e) as u32
            | if f & FROST_DAMAGED != 0 { KEY_FROST } else { 0 }
            | if f & FALLEN != 0 { KEY_GONE } else { 0 }
            | if f & (FIXED | FALLEN) != 0 {
                KEY_STILL
            } else {
                0
            }
            | if rigid(p) { KEY_RIGID } else { 0 }
            | (p & KEY_PIECE_MAX) << KEY_PIECE_SHIFT;
    }
    wide
}

/// [`keys_of`] without rigid bricks, compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn keys_avx2(arrays: KeyArrays) -> bool {
    keys_of(arrays, |_| false)
}

/// A raw pointer shared by the workers of the passes of one sweep, one pass per parity colour
/// of the blocks. Each voxel is written only by the worker that owns its block, and a block
/// reads only its own voxels and those of its neighbour blocks, which have other colours and
/// are not swept in the same pass, so the writes of a pass never alias a read or another
/// write; the barrier between passes ([`phases::run`]) orders one pass's writes before the
/// next pass's reads.
#[derive(Clone, Copy)]
struct Shared<T>(*mut T);
// SAFETY: see the type's doc; the pointer is used only inside one sweep's passes (or, for
// the velocities, one parallel loop over distinct voxels), during which the owning vectors
// are not otherwise accessed.
unsafe impl<T> Send for Shared<T> {}
unsafe impl<T> Sync for Shared<T> {}

impl<T> Shared<T> {
    /// Pointer to element `i` (a method, so closures capture the whole `Shared`).
    ///
    /// # Safety
    /// `i` must be in bounds of the vector the pointer came from.
    #[inline(always)]
    unsafe fn at(&self, i: usize) -> *mut T {
        self.0.add(i)
    }
}

/// What one block's sweep produced.
#[derive(Default)]
struct BlockOut {
    /// Voxels updated for the first time this step (their start positions are parked in
    /// their velocity, see [`Kernel::start`]).
    touched: Vec<u32>,
    /// Voxels of rigid bricks met in the block (relaxed with their brick).
    rigid: Vec<u32>,
    /// Voxels whose update was not finite (left where they were).
    bad: Vec<u32>,
    /// Cells whose voxel moved by more than the tolerance: sources of the next sweep.
    moved: CellMask,
    /// Those voxels (kept only in the last sweep).
    moved_ids: Vec<u32>,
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
    /// The voxels' velocities, which hold, from a voxel's first update in the stage to the
    /// stage's end, its position at the start of the step (instead of a list to sort).
    start: Shared<[f32; 3]>,
    touch: Shared<u32>,
    /// Voxels in `pos`.
    voxels: usize,
    stiff: &'a Stiffness,
    mass: [f32; MATERIAL_COUNT],
    /// Rest length per direction over the sum of the ends' rest scales: rest_factor·h/2.
    half_rest: [f32; NEIGHBOURS],
    wide_pieces: bool,
    g: f32,
    tol: f32,
    step_stamp: u32,
    /// The vector instructions the sweep is compiled for ([`Kernel::sweep_block`]).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    isa: Isa,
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

    /// Copies block `b` and a one-cell halo around it into `buf` (cell-indexed, see
    /// [`Local`]); cells outside the lattice, empty or fallen read as gone.
    fn fill(&self, b: usize, buf: &mut Local) {
        let l = self.lattice;
        buf.rigid.clear();
        buf.movable = [0; BLOCK];
        buf.rigid_cells = [0; BLOCK];
        buf.stamped = [0; BLOCK];
        if let Some(pre) = buf.pre.as_deref_mut() {
            pre.ready = 0;
            pre.pure = 0;
        }
        let (bx, by, bz) = self.blocks.coords(b);
        let o = [bx * BLOCK, by * BLOCK, bz * BLOCK];
        let n = [l.nx, l.ny, l.nk()];
        for lz in 0..LOCAL {
            for ly in 0..LOCAL {
                self.prefetch_row(o, ly + 1 + LOCAL * lz);
                let li0 = LOCAL * (ly + LOCAL * lz);
                let Some(row) = self.lattice_row(o, ly + LOCAL * lz) else {
                    buf.key[li0..li0 + LOCAL].fill(KEY_GONE);
                    continue;
                };
                for lx in 0..LOCAL {
                    let li = li0 + (lx & 1) * HALF + (lx >> 1);
                    let ix = (o[0] + lx).wrapping_sub(1);
                    let v = if ix < n[0] {
                        l.occupancy[row + ix]
                    } else {
                        EMPTY
                    };
                    if v == EMPTY {
                        buf.key[li] = KEY_GONE;
                        continue;
                    }
                    let v = v as usize;
                    let kv = self.key[v];
                    buf.key[li] = kv;
                    buf.id[li] = v as u32;
                    buf.springs[li] = self.springs[v];
                    let p = self.pos(v);
                    buf.px[li] = p[0];
                    buf.py[li] = p[1];
                    buf.pz[li] = p[2];
                    buf.rs[li] = self.rest_scale[v];
                    buf.kself[li] = self.stiff.same[(kv & 0x1F) as usize];
                    buf.wy[li] = -self.mass[self.material[v] as usize] * self.g;
                    if kv & KEY_RIGID != 0 {
                        buf.rigid.push(li as u16);
                    }
                    let inner = (1..=BLOCK).contains(&lx)
                        && (1..=BLOCK).contains(&ly)
                        && (1..=BLOCK).contains(&lz);
                    if inner && kv & (KEY_GONE | KEY_STILL) == 0 {
                        let bit = 1u64 << (lx - 1 + BLOCK * (ly - 1));
                        if kv & KEY_RIGID == 0 {
                            buf.movable[lz - 1] |= bit;
                        } else {
                            buf.rigid_cells[lz - 1] |= bit;
                        }
                    }
                }
            }
        }
    }

    /// The lattice cell at x = 0 of row `r` (ly + LOCAL·lz) of a [`Local`] buffer of the
    /// block whose first cell is `o`; `None` where the row is outside the buffer or the
    /// lattice.
    #[inline(always)]
    fn lattice_row(&self, o: [usize; 3], r: usize) -> Option<usize> {
        let l = self.lattice;
        let (ly, lz) = (r % LOCAL, r / LOCAL);
        let (iy, kz) = ((o[1] + ly).wrapping_sub(1), (o[2] + lz).wrapping_sub(1));
        (lz < LOCAL && iy < l.ny && kz < l.nk()).then(|| l.nx * (iy + l.ny * kz))
    }

    /// Asks the CPU for what [`Kernel::fill`] reads of the voxels of row `r` (as
    /// [`Kernel::lattice_row`]): the voxels of a row are mostly consecutive, so those of
    /// its first and last cells in the block (a hint only).
    #[inline(always)]
    fn prefetch_row(&self, o: [usize; 3], r: usize) {
        let l = self.lattice;
        let Some(row) = self.lattice_row(o, r) else {
            return;
        };
        for ix in [o[0], (o[0] + BLOCK - 1).min(l.nx - 1)] {
            let v = l.occupancy[row + ix];
            if v != EMPTY {
                let v = v as usize;
                prefetch_raw(self.pos.0, self.voxels, v);
                prefetch(self.key, v);
                prefetch(self.springs, v);
                prefetch(self.rest_scale, v);
            }
        }
    }

    /// Brings a copy of block `b` made earlier in this stage ([`Kernel::fill`]) up to date
    /// for its sweep: re-reads the positions of the halo cells the sweep reads
    /// ([`halo_read`]: the neighbours of the cells it updates), which the neighbour blocks
    /// update, and of the voxels of rigid bricks (the halo's too, harmlessly). A halo cell
    /// the sweep does not read may stay stale in the copy: the sweep that reads it re-reads
    /// it first.
    fn refresh(&self, b: usize, buf: &mut Local) {
        let cells = self.blocks.cells(b);
        let mut updated = [0u64; BLOCK];
        for (u, (&c, &m)) in updated.iter_mut().zip(cells.iter().zip(&buf.movable)) {
            *u = c & m;
        }
        let mut list = [0u16; HALO_CELLS];
        let n = halo_list(&halo_read(&updated), &mut list);
        let list = &list[..n];
        for (i, &li) in list.iter().enumerate() {
            // The positions come from anywhere in the voxels (a neighbour block's, written
            // in the pass before): each is fetched a few cells ahead of its use.
            if let Some(&ahead) = list.get(i + REFRESH_AHEAD) {
                prefetch_raw(self.pos.0, self.voxels, buf.id[ahead as usize] as usize);
            }
            self.reread(buf, li as usize);
        }
        for i in 0..buf.rigid.len() {
            let li = buf.rigid[i] as usize;
            self.reread(buf, li);
        }
    }

    /// Re-reads the position of the voxel at local cell `li`, if any.
    #[inline(always)]
    fn reread(&self, buf: &mut Local, li: usize) {
        if buf.key[li] & KEY_GONE == 0 {
            let p = self.pos(buf.id[li] as usize);
            buf.px[li] = p[0];
            buf.py[li] = p[1];
            buf.pz[li] = p[2];
        }
    }

    /// One update of the voxel at local cell `li` of `buf`: its new position, the update's
    /// length and the forces evaluated (as [`spring_force`]). The portable kernel; see
    /// [`Kernel::relax_lanes`] for the one x86-64 runs.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn relax(&self, buf: &Local, li: usize, par: usize) -> ([f32; 3], f32, u32) {
        let kv = buf.key[li];
        let (x0, x1, x2, rv) = (buf.px[li], buf.py[li], buf.pz[li], buf.rs[li]);
        let v = buf.id[li] as usize;
        let sv = buf.springs[li];
        let mut f = [0.0f32, buf.wy[li], 0.0];
        let mut ksum = 0.0f32;
        let mut evals = 0u32;
        for k in 0..NEIGHBOURS {
            let j = (li as isize + LOCAL_STRIDE[par][k]) as usize;
            let kw = buf.key[j];
            if kw & KEY_GONE != 0 {
                continue;
            }
            let intact = (sv >> k) & (buf.springs[j] >> (k ^ 1)) & 1 != 0;
            let rest = self.half_rest[k] * (rv + buf.rs[j]);
            let kk = self.stiffness(kv, kw, v, buf.id[j] as usize);
            let y = [buf.px[j], buf.py[j], buf.pz[j]];
            let Some(fk) = pair_force([x0, x1, x2], y, rest, kk, intact) else {
                continue;
            };
            f[0] += fk[0];
            f[1] += fk[1];
            f[2] += fk[2];
            ksum += kk;
            evals += 1;
        }
        let x = [x0, x1, x2];
        if ksum <= 0.0 {
            return (x, 0.0, evals);
        }
        let dx = [f[0] / ksum, f[1] / ksum, f[2] / ksum];
        let n = (dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]).sqrt();
        ([x[0] + dx[0], x[1] + dx[1], x[2] + dx[2]], n, evals)
    }

    /// [`Kernel::relax`] of four cells in each of several rows at once: `N` vectors of
    /// [`Simd`] lanes, each holding the rows whose first cells `at` names (cells of one
    /// parity colour, x parity `par`, so none sees another), interleaved so that their
    /// square roots and divisions overlap. The same operations in the same order as
    /// [`Kernel::relax`], so the same bits at every width. Writes, row by row to `out`, the
    /// new positions (x, y, z lanes), the update lengths and the forces evaluated per lane.
    ///
    /// # Safety
    /// Every row's cells and their neighbour offsets must lie in `buf` with 8 cells to spare
    /// ([`Local::new`] pads it), and the CPU must have `V`'s features.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    unsafe fn relax_lanes<V: Simd, const N: usize, const MODE: u8>(
        &self,
        buf: &Local,
        at: [V::At; N],
        pat: [V::At; N],
        pre: Option<&mut Pre>,
        par: usize,
        out: &mut [Lanes],
    ) -> bool {
        let (px, py, pz, rs) = (
            buf.px.as_ptr(),
            buf.py.as_ptr(),
            buf.pz.as_ptr(),
            buf.rs.as_ptr(),
        );
        let (kp, sp, ks) = (buf.key.as_ptr(), buf.springs.as_ptr(), buf.kself.as_ptr());
        let zero = V::splat(0.0);
        let zero_int = V::splat_int(0);
        let gone = V::splat_int(KEY_GONE);
        let same_bits = V::splat_int(KEY_SAME);
        let mut x0 = [zero; N];
        let mut x1 = [zero; N];
        let mut x2 = [zero; N];
        let mut rv = [zero; N];
        let mut kv = [zero_int; N];
        let mut sv = [zero_int; N];
        let mut kself = [zero; N];
        let mut f0 = [zero; N];
        let mut f1 = [zero; N];
        let mut f2 = [zero; N];
        let mut ksum = [zero; N];
        let mut evals = [zero_int; N];
        // Bit k per direction k: the lanes' neighbours present, their springs intact, the
        // neighbours across an interface ([`Pre`]).
        let mut vb = [zero_int; N];
        let mut ib = [zero_int; N];
        let mut fb = [zero_int; N];
        let (pv, pi, pf) = match pre {
            Some(p) if MODE != COMPUTE => (
                p.valid.as_mut_ptr(),
                p.intact.as_mut_ptr(),
                p.iface.as_mut_ptr(),
            ),
            _ => (
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
            ),
        };
        let loaded = MODE == LOAD || MODE == PURE;
        for r in 0..N {
            let i = at[r];
            x0[r] = V::load(px, i);
            x1[r] = V::load(py, i);
            x2[r] = V::load(pz, i);
            f1[r] = V::load(buf.wy.as_ptr(), i);
            rv[r] = V::load(rs, i);
            kself[r] = V::load(ks, i);
            if loaded {
                vb[r] = V::load_int(pv, pat[r]);
                ib[r] = V::load_int(pi, pat[r]);
            } else {
                sv[r] = V::load_int(sp, i);
            }
            if MODE != PURE {
                kv[r] = V::load_int(kp, i);
            }
            if MODE == LOAD {
                fb[r] = V::load_int(pf, pat[r]);
            }
        }
        for k in 0..NEIGHBOURS {
            let bv = V::splat_int(1 << k);
            let bw = V::splat_int(1 << (k ^ 1));
            let hr = V::splat(self.half_rest[k]);
            let off = LOCAL_STRIDE[par][k];
            for r in 0..N {
                let j = V::shift(at[r], off);
                let (valid, intact);
                // Stiffness: within one material and piece, k_same of the material, damaged
                // when either end is (the smaller of the ends' k_same, as the damage factor
                // is ≤ 1); the interface table otherwise (lanes `im`).
                let mut kk = kself[r].min(V::load(ks, j));
                let (im, across);
                if loaded {
                    valid = V::eq_int(V::and_int(vb[r], bv), bv);
                    intact = V::eq_int(V::and_int(ib[r], bv), bv);
                    (im, across) = if MODE == LOAD {
                        let m = V::eq_int(V::and_int(fb[r], bv), bv);
                        (V::bits(m), m)
                    } else {
                        (0, valid)
                    };
                } else {
                    let kw = V::load_int(kp, j);
                    valid = V::eq_int(V::and_int(kw, gone), zero_int);
                    let sw = V::load_int(sp, j);
                    intact = V::and(
                        V::eq_int(V::and_int(sv[r], bv), bv),
                        V::eq_int(V::and_int(sw, bw), bw),
                    );
                    let same = V::eq_int(V::and_int(V::xor_int(kv[r], kw), same_bits), zero_int);
                    across = V::and_not(same, valid);
                    im = V::bits(across);
                    if MODE == STORE {
                        vb[r] = V::or_int(vb[r], V::select_int(valid, bv));
                        ib[r] = V::or_int(ib[r], V::select_int(intact, bv));
                        fb[r] = V::or_int(fb[r], V::select_int(across, bv));
                    }
                }
                if im != 0 {
                    let table = self.stiff.iface.as_ptr() as *const f32;
                    kk = kk.table_or(table, kv[r], V::load_int(kp, j), across);
                }
                let rest = hr.mul(rv[r].add(V::load(rs, j)));
                let d0 = V::load(px, j).sub(x0[r]);
                let d1 = V::load(py, j).sub(x1[r]);
                let d2 = V::load(pz, j).sub(x2[r]);
                let len = d0.mul(d0).add(d1.mul(d1)).add(d2.mul(d2)).sqrt();
                let carries = V::and(valid, V::or(intact, len.lt(rest)));
                evals[r] = V::count(evals[r], carries);
                let sc = kk.mul(len.sub(rest)).div(len).only(carries);
                f0[r] = f0[r].add(sc.mul(d0));
                f1[r] = f1[r].add(sc.mul(d1));
                f2[r] = f2[r].add(sc.mul(d2));
                ksum[r] = ksum[r].add(kk.only(carries));
            }
        }
        let mut across = false;
        if MODE == STORE {
            let fixed = V::splat_int(KEY_GONE | KEY_STILL | KEY_RIGID);
            for r in 0..N {
                V::store_int(vb[r], pv, pat[r]);
                V::store_int(ib[r], pi, pat[r]);
                V::store_int(fb[r], pf, pat[r]);
                // Lanes the sweep does not move (gone, held still, carried by a brick) keep
                // no result, so their interfaces do not count.
                let moved = V::eq_int(V::and_int(kv[r], fixed), zero_int);
                let inside = V::eq_int(fb[r], zero_int);
                across |= V::bits(V::and_not(inside, moved)) != 0;
            }
        }
        for r in 0..N {
            let moves = ksum[r].gt(zero);
            let dx0 = f0[r].div(ksum[r]).only(moves);
            let dx1 = f1[r].div(ksum[r]).only(moves);
            let dx2 = f2[r].div(ksum[r]).only(moves);
            let n = dx0.mul(dx0).add(dx1.mul(dx1)).add(dx2.mul(dx2)).sqrt();
            // A lane that does not move keeps its position (x + 0 would turn −0 into +0).
            let p = [
                x0[r].add(dx0).or_else(moves, x0[r]),
                x1[r].add(dx1).or_else(moves, x1[r]),
                x2[r].add(dx2).or_else(moves, x2[r]),
            ];
            for q in 0..V::ROWS {
                let o = &mut out[r * V::ROWS + q];
                for a in 0..3 {
                    p[a].store_row(q, o.p[a].as_mut_ptr());
                }
                n.store_row(q, o.n.as_mut_ptr());
                V::store_row_int(evals[r], q, o.evals.as_mut_ptr());
            }
        }
        across
    }

    /// Updates, in place, the movable voxels of the active cells of block `b`: a Gauss–Seidel
    /// sweep over the block, parity colour by parity colour, each in lattice order, on an
    /// up-to-date cell-indexed copy of the block and its halo in `buf` ([`Kernel::fill`]);
    /// new positions go to the copy and to the voxels.
    fn sweep_block(&self, b: usize, keep_moved: bool, buf: &mut Local) -> BlockOut {
        #[cfg(target_arch = "x86_64")]
        match self.isa {
            // SAFETY: the features were detected at run time (`Isa::detect`).
            Isa::Avx512 => return unsafe { self.sweep_block_wide(b, keep_moved, buf) },
            Isa::Avx2 => return unsafe { self.sweep_block_avx2(b, keep_moved, buf) },
            Isa::Sse2 => {}
        }
        self.sweep_block_with::<false, 2>(b, keep_moved, buf)
    }

    /// [`Kernel::sweep_block_with`] compiled for AVX-512 (VL): the same operations in VEX/EVEX
    /// form, with 32 vector registers, two rows per AVX2 vector ([`simd::Avx2`]),
    /// so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    unsafe fn sweep_block_wide(&self, b: usize, keep_moved: bool, buf: &mut Local) -> BlockOut {
        self.sweep_block_with::<true, 2>(b, keep_moved, buf)
    }

    /// [`Kernel::sweep_block_with`] compiled for AVX2 without AVX-512 (as on AMD Zen 2 and
    /// 3): eight-lane vectors ([`simd::Avx2`]) in 16 registers, so one vector of two rows at
    /// a time (`PAIRS` = 1, which spills less than two); the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sweep_block_avx2(&self, b: usize, keep_moved: bool, buf: &mut Local) -> BlockOut {
        self.sweep_block_with::<true, AVX2_PAIRS>(b, keep_moved, buf)
    }

    /// The sweep; `WIDE`: compiled with AVX2 (only called where the CPU has it), with four
    /// rows of a colour in `PAIRS` = 2 vectors at once, or two rows in one vector per call.
    #[inline(always)]
    fn sweep_block_with<const WIDE: bool, const PAIRS: usize>(
        &self,
        b: usize,
        keep_moved: bool,
        buf: &mut Local,
    ) -> BlockOut {
        let l = self.lattice;
        let (bx, by, bz) = self.blocks.coords(b);
        let (x0, y0, z0) = (bx * BLOCK, by * BLOCK, bz * BLOCK);
        let (x1, y1, z1) = (
            (x0 + BLOCK).min(l.nx),
            (y0 + BLOCK).min(l.ny),
            (z0 + BLOCK).min(l.nk()),
        );
        let simd = cfg!(target_arch = "x86_64") && !self.wide_pieces;
        let cells = self.blocks.cells(b);
        let mut out = BlockOut::default();
        #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
        let mut pre = buf.pre.take();
        // The rows of a colour: BLOCK / 2 per plane, in BLOCK / 2 planes.
        const ROWS: usize = BLOCK / 2 * (BLOCK / 2);
        // Rows per kernel call: two 4-lane rows per AVX2 vector, one vector at a time with
        // `PAIRS` = 1; four rows otherwise (two vectors, or four SSE2 rows).
        #[cfg(target_arch = "x86_64")]
        let group = if WIDE && PAIRS == 1 { 2 } else { 4 };
        // The kernels' results for the rows of a colour; only the lanes of cells being moved
        // are read, and those are written for every row.
        let mut res = [Lanes::default(); ROWS];
        for colour in 0..8 {
            let cx = colour & 1;
            // The x parity of the colour's cells: local lx = 1 + cx + 2·lane.
            let par = (1 + cx) & 1;
            let lanes_in_row = (x1 - x0 - cx).div_ceil(2);
            // The rows of this colour with cells to move, plane by plane: their plane, row,
            // first cell (local index), which of their four cells the solver moves, and
            // their row slot. No two cells of a colour are neighbours, so the kernel may
            // take its rows in any grouping (the same bits): rows of different planes share
            // vectors, and the results are written back afterwards in this order.
            let mut rows = [(0usize, 0usize, 0usize, 0u32, 0usize); ROWS];
            let mut nrows = 0;
            for kz in (z0 + ((colour >> 2) & 1)..z1).step_by(2) {
                for iy in (y0 + ((colour >> 1) & 1)..y1).step_by(2) {
                    let base = local_index(1 + cx, iy - y0 + 1, kz - z0 + 1);
                    let shift = BLOCK * (iy - y0) + cx;
                    let row_cells = cells[kz - z0] >> shift;
                    let lanes = (1u32 << lanes_in_row) - 1;
                    let movable = colour_lanes(row_cells & buf.movable[kz - z0] >> shift) & lanes;
                    let rigid = colour_lanes(row_cells & buf.rigid_cells[kz - z0] >> shift) & lanes;
                    out.rigid
                        .extend(ones(rigid).map(|lane| buf.id[base + lane]));
                    if movable != 0 {
                        rows[nrows] = (kz, iy, base, movable, row_slot(cx, iy - y0, kz - z0));
                        nrows += 1;
                    }
                }
            }
            if nrows == 0 {
                continue;
            }
            // A colour with a single cell to move is cheaper one cell at a time than as
            // vectors of four lanes (the same bits either way).
            let lone = rows[..nrows].iter().map(|r| r.3.count_ones()).sum::<u32>() <= SCALAR_CELLS;
            if simd && !lone {
                #[cfg(target_arch = "x86_64")]
                for (g, grouped) in rows[..nrows].chunks(group).enumerate() {
                    // Rows past the group's repeat its first; their results are dropped.
                    let mut bases = [grouped[0].2; 4];
                    let mut slots = [grouped[0].4; 4];
                    for (r, row) in grouped.iter().enumerate() {
                        bases[r] = row.2;
                        slots[r] = row.4;
                    }
                    let bits = slots.map(|s| 1u128 << (s / 4));
                    let res = &mut res[g * group..];
                    // SAFETY: every base and its neighbours lie in the padded buffer,
                    // every slot in the row slots.
                    unsafe {
                        let pairs = [[bases[0], bases[1]], [bases[2], bases[3]]];
                        let spairs = [[slots[0], slots[1]], [slots[2], slots[3]]];
                        let (lo_bits, hi_bits) = (bits[0] | bits[1], bits[2] | bits[3]);
                        let pre = &mut pre;
                        match (WIDE, grouped.len() > 2) {
                            (true, true) => self.relax_rows::<Avx2, 2>(
                                buf,
                                pre,
                                (pairs, spairs, lo_bits | hi_bits),
                                par,
                                res,
                            ),
                            (true, false) => self.relax_rows::<Avx2, 1>(
                                buf,
                                pre,
                                ([pairs[0]], [spairs[0]], lo_bits),
                                par,
                                res,
                            ),
                            (false, true) => self.relax_rows::<Sse, 4>(
                                buf,
                                pre,
                                (bases, slots, lo_bits | hi_bits),
                                par,
                                res,
                            ),
                            (false, false) => self.relax_rows::<Sse, 2>(
                                buf,
                                pre,
                                (pairs[0], spairs[0], lo_bits),
                                par,
                                res,
                            ),
                        }
                    }
                }
            } else {
                for (r, &(_, _, base, movable, _)) in rows[..nrows].iter().enumerate() {
                    for lane in 0..4 {
                        if movable & (1 << lane) != 0 {
                            let (p, n, e) = self.relax(buf, base + lane, par);
                            for (a, &q) in p.iter().enumerate() {
                                res[r].p[a][lane] = q;
                            }
                            res[r].n[lane] = n;
                            res[r].evals[lane] = e;
                        }
                    }
                }
            }
            for (r, &(kz, iy, base, movable, _)) in rows[..nrows].iter().enumerate() {
                self.write_row(
                    buf,
                    &res[r],
                    (kz - z0, iy - y0, cx),
                    base,
                    movable,
                    keep_moved,
                    &mut out,
                );
            }
        }
        buf.pre = pre;
        out
    }

    /// Writes back the results `res` of the four cells of a colour's row (plane `lz`, row
    /// `ly` of block b, x parity `cx`, first cell at `base` in the copy) for the cells
    /// `movable` (bits 0–3): a cell whose result is not finite goes to `out.bad` and stays;
    /// one that moved (a positive update) gets its new position in the copy and the voxels,
    /// its start position parked on its first update of the step, and counts as moved when
    /// it moved more than the tolerance. The masks are worked out for the row at once; the
    /// lists get their voxels in lane order.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn write_row(
        &self,
        buf: &mut Local,
        res: &Lanes,
        (lz, ly, cx): (usize, usize, usize),
        base: usize,
        movable: u32,
        keep_moved: bool,
        out: &mut BlockOut,
    ) {
        let (finite, moved, far) = row_masks(res, self.tol);
        for lane in 0..4 {
            out.evals += (movable >> lane & 1) as u64 * res.evals[lane] as u64;
        }
        out.updates += movable.count_ones() as u64;
        out.bad
            .extend(ones(movable & !finite).map(|lane| buf.id[base + lane]));
        let write = movable & finite & moved;
        if write == 0 {
            return;
        }
        // Cell bits of the row's lanes in the block's plane masks: x = cx + 2·lane. A cell's
        // first update of the step parks its start position (still in the copy).
        let shift = cx + BLOCK * ly;
        let fresh = write & !colour_lanes(buf.stamped[lz] >> shift);
        if fresh != 0 {
            buf.stamped[lz] |= row_bits(fresh) << shift;
            for lane in ones(fresh) {
                let (li, v) = (base + lane, buf.id[base + lane] as usize);
                // SAFETY: voxel v is in block b: only this worker touches its start
                // position and stamp in this pass (see [`Shared`]).
                unsafe {
                    let t = self.touch.0.add(v);
                    if *t != self.step_stamp {
                        *t = self.step_stamp;
                        *self.start.0.add(v) = [buf.px[li], buf.py[li], buf.pz[li]];
                        out.touched.push(v as u32);
                    }
                }
            }
        }
        // The copy's row: the lanes of `write` take their new positions.
        let row = base..base + 4;
        for (a, dst) in [&mut buf.px, &mut buf.py, &mut buf.pz]
            .into_iter()
            .enumerate()
        {
            blend_row(&mut dst[row.clone()], &res.p[a], write);
        }
        for lane in ones(write) {
            let v = buf.id[base + lane] as usize;
            // SAFETY: as above, for its position.
            unsafe { *self.pos.0.add(v) = [res.p[0][lane], res.p[1][lane], res.p[2][lane]] };
        }
        let far = write & far;
        out.moved[lz] |= row_bits(far) << shift;
        if keep_moved {
            out.moved_ids
                .extend(ones(far).map(|lane| buf.id[base + lane]));
        }
    }

    /// [`Kernel::relax_lanes`] of the rows `at` (their row slots and the slots' bits in
    /// `rows`): with the bits of [`Pre`] loaded where `pre` has them for every row,
    /// worked out and stored where it lacks some, worked out alone without a `pre`.
    ///
    /// # Safety
    /// As [`Kernel::relax_lanes`].
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn relax_rows<V: Simd, const N: usize>(
        &self,
        buf: &Local,
        pre: &mut Option<Box<Pre>>,
        (at, pat, bits): ([V::At; N], [V::At; N], u128),
        par: usize,
        out: &mut [Lanes],
    ) {
        match pre.as_deref_mut() {
            None => {
                self.relax_lanes::<V, N, COMPUTE>(buf, at, pat, None, par, out);
            }
            Some(p) if p.pure & bits == bits => {
                self.relax_lanes::<V, N, PURE>(buf, at, pat, Some(p), par, out);
            }
            Some(p) if p.ready & bits == bits => {
                self.relax_lanes::<V, N, LOAD>(buf, at, pat, Some(p), par, out);
            }
            Some(p) => {
                p.ready |= bits;
                if !self.relax_lanes::<V, N, STORE>(buf, at, pat, Some(&mut *p), par, out) {
                    p.pure |= bits;
                }
            }
        }
    }
}

/// Eight-lane vectors the AVX2-only sweep updates at once: see [`Kernel::sweep_block_avx2`].
#[cfg(target_arch = "x86_64")]
const AVX2_PAIRS: usize = 1;

/// The vector instructions the sweep is compiled for, narrowest first; each gives the same
/// bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// Four lanes (or the portable kernel off x86-64).
    Sse2,
    /// Eight lanes in 16 registers.
    Avx2,
    /// Eight lanes in 32 registers, with the AVX-512 VL encodings.
    Avx512,
}

impl Isa {
    /// Every build, narrowest first.
    pub const ALL: [Isa; 3] = [Isa::Sse2, Isa::Avx2, Isa::Avx512];

    /// The build's name: `sse2`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Sse2 => "sse2",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// The widest the CPU has.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = is_x86_feature_detected!("avx2");
            if avx2 && is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512vl") {
                return Isa::Avx512;
            }
            if avx2 {
                return Isa::Avx2;
            }
        }
        Isa::Sse2
    }
}

impl std::str::FromStr for Isa {
    type Err = String;
    fn from_str(s: &str) -> Result<Isa, String> {
        Isa::ALL
            .into_iter()
            .find(|i| i.name() == s)
            .ok_or_else(|| format!("unknown ISA {s:?}: sse2, avx2 or avx512"))
    }
}

/// Bits 0, 2, 4 and 6 of `bits` as bits 0–3: the cells of one x parity of a block row.
#[inline(always)]
fn colour_lanes(bits: u64) -> u32 {
    let x = bits & 0x55;
    let x = (x | x >> 1) & 0x33;
    ((x | x >> 2) & 0x0F) as u32
}

/// Of the four lanes of `res` (bits 0–3): those whose position and update length are all
/// finite, those that moved (length > 0) and those that moved more than `tol`.
#[inline(always)]
fn row_masks(res: &Lanes, tol: f32) -> (u32, u32, u32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is in every x86-64; the loads read four lanes of `res`.
    unsafe {
        use std::arch::x86_64::*;
        let ld = |a: &[f32; 4]| _mm_loadu_ps(a.as_ptr());
        let zero = _mm_setzero_ps();
        // x − x is 0 for a finite x and NaN for ±∞ and NaN: `is_finite`, four at once.
        let fin = |x: __m128| _mm_cmpeq_ps(_mm_sub_ps(x, x), zero);
        let n = ld(&res.n);
        let all = _mm_and_ps(
            _mm_and_ps(fin(ld(&res.p[0])), fin(ld(&res.p[1]))),
            _mm_and_ps(fin(ld(&res.p[2])), fin(n)),
        );
        (
            _mm_movemask_ps(all) as u32,
            _mm_movemask_ps(_mm_cmpgt_ps(n, zero)) as u32,
            _mm_movemask_ps(_mm_cmpgt_ps(n, _mm_set1_ps(tol))) as u32,
        )
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let (mut finite, mut moved, mut far) = (0u32, 0u32, 0u32);
        for lane in 0..4 {
            let (p, n) = (
                [res.p[0][lane], res.p[1][lane], res.p[2][lane]],
                res.n[lane],
            );
            let ok = p[0].is_finite() & p[1].is_finite() & p[2].is_finite() & n.is_finite();
            finite |= (ok as u32) << lane;
            moved |= ((n > 0.0) as u32) << lane;
            far |= ((n > tol) as u32) << lane;
        }
        (finite, moved, far)
    }
}

/// `dst` (four lanes) with the lanes of `mask` (bits 0–3) replaced by those of `new`.
#[inline(always)]
fn blend_row(dst: &mut [f32], new: &[f32; 4], mask: u32) {
    let dst: &mut [f32; 4] = dst.try_into().expect("four lanes");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is in every x86-64; the loads and the store are of four lanes.
    unsafe {
        use std::arch::x86_64::*;
        let m = _mm_castsi128_ps(_mm_loadu_si128(
            LANE_MASKS[mask as usize & 15].as_ptr() as *const __m128i
        ));
        let (o, n) = (_mm_loadu_ps(dst.as_ptr()), _mm_loadu_ps(new.as_ptr()));
        _mm_storeu_ps(
            dst.as_mut_ptr(),
            _mm_or_ps(_mm_and_ps(m, n), _mm_andnot_ps(m, o)),
        );
    }
    #[cfg(not(target_arch = "x86_64"))]
    for lane in 0..4 {
        if mask >> lane & 1 != 0 {
            dst[lane] = new[lane];
        }
    }
}

/// Per 4-bit mask, its lanes as all-ones words.
#[cfg(target_arch = "x86_64")]
const LANE_MASKS: [[u32; 4]; 16] = {
    let mut t = [[0u32; 4]; 16];
    let mut m = 0;
    while m < 16 {
        let mut l = 0;
        while l < 4 {
            if m >> l & 1 != 0 {
                t[m][l] = u32::MAX;
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// Bits 0–3 of `lanes` as bits 0, 2, 4 and 6 ([`colour_lanes`]' inverse).
#[inline(always)]
fn row_bits(lanes: u32) -> u64 {
    let x = lanes as u64 & 0x0F;
    let x = (x | x << 2) & 0x33;
    (x | x << 1) & 0x55
}

/// Results of a row of four cells: new positions (x, y, z lanes), update lengths, forces
/// evaluated.
#[derive(Clone, Copy, Default)]
struct Lanes {
    p: [[f32; 4]; 3],
    n: [f32; 4],
    evals: [u32; 4],
}

/// Cells per edge of a block with its halo.
const LOCAL: usize = BLOCK + 2;

/// The touched list is sorted when it holds fewer than one voxel in this many, and read off
/// the step stamps otherwise.
const TOUCHED_SCAN: usize = 16;

/// The cells of a colour of a block are updated with the scalar kernel rather than the vector
/// one when there are at most this many to move.
const SCALAR_CELLS: u32 = 1;

/// Cells of one x parity in a row of a [`Local`] buffer.
const HALF: usize = LOCAL / 2;

/// Index in a [`Local`] buffer of local cell (lx, ly, lz): rows of LOCAL cells, the cells of
/// even lx first, then those of odd lx, so that the cells of one parity colour in a row (the
/// four cells a vector updates) are adjacent.
const fn local_index(lx: usize, ly: usize, lz: usize) -> usize {
    (lx & 1) * HALF + (lx >> 1) + LOCAL * (ly + LOCAL * lz)
}

/// Index offset of each lattice direction in a [`Local`] buffer, from a cell of even
/// (`[0]`) or odd (`[1]`) lx: along x a step goes to the other half of the row.
const LOCAL_STRIDE: [[isize; NEIGHBOURS]; 2] = {
    let mut s = [[0isize; NEIGHBOURS]; 2];
    let mut par = 0;
    while par < 2 {
        let mut k = 0;
        while k < NEIGHBOURS {
            let o = OFFSETS[k];
            let h = HALF as isize;
            let dx = match (par, o[0]) {
                (_, 0) => 0,
                (0, 1) => h,
                (0, _) => h - 1,
                (_, 1) => 1 - h,
                _ => -h,
            };
            s[par][k] = dx + LOCAL as isize * (o[1] as isize + LOCAL as isize * o[2] as isize);
            k += 1;
        }
        par += 1;
    }
    s
};

/// A block and its one-cell halo, cell-indexed ([`local_index`]: x fastest, even x before
/// odd x in each row), as a struct of arrays: the kernel's working copy, so that the 18
/// neighbours of a cell are at fixed offsets in a few kilobytes of cache and the four cells
/// of one colour in a row load as one vector.
struct Local {
    px: Vec<f32>,
    py: Vec<f32>,
    pz: Vec<f32>,
    /// Rest-length scale.
    rs: Vec<f32>,
    /// Gravity on the voxel, −m·g (N, along y), set by [`Kernel::fill`] (stale in gone
    /// cells, never read there).
    wy: Vec<f32>,
    /// k_same of the cell's mechanical material, damaged when the cell is (N/m).
    kself: Vec<f32>,
    key: Vec<u32>,
    springs: Vec<u32>,
    id: Vec<u32>,
    /// Inner cells holding voxels of rigid bricks (moved by the bricks between sweeps).
    rigid: Vec<u16>,
    /// The block's cells (word lz, bit lx + 8·ly, as [`CellMask`]) whose voxel the sweep
    /// moves: present, not held still, not carried by a rigid brick.
    movable: CellMask,
    /// The block's cells whose voxel a rigid brick carries (and is present, not held still).
    rigid_cells: CellMask,
    /// The block's cells whose voxel's step stamp is known to be set (updated through this
    /// copy), so that later updates through it need not read the stamp.
    stamped: CellMask,
    /// In a kept copy, what the vector kernel works out per cell and direction that stays the
    /// same over the stage.
    pre: Option<Box<Pre>>,
}

/// Rows of four cells of one x parity in a block, the rows the vector kernel updates: row
/// slot `cx + 2·(ly + BLOCK·lz)` (block coordinates, cx the x parity) holds lanes
/// `4·slot..4·slot + 4`.
const ROW_SLOTS: usize = 2 * BLOCK * BLOCK;

/// Lanes of the row slots: the block's cells.
const PRE_CELLS: usize = 4 * ROW_SLOTS;

/// The kernel's first update of a row slot in a stage works these out ([`Kernel::relax_lanes`]
/// `STORE`), later ones read them (`LOAD`, `PURE`): they depend only on the keys and springs
/// of the cells and their neighbours, which do not change during the stage. Made by
/// the same operations either way, so the same bits. Only kept copies ([`BlockCache`]) carry
/// them: a copy made for one sweep would work them out for nothing.
struct Pre {
    /// Per lane, bit k: the neighbour in direction k is present.
    valid: Vec<u32>,
    /// Per lane, bit k: the spring in direction k is intact at both ends.
    intact: Vec<u32>,
    /// Per lane, bit k: the neighbour in direction k is present across an interface (another
    /// material or piece: the interface table's spring constant).
    iface: Vec<u32>,
    /// Bit per row slot: worked out for this copy.
    ready: u128,
    /// Bit per row slot: worked out, and no lane has a neighbour across an interface.
    pure: u128,
}

impl Pre {
    const BYTES: usize = PRE_CELLS * 4 * 3;

    fn new() -> Pre {
        Pre {
            valid: vec![0; PRE_CELLS],
            intact: vec![0; PRE_CELLS],
            iface: vec![0; PRE_CELLS],
            ready: 0,
            pure: 0,
        }
    }
}

/// The first lane of the row slot of the cells of x parity `cx` in row `ly` of plane `lz`
/// of a block (block coordinates).
#[inline(always)]
fn row_slot(cx: usize, ly: usize, lz: usize) -> usize {
    4 * (cx + 2 * (ly + BLOCK * lz))
}

/// How [`Kernel::relax_lanes`] gets the bits of [`Pre`]: works them out, works them out
/// and stores them, or loads them.
const COMPUTE: u8 = 0;
const STORE: u8 = 1;
const LOAD: u8 = 2;
/// As `LOAD`, for rows without a neighbour across an interface.
const PURE: u8 = 3;

/// How many halo cells ahead [`Kernel::refresh`] fetches a position.
const REFRESH_AHEAD: usize = 16;

/// Cells of the halo of a [`Local`] buffer.
const HALO_CELLS: usize = LOCAL * LOCAL * LOCAL - BLOCK * BLOCK * BLOCK;

/// A plane of a [`Local`] buffer, cell (lx, ly) at bit lx + LOCAL·ly.
type PlaneMask = u128;

/// The local index of the cell of each bit of a [`PlaneMask`] in plane 0.
const PLANE_INDEX: [u16; LOCAL * LOCAL] = {
    let mut t = [0u16; LOCAL * LOCAL];
    let mut bit = 0;
    while bit < LOCAL * LOCAL {
        t[bit] = local_index(bit % LOCAL, bit / LOCAL, 0) as u16;
        bit += 1;
    }
    t
};

/// The halo cells of a [`Local`] buffer that a sweep of the block's cells `updated` reads:
/// their neighbours in the 18 lattice directions ([`OFFSETS`]: in the cell's plane the 3 × 3
/// square around it, in the planes above and below the cross of five), plane by plane (lz
/// of the buffer).
fn halo_read(updated: &CellMask) -> [PlaneMask; LOCAL] {
    // The cells in the buffer's frame: cell (x, y, z) of the block is (x + 1, y + 1, z + 1).
    let mut out = [0 as PlaneMask; LOCAL];
    for (z, &m) in updated.iter().enumerate() {
        if m == 0 {
            continue;
        }
        let mut p: PlaneMask = 0;
        for y in 0..BLOCK {
            p |= (((m >> (BLOCK * y)) & 0xFF) as PlaneMask) << (1 + LOCAL * (y + 1));
        }
        // The cells are at lx, ly in 1..=BLOCK, so a shift by a cell or a row stays in the
        // plane's LOCAL × LOCAL cells.
        let row = p | p << 1 | p >> 1;
        let cross = row | p << LOCAL | p >> LOCAL;
        let square = row | row << LOCAL | row >> LOCAL;
        out[z] |= cross;
        out[z + 1] |= square;
        out[z + 2] |= cross;
    }
    // Of the planes between the two faces, only the edge rows and columns are halo.
    const ROWS: PlaneMask = ((1 << LOCAL) - 1) | ((1 << LOCAL) - 1) << (LOCAL * (LOCAL - 1));
    const SHELL: PlaneMask = {
        let mut m = ROWS;
        let mut y = 1;
        while y < LOCAL - 1 {
            m |= 1 << (LOCAL * y) | 1 << (LOCAL * y + LOCAL - 1);
            y += 1;
        }
        m
    };
    for plane in &mut out[1..LOCAL - 1] {
        *plane &= SHELL;
    }
    out
}

/// The local indices of the cells of `read` ([`halo_read`]), plane by plane, into `list`;
/// how many.
fn halo_list(read: &[PlaneMask; LOCAL], list: &mut [u16; HALO_CELLS]) -> usize {
    let mut n = 0;
    for (lz, &plane) in read.iter().enumerate() {
        let first = (LOCAL * LOCAL * lz) as u16;
        for (half, word) in [plane as u64, (plane >> 64) as u64].into_iter().enumerate() {
            for bit in ones(word) {
                list[n] = first + PLANE_INDEX[64 * half + bit];
                n += 1;
            }
        }
    }
    n
}

impl Local {
    /// Bytes of one buffer.
    const BYTES: usize = (LOCAL * LOCAL * LOCAL + 8) * 4 * 9;

    fn new() -> Local {
        // 8 cells of padding: the vector loads read up to 3 cells past a lane's index.
        let n = LOCAL * LOCAL * LOCAL + 8;
        Local {
            px: vec![0.0; n],
            py: vec![0.0; n],
            pz: vec![0.0; n],
            rs: vec![1.0; n],
            wy: vec![0.0; n],
            kself: vec![0.0; n],
            key: vec![KEY_GONE; n],
            springs: vec![0; n],
            id: vec![0; n],
            rigid: Vec::new(),
            movable: [0; BLOCK],
            rigid_cells: [0; BLOCK],
            stamped: [0; BLOCK],
            pre: None,
        }
    }

    /// A buffer for a kept copy, with room for its [`Pre`].
    fn kept() -> Local {
        Local {
            pre: Some(Box::new(Pre::new())),
            ..Local::new()
        }
    }

    /// Bytes of a kept buffer.
    const KEPT_BYTES: usize = Local::BYTES + Pre::BYTES;
}

thread_local! {
    /// The block copy of a worker thread for the blocks whose copy is not kept, reused from
    /// block to block ([`Kernel::fill`] writes all that a sweep reads).
    static SCRATCH: std::cell::RefCell<Option<Box<Local>>> = const { std::cell::RefCell::new(None) };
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
    let h = lattice.h as f32;
    let g = mp.gravity_m_s2 as f32;
    // Positions are f32 in patch coordinates, so they resolve ~ε·extent (6e-8 m at 0.9 m):
    // below that, updates are rounding noise and would keep the whole wall active.
    let extent = lattice.nx.max(lattice.ny).max(lattice.nk()) as f32 * h;
    let tol = (mp.tolerance_m as f32).max(f32::EPSILON * extent);
    let step_stamp = (ctx.step as u32).wrapping_add(1);
    let isa = solver.isa();
    let pairs = solver.pairs.as_ref().expect("built above").clone();
    let stiff = Stiffness::new(&pairs);

    rigid.build(ctx, lattice, voxels);

    // The first step: every block is swept once (gravity and any initial growth); later,
    // the blocks of the voxels left unconverged and of those changed by other stages.
    let mut grid = solver.blocks.take().expect("built above");
    let every_block = ctx.step == 0 && solver.residual.is_empty();
    if every_block {
        grid.mark_all();
    }
    for &v in solver.residual.iter().chain(&solver.seeds) {
        if let Some(&c) = voxels.cell.get(v as usize) {
            grid.mark_cell(lattice.coords(c as usize));
        }
    }
    solver.seeds.clear();
    let mut active = grid.take_active();
    // The keys are read only by the sweeps, so a step with nothing to relax (most steps of a
    // run: rain soaking in) skips their pass over every voxel.
    let mut key = std::mem::take(&mut solver.key);
    let wide_pieces = !active.is_empty() && build_keys(voxels, rigid, isa, &mut key);
    solver.key_step = (!active.is_empty() && !wide_pieces).then_some(ctx.step);
    let mut cache = std::mem::take(&mut solver.cache);
    cache.begin(grid.len());

    let prev = std::mem::take(&mut solver.touched);
    solver.touched_start.clear();
    let mut touched: Vec<u32> = Vec::new();
    let mut residual: Vec<u32> = Vec::new();
    let mut sweeps = 0;
    let mut updates = 0u64;
    let mut evals = 0u64;
    let mut half_rest = [0.0f32; NEIGHBOURS];
    for (k, r) in half_rest.iter_mut().enumerate() {
        *r = rest_factor(k) * h * 0.5;
    }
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
        // Copies are kept for blocks that may be swept again later in the step: not in the
        // last sweep, nor in the first sweep of the first step (every block is swept once
        // then, and most converge at once), each block its own slot, so the workers of a pass
        // share the pool.
        let slots: Vec<Vec<Option<(usize, bool)>>> = by_colour
            .iter()
            .map(|blocks| {
                blocks
                    .iter()
                    .map(|&b| cache.slot_for(b as usize, (sweep > 0 || !every_block) && !last))
                    .collect()
            })
            .collect();
        let pool = Shared(cache.pool.as_mut_ptr());
        let kern = Kernel {
            lattice,
            blocks: &grid,
            key: &key,
            springs: &voxels.springs,
            material: &voxels.material,
            piece: &voxels.piece,
            rest_scale: &solver.rest_scale,
            pos: Shared(voxels.pos.as_mut_ptr()),
            start: Shared(voxels.vel.as_mut_ptr()),
            touch: Shared(solver.touch.as_mut_ptr()),
            voxels: voxels.len(),
            stiff: &stiff,
            mass: pairs.mass,
            half_rest,
            wide_pieces,
            g,
            tol,
            step_stamp,
            isa,
        };
        // The eight parities one after another, the blocks of each in parallel: the blocks of
        // one pass are never neighbours, and a pass sees the positions the one before wrote.
        let lens = by_colour.each_ref().map(Vec::len);
        let outs = phases::run(&lens, |p, i| {
            let b = by_colour[p][i] as usize;
            match slots[p][i] {
                // SAFETY: distinct blocks have distinct slots, and `pool` is not otherwise
                // used during the sweep.
                Some((s, fresh)) => {
                    let buf = unsafe { &mut *pool.at(s) };
                    if fresh {
                        kern.fill(b, buf);
                    } else {
                        kern.refresh(b, buf);
                    }
                    kern.sweep_block(b, last, buf)
                }
                None => SCRATCH.with_borrow_mut(|scratch| {
                    let buf = scratch.get_or_insert_with(|| Box::new(Local::new()));
                    kern.fill(b, buf);
                    kern.sweep_block(b, last, buf)
                }),
            }
        });
        for (blocks, outs) in by_colour.iter().zip(outs) {
            for (&b, o) in blocks.iter().zip(outs) {
                grid.mark_sources(b as usize, &o.moved);
                updates += o.updates;
                evals += o.evals;
                touched.extend_from_slice(&o.touched);
                for v in o.bad {
                    solver.report_nonfinite("springs", ctx.step, v);
                }
                rigid_voxels.extend_from_slice(&o.rigid);
                residual.extend_from_slice(&o.moved_ids);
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
    // In the order the last sweep met them (the same on any thread count), not sorted: they
    // only mark the cells of the next step's first sweep, and marks commute.
    solver.residual = residual;
    solver.last_sweeps = sweeps;
    solver.last_updates = updates;
    solver.last_spring_evals = evals;
    solver.key = key;
    solver.blocks = Some(grid);
    solver.cache = cache;

    // `touched` ascending for breakage: sorted when short, else read off the stamps in
    // voxel order (a pass over 4 bytes per voxel instead of a sort; the same list).
    let n = voxels.len();
    if touched.len() * TOUCHED_SCAN < n {
        touched.par_sort_unstable();
    } else {
        // Each chunk's list, then the lists in chunk order (a parallel collect of a flat map
        // of unknown length would chain many small vectors).
        let parts: Vec<Vec<u32>> = solver.touch[..n]
            .par_chunks(1 << 16)
            .enumerate()
            .map(|(c, chunk)| {
                chunk
                    .iter()
                    .enumerate()
                    .filter(|&(_, &t)| t == step_stamp)
                    .map(|(i, _)| ((c << 16) + i) as u32)
                    .collect()
            })
            .collect();
        touched = parts.concat();
    }
    // Velocities: the displacement over the step for updated voxels (from the start positions
    // parked in `vel`), zero for the rest. Each voxel is written once (`prev` and `touched`
    // hold distinct voxels, and a voxel of `prev` is written only when it is not in
    // `touched`), so the writes run in parallel.
    let dt = ctx.dt as f32;
    let vel = &mut voxels.vel;
    solver.touched_start = touched.par_iter().map(|&v| vel[v as usize]).collect();
    {
        let vel = Shared(vel.as_mut_ptr());
        let (touch, pos, start) = (&solver.touch, &voxels.pos, &solver.touched_start);
        prev.par_iter().with_min_len(4096).for_each(|&v| {
            if touch[v as usize] != step_stamp {
                // SAFETY: distinct voxels, see above; `vel` is not otherwise accessed here.
                unsafe { *vel.at(v as usize) = [0.0; 3] };
            }
        });
        touched
            .par_iter()
            .zip(start.par_iter())
            .with_min_len(4096)
            .for_each(|(&v, a)| {
                let b = pos[v as usize];
                // SAFETY: as above.
                unsafe {
                    *vel.at(v as usize) =
                        [(b[0] - a[0]) / dt, (b[1] - a[1]) / dt, (b[2] - a[2]) / dt]
                };
            });
    }
    solver.touched = touched;
    solver.prev_touched = prev;
}

/// Kinetic energy Σ ½·m·|v|² of the voxels updated in the last step, J (the quasi-static
/// solver's velocity is the step's displacement over dt): in parallel over fixed chunks of
/// the touched list ([`crate::water::SUM_CHUNK`]), each summed in order, then the chunks in
/// order, so the same value on any thread count.
pub fn kinetic_energy_j(state: &State, materials: &MaterialTable) -> f64 {
    use rayon::prelude::*;
    let v = &state.voxels;
    let h3 = state.lattice.h.powi(3);
    let parts: Vec<f64> = state
        .solver
        .touched
        .par_chunks(crate::water::SUM_CHUNK)
        .map(|ids| {
            ids.iter()
                .map(|&i| {
                    let i = i as usize;
                    let m = materials.by_code(v.material[i]).density_kg_m3 * h3;
                    let u = v.vel[i];
                    0.5 * m
                        * (u[0] as f64 * u[0] as f64
                            + u[1] as f64 * u[1] as f64
                            + u[2] as f64 * u[2] as f64)
                })
                .sum::<f64>()
        })
        .collect();
    parts.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The keys' loop compiled with AVX2 gives the keys of the baseline build, and both give
    /// the key's bits: the mechanical material (rust that still holds iron's energy counts
    /// as iron), frost damage, gone and still, the piece's low bits; and both tell a piece id
    /// too wide for the key. Over every flag combination, the materials around rust, energies
    /// of both signs, zero and NaN, and piece ids on both sides of the key's limit.
    #[test]
    fn the_keys_of_every_build_agree() {
        let n = 4096 + 37;
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            s = crate::rng::mix64(s);
            s
        };
        let flags: Vec<u8> = (0..n).map(|i| (i % 32) as u8).collect();
        let material: Vec<u8> = (0..n)
            .map(|_| (next() % MATERIAL_COUNT as u64) as u8)
            .collect();
        let energy: Vec<f32> = (0..n)
            .map(|i| [1.5, -2.0, 0.0, -0.0, f32::NAN][i % 5])
            .collect();
        let mut piece: Vec<u32> = (0..n).map(|_| (next() % 5000) as u32).collect();
        piece[n - 1] = KEY_PIECE_MAX + 3;
        let want: Vec<u32> = (0..n)
            .map(|i| {
                let (f, m, e, p) = (flags[i], material[i], energy[i], piece[i]);
                let mech = if m == MaterialId::Rust as u8 && e > 0.0 {
                    MaterialId::Iron as u32
                } else {
                    m as u32
                };
                let bit = |on: bool, b: u32| if on { b } else { 0 };
                mech | bit(f & FROST_DAMAGED != 0, KEY_FROST)
                    | bit(f & FALLEN != 0, KEY_GONE)
                    | bit(f & (FIXED | FALLEN) != 0, KEY_STILL)
                    | (p & KEY_PIECE_MAX) << KEY_PIECE_SHIFT
            })
            .collect();
        for len in [n, n - 1] {
            // The keys of the first `len` voxels by one build, and whether it told a piece
            // too wide for the key.
            let keys_by = |build: &dyn Fn(KeyArrays) -> bool| {
                let mut key = vec![0u32; len];
                let arrays = (
                    &mut key[..],
                    &flags[..len],
                    &piece[..len],
                    &material[..len],
                    &energy[..len],
                );
                let wide = build(arrays);
                (key, wide)
            };
            let (key, wide) = keys_by(&|a| keys_of(a, |_| false));
            assert_eq!(wide, len == n, "a piece too wide for the key");
            assert_eq!(key, want[..len]);
            #[cfg(target_arch = "x86_64")]
            if Isa::detect() >= Isa::Avx2 {
                // SAFETY: the CPU has AVX2.
                let (key2, wide2) = keys_by(&|a| unsafe { keys_avx2(a) });
                assert_eq!(wide2, len == n);
                assert_eq!(key2, key, "the AVX2 build");
            }
            // A rigid brick's pieces get the rigid bit, the others are as without.
            let (key3, _) = keys_by(&|a| keys_of(a, |p| p % 7 == 3));
            for i in 0..len {
                assert_eq!(
                    key3[i],
                    key[i] | if piece[i] % 7 == 3 { KEY_RIGID } else { 0 }
                );
            }
        }
    }

    /// The keys of a state are those of the baseline loop with the rigid bricks' lookup, with
    /// and without rigid bricks and in every vector build the CPU has: a piece whose entry in
    /// the bricks' table is set gets the rigid bit, and only then.
    #[test]
    fn the_keys_of_a_state_are_those_of_its_rigid_bricks() {
        let scene = crate::Scene::from_toml_str(crate::preset("small-wall").unwrap(), &[]).unwrap();
        let voxels = crate::Simulation::new(scene, 0).unwrap().state.voxels;
        let max_piece = voxels.piece.iter().copied().max().unwrap() as usize;
        assert!(max_piece >= 2, "the small wall has bricks");
        let mut rigid = crate::rigid::RigidSet::default();
        for bricks in [vec![], vec![1], vec![1, max_piece]] {
            rigid.index_of_piece = vec![0; max_piece + 1];
            for (i, &p) in bricks.iter().enumerate() {
                rigid.index_of_piece[p] = i as u32 + 1;
            }
            let mut want = vec![0u32; voxels.len()];
            let arrays = (
                &mut want[..],
                &voxels.flags[..],
                &voxels.piece[..],
                &voxels.material[..],
                &voxels.energy[..],
            );
            let wide = keys_of(arrays, |p| rigid.brick_of_piece(p).is_some());
            let rigid_keys = want.iter().filter(|&&k| k & KEY_RIGID != 0).count();
            let in_bricks = voxels
                .piece
                .iter()
                .filter(|&&p| bricks.contains(&(p as usize)))
                .count();
            assert_eq!(rigid_keys, in_bricks, "bricks {bricks:?}");
            for isa in Isa::ALL.into_iter().filter(|&i| i <= Isa::detect()) {
                let mut key = Vec::new();
                assert_eq!(build_keys(&voxels, &rigid, isa, &mut key), wide);
                assert_eq!(key, want, "bricks {bricks:?}, the {isa:?} build");
            }
        }
    }

    /// The halo cells a refresh re-reads are exactly the halo cells within one lattice
    /// direction of a cell being updated, for no cell, one cell (at a face, an edge, a
    /// corner and inside the block), whole blocks and random sets; and the list it reads
    /// them by holds their local indices.
    #[test]
    fn the_halo_read_is_the_neighbours_of_the_updated_cells() {
        let brute = |updated: &CellMask| {
            let mut out = [0 as PlaneMask; LOCAL];
            for (z, &m) in updated.iter().enumerate() {
                for c in ones(m) {
                    let (x, y) = (c % BLOCK + 1, c / BLOCK + 1);
                    for o in OFFSETS {
                        let (lx, ly, lz) = (
                            (x as i32 + o[0]) as usize,
                            (y as i32 + o[1]) as usize,
                            (z as i32 + 1 + o[2]) as usize,
                        );
                        let edge = |i: usize| i == 0 || i == LOCAL - 1;
                        if edge(lx) || edge(ly) || edge(lz) {
                            out[lz] |= 1 << (lx + LOCAL * ly);
                        }
                    }
                }
            }
            out
        };
        let mut cases: Vec<CellMask> = vec![[0; BLOCK], [u64::MAX; BLOCK]];
        for (x, y, z) in [
            (0, 0, 0),
            (7, 7, 7),
            (0, 3, 4),
            (2, 7, 5),
            (3, 4, 0),
            (3, 4, 5),
        ] {
            let mut m = [0; BLOCK];
            m[z] = 1 << (x + BLOCK * y);
            cases.push(m);
        }
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for i in 0..200 {
            let mut m = [0; BLOCK];
            for w in &mut m {
                // Each cell in with probability 1/2, 1/4, … 1/32 (sparse and dense sets).
                s = crate::rng::mix64(s);
                *w = s;
                for j in 0..i % 5 {
                    *w &= crate::rng::mix64(s ^ (j + 1));
                }
            }
            cases.push(m);
        }
        for m in &cases {
            assert_eq!(halo_read(m), brute(m), "updated {m:x?}");
        }
        // The refresh's list holds the local indices of the cells read, each once: for a
        // whole block the whole halo but its eight corners (no lattice direction has three
        // non-zero components), for a cell at a block corner its 12 neighbours in the halo.
        let listed = |m: &CellMask| {
            let mut list = [0u16; HALO_CELLS];
            let n = halo_list(&halo_read(m), &mut list);
            let mut got: Vec<usize> = list[..n].iter().map(|&li| li as usize).collect();
            got.sort_unstable();
            got
        };
        let edge = |i: usize| i == 0 || i == LOCAL - 1;
        let mut want = Vec::new();
        for lz in 0..LOCAL {
            for ly in 0..LOCAL {
                for lx in 0..LOCAL {
                    if (1..3).contains(&[lx, ly, lz].iter().filter(|&&i| edge(i)).count()) {
                        want.push(local_index(lx, ly, lz));
                    }
                }
            }
        }
        want.sort_unstable();
        assert_eq!(want.len(), HALO_CELLS - 8);
        assert_eq!(listed(&[u64::MAX; BLOCK]), want);
        let mut corner = [0u64; BLOCK];
        corner[0] = 1;
        let mut want: Vec<usize> = OFFSETS
            .iter()
            .map(|o| [1 + o[0], 1 + o[1], 1 + o[2]].map(|i| i as usize))
            .filter(|c| c.contains(&0))
            .map(|c| local_index(c[0], c[1], c[2]))
            .collect();
        want.sort_unstable();
        assert_eq!(want.len(), 12);
        assert_eq!(listed(&corner), want);
    }

    /// A spring listed more than once, from either end, breaks once, at its first listing; a
    /// spring intact at one end only is not broken, and its bit stays.
    #[test]
    fn a_spring_listed_twice_breaks_once() {
        // Voxels 0, 1, 2 in a row along x (direction 0 is +x, 1 is −x): springs 0–1 and 1–2.
        // Voxels 3 and 4: only 3's half of their spring is intact.
        let mut voxels = VoxelSet::default();
        for v in 0..5 {
            voxels.push(MaterialId::Brick, v, [v as f32, 0.0, 0.0]);
        }
        voxels.springs = vec![0b01, 0b11, 0b10, 0b01, 0b00];
        let at = |v, w, k| Listed { v, w, k };
        let found = vec![
            vec![at(1, 0, 1), at(0, 1, 0), at(3, 4, 0)],
            vec![at(1, 2, 0), at(0, 1, 0), at(2, 1, 1)],
        ];
        let mut events = EventCounters::default();
        let mut solver = SolverState::default();
        let ends = break_springs(&mut voxels, &found, &mut events, &mut solver);
        assert_eq!(ends, [1, 0, 1, 2]);
        assert_eq!(voxels.springs, [0, 0, 0, 0b01, 0]);
        assert_eq!((events.springs_broken, events.broken_this_step), (2, 2));
        assert_eq!(
            (solver.broken_ends.as_slice(), solver.seeds.as_slice()),
            (&ends[..], &ends[..])
        );
    }

    /// A block buffer of jittered lattice positions with random materials, frost damage,
    /// broken springs, gone cells and growth; `uniform`: one material and piece (no
    /// interfaces).
    fn random_local(seed: u64, h: f32, uniform: bool) -> Local {
        let mut s = seed;
        let mut next = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        let mut buf = Local::new();
        for lz in 0..LOCAL {
            for ly in 0..LOCAL {
                for lx in 0..LOCAL {
                    let li = local_index(lx, ly, lz);
                    let mut jitter = || (next() % 2001) as f32 / 1000.0 - 1.0;
                    buf.px[li] = (lx as f32 + 0.05 * jitter()) * h;
                    buf.py[li] = (ly as f32 + 0.05 * jitter()) * h;
                    buf.pz[li] = (lz as f32 + 0.05 * jitter()) * h;
                    buf.rs[li] = 1.0 + 0.02 * (next() % 100) as f32 / 100.0;
                    let mat = if uniform {
                        1
                    } else {
                        next() % MATERIAL_COUNT as u32
                    };
                    let frost = if next() % 8 == 0 { KEY_FROST } else { 0 };
                    let gone = if next() % 10 == 0 { KEY_GONE } else { 0 };
                    let piece = if uniform { 0 } else { next() % 3 } << KEY_PIECE_SHIFT;
                    buf.key[li] = mat | frost | gone | piece;
                    buf.springs[li] = (next() | next()) & ((1 << NEIGHBOURS) - 1);
                    buf.id[li] = li as u32;
                    buf.wy[li] = (next() % 1000) as f32 * -1e-4;
                }
            }
        }
        buf
    }

    /// The rows at `b` (row slots `s`) as [`Kernel::sweep_block_with`] updates them with a
    /// kept copy's `pre`: the SSE2 kernel, four rows at once.
    #[cfg(target_arch = "x86_64")]
    unsafe fn rows_sse(
        kern: &Kernel,
        buf: &Local,
        b: Rows,
        pre: &mut Option<Box<Pre>>,
    ) -> [Lanes; 4] {
        let mut out = [Lanes::default(); 4];
        kern.relax_rows::<Sse, 4>(buf, pre, (b.0, b.1, b.2 | b.3), b.4, &mut out);
        out
    }

    /// The four-lane SSE2 kernel compiled with the features of [`Kernel::sweep_block_wide`]
    /// (VEX/EVEX encodings of the same operations).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,avx512f,avx512vl")]
    unsafe fn rows_wide(
        kern: &Kernel,
        buf: &Local,
        b: Rows,
        pre: &mut Option<Box<Pre>>,
    ) -> [Lanes; 4] {
        rows_sse(kern, buf, b, pre)
    }

    /// The eight-lane kernel as [`Kernel::sweep_block_wide`] calls it for four rows.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn rows_pairs(
        kern: &Kernel,
        buf: &Local,
        b: Rows,
        pre: &mut Option<Box<Pre>>,
    ) -> [Lanes; 4] {
        let mut out = [Lanes::default(); 4];
        let (at, s) = (b.0, b.1);
        let pairs = (
            [[at[0], at[1]], [at[2], at[3]]],
            [[s[0], s[1]], [s[2], s[3]]],
        );
        kern.relax_rows::<Avx2, 2>(buf, pre, (pairs.0, pairs.1, b.2 | b.3), b.4, &mut out);
        out
    }

    /// The eight-lane kernel as [`Kernel::sweep_block_avx2`] calls it: one vector at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn rows_pair(
        kern: &Kernel,
        buf: &Local,
        b: Rows,
        pre: &mut Option<Box<Pre>>,
    ) -> [Lanes; 4] {
        let mut out = [Lanes::default(); 4];
        let (at, s) = (b.0, b.1);
        let (lo, hi) = out.split_at_mut(2);
        kern.relax_rows::<Avx2, 1>(buf, pre, ([[at[0], at[1]]], [[s[0], s[1]]], b.2), b.4, lo);
        kern.relax_rows::<Avx2, 1>(buf, pre, ([[at[2], at[3]]], [[s[2], s[3]]], b.3), b.4, hi);
        out
    }

    /// Four rows of a colour plane: their first cells, their row slots, the slots' bits of
    /// rows 0–1 and 2–3, the x parity.
    type Rows = ([usize; 4], [usize; 4], u128, u128, usize);

    type Build = unsafe fn(&Kernel, &Local, Rows, &mut Option<Box<Pre>>) -> [Lanes; 4];

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_vector_kernel_gives_the_bits_of_the_scalar_one() {
        let isa = Isa::detect();
        let h = 0.01f32;
        let materials = MaterialTable::default();
        let pairs = PairTable::new(&materials, &MechanicsParams::default(), h as f64);
        let stiff = Stiffness::new(&pairs);
        let lattice = Lattice::new(1, 1, 1, 0, h as f64);
        let blocks = BlockGrid::new(&lattice);
        let mut half_rest = [0.0f32; NEIGHBOURS];
        for (k, r) in half_rest.iter_mut().enumerate() {
            *r = rest_factor(k) * h * 0.5;
        }
        let kern = Kernel {
            lattice: &lattice,
            blocks: &blocks,
            key: &[],
            springs: &[],
            material: &[],
            piece: &[],
            rest_scale: &[],
            pos: Shared(std::ptr::null_mut()),
            start: Shared(std::ptr::null_mut()),
            touch: Shared(std::ptr::null_mut()),
            voxels: 0,
            stiff: &stiff,
            mass: pairs.mass,
            half_rest,
            wide_pieces: false,
            g: 9.81,
            tol: 1e-9,
            step_stamp: 1,
            isa: Isa::Sse2,
        };
        let mut compared = 0;
        let mut builds: Vec<Build> = vec![rows_sse];
        if isa == Isa::Avx512 {
            builds.push(rows_wide);
        }
        if isa != Isa::Sse2 {
            builds.push(rows_pairs);
            builds.push(rows_pair);
        }
        let (mut loads, mut pure) = (0, 0);
        for seed in 0..30 {
            let mut buf = random_local(seed, h, seed >= 20);
            for li in 0..LOCAL * LOCAL * LOCAL {
                buf.kself[li] = stiff.same[(buf.key[li] & 0x1F) as usize];
            }
            for lz in 1..=BLOCK {
                for cx in 0..2 {
                    let bases: [usize; 4] =
                        std::array::from_fn(|r| local_index(1 + cx, 1 + 2 * r, lz));
                    let slots: [usize; 4] = std::array::from_fn(|r| row_slot(cx, 2 * r, lz - 1));
                    let bits = slots.map(|s| 1u128 << (s / 4));
                    let par = (1 + cx) & 1;
                    let rows_at: Rows = (bases, slots, bits[0] | bits[1], bits[2] | bits[3], par);
                    // SAFETY: the bases are inner cells of the padded buffer.
                    let mut rows = [Lanes::default(); 4];
                    unsafe {
                        kern.relax_lanes::<Sse, 4, COMPUTE>(
                            &buf, bases, slots, None, par, &mut rows,
                        )
                    };
                    // Each build without the bits of a kept copy (every lane), then with
                    // a kept copy's: worked out and stored, then loaded (the lanes the sweep
                    // moves: not gone).
                    for build in &builds {
                        let mut pre = None;
                        for round in 0..3 {
                            if round == 1 {
                                pre = Some(Box::new(Pre::new()));
                            }
                            if round == 2 {
                                let p = pre.as_deref().unwrap();
                                let all = bits.iter().fold(0, |a, b| a | b);
                                assert_eq!(p.ready, all);
                                loads += 1;
                                pure += (p.pure != 0) as usize;
                            }
                            // SAFETY: as above, and the features were detected.
                            let w = unsafe { build(&kern, &buf, rows_at, &mut pre) };
                            for r in 0..4 {
                                for lane in 0..4 {
                                    if round > 0 && buf.key[bases[r] + lane] & KEY_GONE != 0 {
                                        continue;
                                    }
                                    let got = (
                                        w[r].p.map(|a| a[lane].to_bits()),
                                        w[r].n[lane].to_bits(),
                                        w[r].evals[lane],
                                    );
                                    let want = (
                                        rows[r].p.map(|a| a[lane].to_bits()),
                                        rows[r].n[lane].to_bits(),
                                        rows[r].evals[lane],
                                    );
                                    assert_eq!(
                                        got, want,
                                        "seed {seed} round {round} row {r} lane {lane}"
                                    );
                                }
                            }
                        }
                    }
                    for (r, &base) in bases.iter().enumerate() {
                        for lane in 0..4 {
                            let li = base + lane;
                            if buf.key[li] & KEY_GONE != 0 {
                                continue;
                            }
                            let (p, n, e) = kern.relax(&buf, li, par);
                            let q = [rows[r].p[0][lane], rows[r].p[1][lane], rows[r].p[2][lane]];
                            assert_eq!(p.map(f32::to_bits), q.map(f32::to_bits), "cell {li}");
                            assert_eq!(n.to_bits(), rows[r].n[lane].to_bits(), "cell {li}");
                            assert_eq!(e, rows[r].evals[lane], "cell {li}");
                            compared += 1;
                        }
                    }
                }
            }
        }
        assert!(compared > 6000, "{compared} cells compared");
        assert!(
            pure > 0 && pure < loads,
            "{pure} of {loads} loaded rows without interfaces"
        );
    }
}
