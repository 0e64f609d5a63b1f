//! Rigid bricks (paper §4.3.3 and §5.2, DESIGN §7): above the rigidity threshold
//! (`simulation.rigid_bricks`) every brick's voxels move as one rigid body, with translation
//! *and rotation*, which the paper could not do (it had no torque).
//!
//! The springs stage calls [`RigidSet::take_active`] at the start of each relaxation sweep
//! (the voxels of rigid bricks leave the per-voxel update; their bricks are updated instead)
//! and [`RigidSet::relax`] after the sweep's eight colours. For each brick with an active
//! voxel, `relax`:
//!
//! 1. fits the brick's pose (c, R) to its voxels by shape matching (Müller, Heidelberger,
//!    Teschner, Gross, *Meshless deformations based on shape matching*, SIGGRAPH 2005, Eq. 5–7):
//!    c = x̄, A = Σ (x_i − x̄)(q_i − q̄)ᵀ, R = the rotation of the polar decomposition of A
//!    (extracted with Müller, Bender, Chentanez, Macklin, *A robust method to extract the
//!    rotational part of deformations*, MIG 2016), with q_i the rest positions (home cell
//!    centres) — the brick's voxels are always exactly rigid, so the fit recovers the pose;
//! 2. gathers the forces of the springs (and contacts) that join the brick to everything else,
//!    and gravity: F = Σ f_i, T = Σ r_i × f_i about the stiffness-weighted centre
//!    c_k = Σ K_i x_i / W, W = Σ K_i, with K_i the summed stiffness of voxel i's outside springs;
//! 3. takes the rigid analogue of the per-voxel Gauss–Seidel update Δx = f/Σk of
//!    [`crate::springs`]: Δc = F / W, Δθ = J⁻¹·T with J = Σ K_i (|r_i|² I − r_i r_iᵀ). About
//!    c_k the rigid stiffness is bounded by diag(W·I, J) (each voxel's stiffness block is at most
//!    K_i·I and Σ K_i r_i = 0 kills the coupling), so the step never overshoots, like the
//!    voxel update: it is the block Gauss–Seidel step of the brick's six degrees of freedom;
//! 4. writes every voxel from the new pose, x_i = c' + R'(q_i − q̄) (no rounding accumulates:
//!    positions are regenerated from the rest shape), when the step moves any voxel by more
//!    than the solver's tolerance; the brick's voxels then count as moved (their outside
//!    neighbours are relaxed next) and as touched (velocity, breakage).
//!
//! At convergence the net force and the net torque on every rigid brick vanish. Bricks are
//! updated one after the other in id order (Gauss–Seidel between bricks); inside a brick the
//! sums run over fixed chunks in order, so results do not depend on the thread count. A brick
//! with a fixed voxel (cut by a fixed face of the patch) is held where it is. Below the
//! threshold bricks stay stiff deformable bodies (transmission 0.99 springs), as in the paper.
//!
//! The set is derived data (bricks from `VoxelSet::piece`, rest shape from the home cells), so
//! it is rebuilt after a checkpoint is loaded and is not part of it.

use rayon::prelude::*;

use crate::lattice::{Lattice, NEIGHBOURS};
use crate::sim::StepContext;
use crate::springs::{contact, spring_force, strides, PairTable, SolverState};
use crate::voxel::{VoxelSet, FIXED};

/// Voxels per chunk of the fixed-order parallel sums.
const CHUNK: usize = 2048;

/// One rigid brick.
#[derive(Clone, Debug, Default)]
pub struct RigidBrick {
    /// Piece id of the brick (`VoxelSet::piece`).
    pub piece: u32,
    /// Its voxels, ascending.
    pub voxels: Vec<u32>,
    /// Its voxels with a lattice neighbour cell not in the brick (where outside forces act).
    pub boundary: Vec<u32>,
    /// Whether a voxel of it is fixed (the brick then never moves).
    pub pinned: bool,
}

