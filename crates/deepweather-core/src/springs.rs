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
//! Only *active* voxels are updated: those seeded by the other stages (growth changed,
//! springs broke, voxels created) and their neighbours, and those whose last update exceeded
//! `mechanics.tolerance_m` (the force threshold of paper §4.2). Unconverged voxels carry over
//! to the next step (warm start), so the cost follows the active region, not the wall.

use rayon::prelude::*;

use crate::lattice::{rest_factor, Lattice, NEIGHBOURS, OFFSETS};
use crate::material::{MaterialId, MaterialTable, MATERIAL_COUNT};
use crate::scene::MechanicsParams;
use crate::sim::StepContext;
use crate::state::State;
use crate::voxel::{VoxelSet, FALLEN, FIXED, FROST_DAMAGED};

/// The active set grows by the neighbours of the moved voxels every this many sweeps; in
/// between, only the voxels that moved are updated again.
const DILATE_EVERY: u32 = 2;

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

/// Parity colour of a voxel's home cell.
#[inline]
fn colour(lattice: &Lattice, cell: u32) -> usize {
    let (ix, iy, kz) = lattice.coords(cell as usize);
    (ix & 1) | ((iy & 1) << 1) | ((kz & 1) << 2)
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

/// Adds `v` and its spring partners (movable ones) to `out`, once per epoch.
fn activate(
    lattice: &Lattice,
    voxels: &VoxelSet,
    stride: &[isize; NEIGHBOURS],
    stamp: &mut [u32],
    epoch: u32,
    v: usize,
    out: &mut Vec<u32>,
) {
    if v < voxels.len() && movable(voxels, v) && stamp[v] != epoch {
        stamp[v] = epoch;
        out.push(v as u32);
    }
    let cell = voxels.cell[v] as usize;
    let at = lattice.coords(cell);
    for k in 0..NEIGHBOURS {
        if let Some(w) = contact(lattice, voxels, stride, cell, at, k) {
            if movable(voxels, w) && stamp[w] != epoch {
                stamp[w] = epoch;
                out.push(w as u32);
            }
        }
    }
}

/// The movable voxels among `seeds` and their contacts, once each, ascending: [`activate`]
/// in parallel. Marks are claimed with an atomic swap on the stamps, so each voxel is taken by
/// exactly one worker; the sort makes the result independent of which one.
fn activate_all(
    lattice: &Lattice,
    voxels: &VoxelSet,
    stride: &[isize; NEIGHBOURS],
    stamp: &mut [u32],
    epoch: u32,
    seeds: &[u32],
) -> Vec<u32> {
    use std::sync::atomic::{AtomicU32, Ordering};
    // SAFETY: AtomicU32 has the size and alignment of u32, and `stamp` is borrowed mutably
    // for the whole call, so no other access aliases it.
    let marks: &[AtomicU32] = unsafe { &*(stamp as *mut [u32] as *const [AtomicU32]) };
    let claim = |w: usize, out: &mut Vec<u32>| {
        if movable(voxels, w) && marks[w].swap(epoch, Ordering::Relaxed) != epoch {
            out.push(w as u32);
        }
    };
    let parts: Vec<Vec<u32>> = seeds
        .par_chunks(1024)
        .map(|chunk| {
            let mut out = Vec::with_capacity(chunk.len() * 4);
            for &v in chunk {
                let v = v as usize;
                claim(v, &mut out);
                let cell = voxels.cell[v] as usize;
                let at = lattice.coords(cell);
                for k in 0..NEIGHBOURS {
                    if let Some(w) = contact(lattice, voxels, stride, cell, at, k) {
                        claim(w, &mut out);
                    }
                }
            }
            out
        })
        .collect();
    let mut all = Vec::with_capacity(parts.iter().map(Vec::len).sum());
    for p in parts {
        all.extend_from_slice(&p);
    }
    all.par_sort_unstable();
    all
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
    let (x, y) = (voxels.pos[v], voxels.pos[w]);
    let d = [y[0] - x[0], y[1] - x[1], y[2] - x[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let rest = rest_factor(k) * h * 0.5 * (rest_scale[v] + rest_scale[w]);
    if !intact && len >= rest {
        return None;
    }
    let s = kk * (len - rest) / len;
    Some(([s * d[0], s * d[1], s * d[2]], kk))
}

/// One relaxation update of voxel `v`: its new position and the update's length.
#[inline]
#[allow(clippy::too_many_arguments)]
fn relax(
    lattice: &Lattice,
    voxels: &VoxelSet,
    pairs: &PairTable,
    rest_scale: &[f32],
    stride: &[isize; NEIGHBOURS],
    h: f32,
    g: f32,
    v: usize,
) -> ([f32; 3], f32, u32) {
    let x = voxels.pos[v];
    let mut f = [0.0f32, -pairs.mass[voxels.material[v] as usize] * g, 0.0];
    let mut ksum = 0.0f32;
    let mut evals = 0u32;
    let cell = voxels.cell[v] as usize;
    let at = lattice.coords(cell);
    for k in 0..NEIGHBOURS {
        let Some(w) = contact(lattice, voxels, stride, cell, at, k) else {
            continue;
        };
        let Some((fk, kk)) = spring_force(voxels, pairs, rest_scale, h, v, w, k) else {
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

/// Runs the springs stage for one step.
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
    let stride = strides(lattice);
    let h = lattice.h as f32;
    let g = mp.gravity_m_s2 as f32;
    // Positions are f32 in patch coordinates, so they resolve ~ε·extent (6e-8 m at 0.9 m):
    // below that, updates are rounding noise and would keep the whole wall active.
    let extent = lattice.nx.max(lattice.ny).max(lattice.nk()) as f32 * h;
    let tol = (mp.tolerance_m as f32).max(f32::EPSILON * extent);
    let step_stamp = (ctx.step as u32).wrapping_add(1);

    // The first step: every movable voxel is checked once (gravity and any initial growth).
    let mut active: Vec<u32> = if ctx.step == 0 && solver.residual.is_empty() {
        (0..voxels.len() as u32)
            .filter(|&v| movable(voxels, v as usize))
            .collect()
    } else {
        let epoch = solver.next_epoch();
        let mut a = Vec::with_capacity(solver.residual.len() + 19 * solver.seeds.len());
        for &v in &solver.residual {
            let v = v as usize;
            if movable(voxels, v) && solver.stamp[v] != epoch {
                solver.stamp[v] = epoch;
                a.push(v as u32);
            }
        }
        let seeds = std::mem::take(&mut solver.seeds);
        for &v in &seeds {
            activate(
                lattice,
                voxels,
                &stride,
                &mut solver.stamp,
                epoch,
                v as usize,
                &mut a,
            );
        }
        a.sort_unstable();
        a
    };
    solver.seeds.clear();

    let prev = std::mem::take(&mut solver.touched);
    solver.touched_start.clear();
    let mut touched: Vec<u32> = Vec::new();
    let mut sweeps = 0;
    let mut updates = 0u64;
    let mut evals = 0u64;
    let pairs = solver.pairs.as_ref().expect("built above").clone();
    let mut buckets: [Vec<u32>; 8] = Default::default();
    for _ in 0..mp.iterations {
        if active.is_empty() {
            break;
        }
        sweeps += 1;
        // Rigid bricks (crate::rigid) leave the per-voxel update and are relaxed whole below.
        let rigid_bricks = rigid.take_active(ctx, lattice, voxels, &mut active);
        for b in buckets.iter_mut() {
            b.clear();
        }
        for &v in &active {
            buckets[colour(lattice, voxels.cell[v as usize])].push(v);
        }
        let mut moved: Vec<u32> = Vec::new();
        for bucket in &buckets {
            let rs = &solver.rest_scale;
            let vx = &*voxels;
            let results: Vec<([f32; 3], f32, u32)> = bucket
                .par_iter()
                .with_min_len(256)
                .map(|&v| relax(lattice, vx, &pairs, rs, &stride, h, g, v as usize))
                .collect();
            updates += bucket.len() as u64;
            for (&v, &(p, n, e)) in bucket.iter().zip(&results) {
                let vi = v as usize;
                evals += e as u64;
                if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite() && n.is_finite()) {
                    solver.report_nonfinite("springs", ctx.step, v);
                    continue;
                }
                if n <= 0.0 {
                    continue;
                }
                if solver.touch[vi] != step_stamp {
                    solver.touch[vi] = step_stamp;
                    touched.push(v);
                    solver.touched_start.push(voxels.pos[vi]);
                }
                voxels.pos[vi] = p;
                if n > tol {
                    moved.push(v);
                }
            }
        }
        rigid.relax(
            ctx,
            &rigid_bricks,
            lattice,
            voxels,
            solver,
            &pairs,
            tol,
            &mut touched,
            &mut moved,
        );
        if sweeps % DILATE_EVERY == 0 || moved.len() < 4096 {
            let epoch = solver.next_epoch();
            active = activate_all(lattice, voxels, &stride, &mut solver.stamp, epoch, &moved);
        } else {
            // The rigid step may add voxels that also moved on their own.
            moved.sort_unstable();
            moved.dedup();
            active = moved;
        }
    }
    solver.residual = active;
    solver.last_sweeps = sweeps;
    solver.last_updates = updates;
    solver.last_spring_evals = evals;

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
    order.sort_unstable_by_key(|&i| touched[i]);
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