/// Rigid bricks of a run and the solver's per-sweep scratch.
#[derive(Clone, Debug, Default)]
pub struct RigidSet {
    /// Whether [`RigidSet::build`] ran.
    pub built: bool,
    /// Rigid bricks, ascending piece id.
    pub bricks: Vec<RigidBrick>,
    /// Index into `bricks` + 1 per piece id (0 = not a rigid brick).
    pub index_of_piece: Vec<u32>,
    /// Sweep stamp per brick (dedupe in `take_active`).
    stamp: Vec<u32>,
    epoch: u32,
    /// Brick updates and wall-clock seconds of the rigid stage in the last step, and in total.
    pub last_updates: u64,
    pub last_s: f64,
    pub total_s: f64,
    /// Step the `last_*` counters belong to.
    last_step: u64,
}

/// A rigid pose: x = c + R·(q − q̄) for rest position q.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Where the rest centre q̄ is now, m.
    pub c: [f64; 3],
    /// Rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// The rest centre q̄ (patch coordinates, m).
    pub qbar: [f64; 3],
}

impl Pose {
    /// Current position of rest position `q`.
    pub fn apply(&self, q: [f64; 3]) -> [f64; 3] {
        let d = mat_vec(
            &self.r,
            [
                q[0] - self.qbar[0],
                q[1] - self.qbar[1],
                q[2] - self.qbar[2],
            ],
        );
        [self.c[0] + d[0], self.c[1] + d[1], self.c[2] + d[2]]
    }

    /// The rotation as a rotation vector (axis × angle, rad).
    pub fn rotation_vector(&self) -> [f64; 3] {
        let r = &self.r;
        let c = ((r[0][0] + r[1][1] + r[2][2] - 1.0) * 0.5).clamp(-1.0, 1.0);
        let angle = c.acos();
        let v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
        let s = dot(v, v).sqrt();
        if s < 1e-300 {
            return [0.0; 3];
        }
        [v[0] / s * angle, v[1] / s * angle, v[2] / s * angle]
    }
}

impl RigidSet {
    /// Finds the rigid bricks of the run (once): bricks whose material passes the scene's
    /// rigidity threshold.
    pub fn build(&mut self, ctx: &StepContext, lattice: &Lattice, voxels: &VoxelSet) {
        if self.built {
            return;
        }
        self.built = true;
        let rule = ctx.scene.simulation.rigid_bricks;
        if !rule.enabled() {
            return;
        }
        let max_piece = voxels.piece.iter().copied().max().unwrap_or(0) as usize;
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); max_piece + 1];
        for (v, &p) in voxels.piece.iter().enumerate() {
            if p != 0 && voxels.in_wall(v) {
                members[p as usize].push(v as u32);
            }
        }
        self.index_of_piece = vec![0; max_piece + 1];
        for (p, vs) in members.into_iter().enumerate() {
            if vs.is_empty() {
                continue;
            }
            let e = ctx.materials.by_code(voxels.material[vs[0] as usize]);
            if !rule.is_rigid(e.young_modulus_pa) {
                continue;
            }
            let pinned = vs.iter().any(|&v| voxels.flags[v as usize] & FIXED != 0);
            let boundary = vs
                .iter()
                .copied()
                .filter(|&v| {
                    let cell = voxels.cell[v as usize] as usize;
                    (0..NEIGHBOURS).any(|k| match lattice.neighbour(cell, k) {
                        None => true,
                        Some(n) => {
                            let w = lattice.occupancy[n];
                            w == crate::lattice::EMPTY || voxels.piece[w as usize] != p as u32
                        }
                    })
                })
                .collect();
            self.bricks.push(RigidBrick {
                piece: p as u32,
                voxels: vs,
                boundary,
                pinned,
            });
            self.index_of_piece[p] = self.bricks.len() as u32;
        }
        self.stamp = vec![0; self.bricks.len()];
    }

    /// The rigid brick voxel `v` belongs to, if any.
    #[inline]
    pub fn brick_of(&self, voxels: &VoxelSet, v: usize) -> Option<usize> {
        self.brick_of_piece(voxels.piece[v])
    }

    /// The rigid brick of piece `p`, if any.
    #[inline]
    pub fn brick_of_piece(&self, p: u32) -> Option<usize> {
        match self.index_of_piece.get(p as usize) {
            Some(&i) if i > 0 => Some(i as usize - 1),
            _ => None,
        }
    }

    /// Removes the voxels of rigid bricks from the solver's `active` list (keeping its order)
    /// and returns the bricks they belong to, ascending: those are relaxed whole by
    /// [`RigidSet::relax`] after the sweep.
    pub fn take_active(
        &mut self,
        ctx: &StepContext,
        lattice: &Lattice,
        voxels: &VoxelSet,
        active: &mut Vec<u32>,
    ) -> Vec<u32> {
        self.build(ctx, lattice, voxels);
        if self.last_step != ctx.step {
            self.last_step = ctx.step;
            self.last_updates = 0;
            self.last_s = 0.0;
        }
        if self.bricks.is_empty() {
            return Vec::new();
        }
        self.epoch = self.epoch.wrapping_add(1).max(1);
        let mut bricks = Vec::new();
        active.retain(|&v| match self.brick_of(voxels, v as usize) {
            Some(b) => {
                if self.stamp[b] != self.epoch {
                    self.stamp[b] = self.epoch;
                    bricks.push(b as u32);
                }
                false
            }
            None => true,
        });
        bricks.sort_unstable();
        bricks
    }

    /// One rigid update of each brick in `bricks` (see the module doc). Moved bricks' boundary
    /// voxels are appended to `moved`; every voxel of a moved brick is recorded as touched in
    /// this step (`touched`, `solver.touch`, its start position in `voxels.vel`).
    #[allow(clippy::too_many_arguments)]
    pub fn relax(
        &mut self,
        ctx: &StepContext,
        bricks: &[u32],
        lattice: &Lattice,
        voxels: &mut VoxelSet,
        solver: &mut SolverState,
        pairs: &PairTable,
        tol: f32,
        touched: &mut Vec<u32>,
        moved: &mut Vec<u32>,
    ) {
        if bricks.is_empty() {
            return;
        }
        let t0 = std::time::Instant::now();
        let g = ctx.scene.mechanics.gravity_m_s2;
        let step_stamp = (ctx.step as u32).wrapping_add(1);
        for &b in bricks {
            let brick = &self.bricks[b as usize];
            if brick.pinned {
                continue;
            }
            self.last_updates += 1;
            let Some(pose) = step_pose(lattice, voxels, solver, pairs, brick, g, tol) else {
                continue;
            };
            if !pose_is_finite(&pose) {
                solver.report_nonfinite("springs", ctx.step, brick.voxels[0]);
                continue;
            }
            for &v in &brick.voxels {
                let vi = v as usize;
                if solver.touch[vi] != step_stamp {
                    solver.touch[vi] = step_stamp;
                    touched.push(v);
                    // The start position, parked in the velocity until the stage's end
                    // (springs::run).
                    voxels.vel[vi] = voxels.pos[vi];
                }
            }
            write_pose(lattice, voxels, &brick.voxels, &pose);
            moved.extend_from_slice(&brick.boundary);
        }
        let dt = t0.elapsed().as_secs_f64();
        self.last_s += dt;
        self.total_s += dt;
    }
}

fn pose_is_finite(p: &Pose) -> bool {
    p.c.iter()
        .chain(p.r.iter().flatten())
        .all(|x| x.is_finite())
}

/// Rest position (home cell centre) of voxel `v`, m.
#[inline]
fn rest(lattice: &Lattice, voxels: &VoxelSet, v: u32) -> [f64; 3] {
    lattice.cell_centre(voxels.cell[v as usize] as usize)
}

/// Fixed-order parallel sum of `f` over `ids`.
fn sum_over<T, F>(ids: &[u32], zero: T, f: F, add: fn(T, T) -> T) -> T
where
    T: Copy + Send + Sync,
    F: Fn(u32) -> T + Sync,
{
    let parts: Vec<T> = ids
        .par_chunks(CHUNK)
        .map(|c| c.iter().fold(zero, |a, &v| add(a, f(v))))
        .collect();
    parts.into_iter().fold(zero, add)
}

type Sums = [f64; 16];

fn add16(mut a: Sums, b: Sums) -> Sums {
    for i in 0..16 {
        a[i] += b[i];
    }
    a
}

/// Shape matching (Müller et al. 2005, Eq. 5–7): the rigid pose that best maps the rest
/// positions (home cell centres) of `ids` onto their current positions.
pub fn fit_pose(lattice: &Lattice, voxels: &VoxelSet, ids: &[u32]) -> Pose {
    let n = ids.len().max(1) as f64;
    // Means of x and q, then A = Σ (x − x̄)(q − q̄)ᵀ (accumulated as Σ x qᵀ − n x̄ q̄ᵀ about a
    // local origin, the first rest position, to keep the sums well conditioned).
    let o = rest(lattice, voxels, ids[0]);
    let s = sum_over(
        ids,
        [0.0; 16],
        |v| {
            let x = voxels.pos[v as usize];
            let q = rest(lattice, voxels, v);
            let x = [x[0] as f64 - o[0], x[1] as f64 - o[1], x[2] as f64 - o[2]];
            let q = [q[0] - o[0], q[1] - o[1], q[2] - o[2]];
            let mut t = [0.0; 16];
            t[0..3].copy_from_slice(&x);
            t[3..6].copy_from_slice(&q);
            for i in 0..3 {
                for j in 0..3 {
                    t[6 + 3 * i + j] = x[i] * q[j];
                }
            }
            t
        },
        add16,
    );
    let xm = [s[0] / n, s[1] / n, s[2] / n];
    let qm = [s[3] / n, s[4] / n, s[5] / n];
    let mut a = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            a[i][j] = s[6 + 3 * i + j] - n * xm[i] * qm[j];
        }
    }
    Pose {
        c: [xm[0] + o[0], xm[1] + o[1], xm[2] + o[2]],
        r: rotation_of(&a),
        qbar: [qm[0] + o[0], qm[1] + o[1], qm[2] + o[2]],
    }
}

/// The rotational part of `a` (polar decomposition), by the iteration of Müller, Bender,
/// Chentanez & Macklin 2016 (a quaternion rotated towards Σ_k r_k × a_k until it stops).
pub fn rotation_of(a: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let col = |m: &[[f64; 3]; 3], k: usize| [m[0][k], m[1][k], m[2][k]];
    let mut q = [1.0f64, 0.0, 0.0, 0.0];
    for _ in 0..64 {
        let r = quat_matrix(q);
        let mut w = [0.0; 3];
        let mut d = 0.0;
        for k in 0..3 {
            let (rk, ak) = (col(&r, k), col(a, k));
            let c = cross(rk, ak);
            for i in 0..3 {
                w[i] += c[i];
            }
            d += dot(rk, ak);
        }
        let s = 1.0 / (d.abs() + 1e-300);
        let w = [w[0] * s, w[1] * s, w[2] * s];
        let angle = dot(w, w).sqrt();
        if angle < 1e-15 {
            break;
        }
        q = quat_mul(axis_angle(w, angle), q);
        let nq = dot4(q, q).sqrt();
        q = [q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq];
    }
    quat_matrix(q)
}

/// The brick's new pose after one rigid Gauss–Seidel step, or `None` when the step moves no
/// voxel by more than `tol` (or nothing holds the brick).
fn step_pose(
    lattice: &Lattice,
    voxels: &VoxelSet,
    solver: &SolverState,
    pairs: &PairTable,
    brick: &RigidBrick,
    g: f64,
    tol: f32,
) -> Option<Pose> {
    let pose = fit_pose(lattice, voxels, &brick.boundary);
    let qbar = pose.qbar;
    let stride = strides(lattice);
    let h = lattice.h as f32;
    let rs = &solver.rest_scale;
    let piece = brick.piece;
    let o = pose.c;
    // Per boundary voxel: outside force f, stiffness K; summed with K·x, K·x xᵀ and x × f
    // about the local origin o: [K, Kx(3), Kxx(6: xx,yy,zz,xy,xz,yz), F(3), x×f(3)] = 16.
    let s = sum_over(
        &brick.boundary,
        [0.0; 16],
        |v| {
            let vi = v as usize;
            let x = voxels.pos[vi];
            let cell = voxels.cell[vi] as usize;
            let at = lattice.coords(cell);
            let mut f = [0.0f32; 3];
            let mut ksum = 0.0f32;
            for k in 0..NEIGHBOURS {
                let Some(w) = contact(lattice, voxels, &stride, cell, at, k) else {
                    continue;
                };
                if voxels.piece[w] == piece {
                    continue;
                }
                let Some((fk, kk)) = spring_force(voxels, pairs, rs, h, vi, w, k) else {
                    continue;
                };
                f[0] += fk[0];
                f[1] += fk[1];
                f[2] += fk[2];
                ksum += kk;
            }
            let k = ksum as f64;
            let p = [x[0] as f64 - o[0], x[1] as f64 - o[1], x[2] as f64 - o[2]];
            let f = [f[0] as f64, f[1] as f64, f[2] as f64];
            let t = cross(p, f);
            [
                k,
                k * p[0],
                k * p[1],
                k * p[2],
                k * p[0] * p[0],
                k * p[1] * p[1],
                k * p[2] * p[2],
                k * p[0] * p[1],
                k * p[0] * p[2],
                k * p[1] * p[2],
                f[0],
                f[1],
                f[2],
                t[0],
                t[1],
                t[2],
            ]
        },
        add16,
    );
    let w = s[0];
    if w <= 0.0 {
        return None;
    }
    // Gravity on every voxel of the brick: M·g at the centre of mass.
    let mass: f64 = brick
        .voxels
        .iter()
        .map(|&v| pairs.mass[voxels.material[v as usize] as usize] as f64)
        .sum();
    let qcom = {
        let mut m = [0.0; 3];
        for &v in &brick.voxels {
            let q = rest(lattice, voxels, v);
            let mv = pairs.mass[voxels.material[v as usize] as usize] as f64;
            for i in 0..3 {
                m[i] += mv * (q[i] - qbar[i]);
            }
        }
        [m[0] / mass, m[1] / mass, m[2] / mass]
    };
    let com = mat_vec(&pose.r, qcom); // relative to o = pose.c
    let fg = [0.0, -mass * g, 0.0];
    let tg = cross(com, fg);
    // Stiffness-weighted centre c_k (relative to o) and the sums about it.
    let ck = [s[1] / w, s[2] / w, s[3] / w];
    let f = [s[10] + fg[0], s[11] + fg[1], s[12] + fg[2]];
    // T about c_k = Σ (p − c_k) × f = Σ p × f − c_k × F.
    let tp = [s[13] + tg[0], s[14] + tg[1], s[15] + tg[2]];
    let ckf = cross(ck, f);
    let t = [tp[0] - ckf[0], tp[1] - ckf[1], tp[2] - ckf[2]];
    // J = Σ K (|r|² I − r rᵀ), r = p − c_k: second moments about c_k.
    let mxx = s[4] - w * ck[0] * ck[0];
    let myy = s[5] - w * ck[1] * ck[1];
    let mzz = s[6] - w * ck[2] * ck[2];
    let mxy = s[7] - w * ck[0] * ck[1];
    let mxz = s[8] - w * ck[0] * ck[2];
    let myz = s[9] - w * ck[1] * ck[2];
    let mut j = [
        [myy + mzz, -mxy, -mxz],
        [-mxy, mxx + mzz, -myz],
        [-mxz, -myz, mxx + myy],
    ];
    let tr = j[0][0] + j[1][1] + j[2][2];
    for (i, row) in j.iter_mut().enumerate() {
        row[i] += 1e-9 * tr + 1e-300;
    }
    let dc = [f[0] / w, f[1] / w, f[2] / w];
    let dth = solve3(&j, t).unwrap_or([0.0; 3]);
    // Largest voxel displacement of the step: |Δc| + |Δθ|·max |r|.
    let rmax = brick
        .boundary
        .iter()
        .map(|&v| {
            let x = voxels.pos[v as usize];
            let r = [
                x[0] as f64 - o[0] - ck[0],
                x[1] as f64 - o[1] - ck[1],
                x[2] as f64 - o[2] - ck[2],
            ];
            dot(r, r)
        })
        .fold(0.0f64, f64::max)
        .sqrt();
    let step = dot(dc, dc).sqrt() + dot(dth, dth).sqrt() * rmax;
    if !step.is_finite() {
        // Reported by the caller.
        return Some(Pose {
            c: [f64::NAN; 3],
            ..pose
        });
    }
    if step <= tol as f64 {
        return None;
    }
    // Rotate about c_k by Δθ, translate by Δc: R' = R_Δ·R, c' = o + c_k + Δc + R_Δ·(−c_k).
    let angle = dot(dth, dth).sqrt();
    let rd = if angle > 0.0 {
        quat_matrix(axis_angle(dth, angle))
    } else {
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    };
    let back = mat_vec(&rd, [-ck[0], -ck[1], -ck[2]]);
    Some(Pose {
        c: [
            o[0] + ck[0] + dc[0] + back[0],
            o[1] + ck[1] + dc[1] + back[1],
            o[2] + ck[2] + dc[2] + back[2],
        ],
        r: mat_mul(&rd, &pose.r),
        qbar,
    })
}

/// Writes x_i = c + R·(q_i − q̄) for every voxel of `ids`.
fn write_pose(lattice: &Lattice, voxels: &mut VoxelSet, ids: &[u32], pose: &Pose) {
    let vx = &*voxels;
    let new: Vec<[f32; 3]> = ids
        .par_iter()
        .with_min_len(CHUNK)
        .map(|&v| {
            let x = pose.apply(rest(lattice, vx, v));
            [x[0] as f32, x[1] as f32, x[2] as f32]
        })
        .collect();
    for (&v, p) in ids.iter().zip(new) {
        voxels.pos[v as usize] = p;
    }
}
#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn dot4(a: [f64; 4], b: [f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// Solves m·x = b (Cramer's rule); `None` if singular.
fn solve3(m: &[[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = dot(m[0], cross(m[1], m[2]));
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let col = |k: usize| [m[0][k], m[1][k], m[2][k]];
    let (c0, c1, c2) = (col(0), col(1), col(2));
    Some([
        dot(b, cross(c1, c2)) / det,
        dot(c0, cross(b, c2)) / det,
        dot(c0, cross(c1, b)) / det,
    ])
}

/// Quaternion (w, x, y, z) of a rotation by `angle` about `v / |v|`.
fn axis_angle(v: [f64; 3], angle: f64) -> [f64; 4] {
    let s = (angle * 0.5).sin() / angle;
    [(angle * 0.5).cos(), v[0] * s, v[1] * s, v[2] * s]
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Rotation matrix (row-major) of a unit quaternion (w, x, y, z).
pub fn quat_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}
