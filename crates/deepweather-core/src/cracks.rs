//! Stage 6 — cracks: crack points clustered and merged into cracks (paper §4.3.4, DESIGN §8).
//!
//! The paper's four steps, each iteration:
//!
//! 1. crack points already assigned to a crack are not processed again;
//! 2. an unassigned crack point whose voxel is no longer in the wall (it fell) is removed;
//! 3. each remaining new point p joins the crack of the nearest assigned point within the
//!    radius r (`mechanics.crack_radius_h`·h), or starts a new crack; every point q within r
//!    is pulled into that crack, and every intact spring crossing the segment p–q is broken
//!    (a spring crosses when the two segments come closer than h/2 with the closest points
//!    inside both; "inside" keeps 10 % of each segment's length from its ends, so springs that
//!    start at the crack points' own voxels do not count);
//! 4. cracks sharing points are merged (union–find over crack ids).
//!
//! A spatial hash with cells of edge 2r makes the neighbour query constant time, so the stage
//! is linear in the number of new crack points. Each point remembers the point it joined,
//! which gives every crack a tree of edges: the polylines written by [`write_cracks_ply`].

use std::io::Write;

use crate::bits::{ones, BitSet};
use crate::error::OutputError;
use crate::fasthash::FastMap;
use rayon::prelude::*;

use crate::lattice::{Lattice, EMPTY, NEIGHBOURS, OFFSETS};
use crate::sim::StepContext;
use crate::springs::{break_springs, Listed};
use crate::state::State;
use crate::voxel::VoxelSet;

/// No point / no crack.
pub const NONE: u32 = u32::MAX;

/// Edge of the spatial hash's cells, in crack radii: a query reads the cells its box of
/// edge 2r overlaps, 8 of them nearly always (27 with cells of edge r, which checkpoints of
/// earlier versions keep; both give the same points).
const CELL_RADII: f32 = 2.0;

/// The assigned crack points, their crack ids (0.. in order of appearance) and the crack edges
/// (pairs of indices into `points`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CrackView {
    pub points: Vec<[f32; 3]>,
    pub crack: Vec<u32>,
    pub edges: Vec<(u32, u32)>,
}

/// Crack points and cracks.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct CrackSet {
    /// Position of each crack point, patch coordinates, m (fixed once placed).
    pub points: Vec<[f32; 3]>,
    /// Voxel that placed each point.
    pub voxel: Vec<u32>,
    /// Raw crack id of each point (`NONE` while unassigned or removed); see [`CrackSet::crack_of`].
    pub crack: Vec<u32>,
    /// The point each point joined (`NONE` for the first point of a crack): the crack's edges.
    pub link: Vec<u32>,
    /// Whether the point was removed (step 2).
    pub removed: Vec<bool>,
    /// Union–find parent over raw crack ids.
    pub parent: Vec<u32>,
    /// Points placed since the last cracks stage.
    pub pending: Vec<u32>,
    /// The crack point of each voxel that has one.
    pub by_voxel: FastMap<u32, u32>,
    /// Spatial hash: cell (of edge `cell`) → assigned points.
    grid: FastMap<(i32, i32, i32), Vec<u32>>,
    /// Edge of the hash cells, m (0 until the first run).
    cell: f32,
    /// Number of cracks (distinct roots).
    pub count: u64,
    /// Springs broken because they crossed a crack segment (step 3).
    pub crossing_broken: u64,
}

impl CrackSet {
    /// Places a crack point for voxel `v` at `pos`, unless `v` already has one.
    pub fn add_point(&mut self, v: u32, pos: [f32; 3]) {
        let id = self.points.len() as u32;
        let std::collections::hash_map::Entry::Vacant(slot) = self.by_voxel.entry(v) else {
            return;
        };
        slot.insert(id);
        self.points.push(pos);
        self.voxel.push(v);
        self.crack.push(NONE);
        self.link.push(NONE);
        self.removed.push(false);
        self.pending.push(id);
    }

    /// [`CrackSet::add_point`] for each voxel of `voxels` in order, at its position in
    /// `pos` (one per voxel): the voxels that already have a point are found in parallel, a
    /// voxel listed again by a bit per voxel, and the new points are appended together.
    pub fn add_points(&mut self, voxels: &[u32], pos: &[[f32; 3]]) {
        let known: Vec<bool> = voxels
            .par_iter()
            .with_min_len(1024)
            .map(|v| self.by_voxel.contains_key(v))
            .collect();
        let mut listed = BitSet::new(pos.len());
        let mut new = Vec::new();
        for (&v, known) in voxels.iter().zip(known) {
            if !known && listed.insert(v as usize) {
                new.push(v);
            }
        }
        let first = self.points.len() as u32;
        let ids = first..first + new.len() as u32;
        self.by_voxel.reserve(new.len());
        self.by_voxel.extend(new.iter().copied().zip(ids.clone()));
        self.points.extend(new.iter().map(|&v| pos[v as usize]));
        self.voxel.extend_from_slice(&new);
        let n = self.points.len();
        self.crack.resize(n, NONE);
        self.link.resize(n, NONE);
        self.removed.resize(n, false);
        self.pending.extend(ids);
    }

    fn find(&mut self, mut c: u32) -> u32 {
        while self.parent[c as usize] != c {
            let p = self.parent[c as usize];
            self.parent[c as usize] = self.parent[p as usize];
            c = p;
        }
        c
    }

    /// The crack (root id) of point `p`, or `NONE`.
    pub fn crack_of(&self, p: usize) -> u32 {
        let mut c = self.crack[p];
        if c == NONE {
            return NONE;
        }
        while self.parent[c as usize] != c {
            c = self.parent[c as usize];
        }
        c
    }

    fn key(&self, p: [f32; 3]) -> (i32, i32, i32) {
        let c = self.cell;
        (
            (p[0] / c).floor() as i32,
            (p[1] / c).floor() as i32,
            (p[2] / c).floor() as i32,
        )
    }

    /// Assigned points within `r` of `p` with an id below `before`, ascending. The hash's lists
    /// hold their points in id order (placed in that order), so each is read only up to
    /// `before`. The cells read are those the box of half-edge r (and a margin for rounding)
    /// around `p` overlaps: with cells of edge 2r, 8 of them nearly always, for any r and cell
    /// edge the same answer.
    fn near(&self, p: [f32; 3], r: f32, before: u32) -> Vec<u32> {
        let m = r * (1.0 + 1e-3);
        let lo = self.key([p[0] - m, p[1] - m, p[2] - m]);
        let hi = self.key([p[0] + m, p[1] + m, p[2] + m]);
        let mut out = Vec::new();
        for i in lo.0..=hi.0 {
            for j in lo.1..=hi.1 {
                for k in lo.2..=hi.2 {
                    if let Some(list) = self.grid.get(&(i, j, k)) {
                        for &q in list.iter().take_while(|&&q| q < before) {
                            if dist2(self.points[q as usize], p) <= r * r {
                                out.push(q);
                            }
                        }
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }

    /// Steps 1–4 without the crossing springs for the points placed since the last call, in
    /// the paper's order (point by point, ascending id): returns the segments p–q whose
    /// crossing springs break (step 3.3), in the order the paper visits them. `in_wall(v)`
    /// says whether voxel v is still in the wall (step 2).
    fn cluster(&mut self, in_wall: impl Fn(u32) -> bool, r: f32) -> Vec<(u32, u32)> {
        let pending = std::mem::take(&mut self.pending);
        debug_assert!(
            pending.windows(2).all(|w| w[0] < w[1]),
            "placed in id order"
        );
        // Step 2: a point whose voxel fell is removed.
        let mut placed = Vec::with_capacity(pending.len());
        for &p in &pending {
            let v = self.voxel[p as usize];
            if in_wall(v) {
                placed.push(p);
            } else {
                self.removed[p as usize] = true;
                self.by_voxel.remove(&v);
            }
        }
        // The points the paper visits one by one each see the assigned points before them: the
        // ones of earlier steps and the new ones with a smaller id. So every new point goes into
        // the hash first, and the neighbour queries run in parallel, each reading the points
        // before its own: the same lists as point by point.
        for &p in &placed {
            let key = self.key(self.points[p as usize]);
            self.grid.entry(key).or_default().push(p);
        }
        // The queries also find each point's nearest, which needs nothing the joins change.
        let near: Vec<(Option<u32>, Vec<u32>)> = {
            let cs = &*self;
            placed
                .par_iter()
                .with_min_len(64)
                .map(|&p| {
                    let pos = cs.points[p as usize];
                    let near = cs.near(pos, r, p);
                    (cs.nearest(pos, &near), near)
                })
                .collect()
        };
        for (&p, (nearest, near)) in placed.iter().zip(&near) {
            self.join(p, *nearest, near);
        }
        // Segments p–q whose crossing springs break (step 3.3), in the order the paper visits
        // them: each point with each point within r before it.
        placed
            .par_iter()
            .zip(&near)
            .flat_map_iter(|(&p, (_, near))| near.iter().map(move |&q| (p, q)))
            .collect()
    }

    /// The nearest of the points `near` to `pos` (the lower id of equally near ones).
    fn nearest(&self, pos: [f32; 3], near: &[u32]) -> Option<u32> {
        near.iter().copied().min_by(|&a, &b| {
            dist2(self.points[a as usize], pos)
                .total_cmp(&dist2(self.points[b as usize], pos))
                .then(a.cmp(&b))
        })
    }

    /// Steps 3.1, 3.2 and 4 for point `p`, given the assigned points within r before it
    /// (`near`) and the nearest of them: it joins that one's crack or starts a crack, every
    /// point within r joins, and cracks sharing points merge.
    fn join(&mut self, p: u32, nearest: Option<u32>, near: &[u32]) {
        let pi = p as usize;
        // Step 3.1: join the nearest crack within r, or start one.
        let cur = match nearest {
            Some(q) => {
                self.link[pi] = q;
                let c = self.crack[q as usize];
                self.find(c)
            }
            None => {
                let id = self.parent.len() as u32;
                self.parent.push(id);
                self.count += 1;
                id
            }
        };
        self.crack[pi] = cur;
        // Steps 3.2 and 4: every point within r joins; cracks sharing points merge.
        for &q in near {
            let c = self.crack[q as usize];
            let rc = self.find(c);
            let rcur = self.find(cur);
            if rc != rcur {
                let (lo, hi) = if rc < rcur { (rc, rcur) } else { (rcur, rc) };
                self.parent[hi as usize] = lo;
                self.count -= 1;
            }
        }
    }

    /// Live crack points (not removed, assigned) with their crack id renumbered 0.. in order
    /// of first appearance, and the crack edges.
    #[allow(clippy::needless_range_loop)]
    pub fn assigned(&self) -> CrackView {
        let mut index = vec![NONE; self.points.len()];
        let mut ids: FastMap<u32, u32> = FastMap::default();
        let mut pts = Vec::new();
        let mut crack = Vec::new();
        for p in 0..self.points.len() {
            if self.removed[p] || self.crack[p] == NONE {
                continue;
            }
            let root = self.crack_of(p);
            let n = ids.len() as u32;
            let id = *ids.entry(root).or_insert(n);
            index[p] = pts.len() as u32;
            pts.push(self.points[p]);
            crack.push(id);
        }
        let mut edges = Vec::new();
        for (p, &q) in self.link.iter().enumerate() {
            if index[p] != NONE && q != NONE && index[q as usize] != NONE {
                edges.push((index[q as usize], index[p]));
            }
        }
        CrackView {
            points: pts,
            crack,
            edges,
        }
    }
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// Margin of [`segments_cross`] at each end of both segments, in their lengths.
const END_MARGIN: f32 = 0.1;
/// The bounds of its division-free pre-filter, a little wider than `END_MARGIN`'s.
const PRE_FILTER: (f32, f32) = (0.09, 0.91);
/// Segments whose `den` is at most this times `a·c` count as parallel.
const PARALLEL: f32 = 1e-4;

/// Whether segment p0–p1 and segment q0–q1 come closer than `dmax` with both closest points
/// inside their segments (10 % margins at the ends). Parallel segments never cross.
pub fn segments_cross(p0: [f32; 3], p1: [f32; 3], q0: [f32; 3], q1: [f32; 3], dmax: f32) -> bool {
    let u = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]];
    let v = [q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]];
    let w = [p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]];
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (a, b, c, d, e) = (dot(u, u), dot(u, v), dot(v, v), dot(u, w), dot(v, w));
    let den = a * c - b * b;
    if a <= 0.0 || c <= 0.0 || den <= PARALLEL * a * c {
        return false;
    }
    // A conservative pre-filter without divisions (margins 9 % / 91 %, so it never rejects
    // what the exact test below accepts): most springs near a crack segment fail here.
    let (ns, nt) = (b * e - c * d, a * e - b * d);
    let (lo, hi) = (PRE_FILTER.0 * den, PRE_FILTER.1 * den);
    if ns < lo || ns > hi || nt < lo || nt > hi {
        return false;
    }
    let s = ns / den;
    let t = nt / den;
    let inside = END_MARGIN..=1.0 - END_MARGIN;
    if !inside.contains(&s) || !inside.contains(&t) {
        return false;
    }
    let cp = [p0[0] + s * u[0], p0[1] + s * u[1], p0[2] + s * u[2]];
    let cq = [q0[0] + t * v[0], q0[1] + t * v[1], q0[2] + t * v[2]];
    dist2(cp, cq) < dmax * dmax
}

/// Appends to `out` the intact springs crossing segment a–b between the crack points of
/// voxels `va` and `vb` (paper step 3.3), each listed from its end whose direction is even.
///
/// A spring crosses the segment when the two come closer than h/2 with both closest points in
/// the middle 80 % of their lengths. The segment is at most r = 1.5·h long, so the two voxels
/// are lattice neighbours and a spring crossing the middle of their segment joins two cells
/// next to both of them: only springs between cells within one cell of both home cells (the
/// intersection of their 3×3×3 neighbourhoods, 12–27 cells) are tested.
fn crossing_springs(
    lattice: &Lattice,
    voxels: &VoxelSet,
    (a, va): ([f32; 3], u32),
    (b, vb): ([f32; 3], u32),
    cands: &mut Candidates,
    out: &mut Vec<Listed>,
) {
    let h = lattice.h as f32;
    let ca = lattice.coords(voxels.cell[va as usize] as usize);
    let cb = lattice.coords(voxels.cell[vb as usize] as usize);
    let n = [lattice.nx, lattice.ny, lattice.nk()];
    let (ca, cb) = ([ca.0, ca.1, ca.2], [cb.0, cb.1, cb.2]);
    let mut lo = [0usize; 3];
    let mut hi = [0usize; 3];
    for i in 0..3 {
        lo[i] = ca[i].max(cb[i]).saturating_sub(1);
        hi[i] = (ca[i].min(cb[i]) + 1).min(n[i] - 1);
        if lo[i] > hi[i] {
            return;
        }
    }
    // The box's voxels, read once: each is an end of several candidate springs. Cells of
    // the box at BOX_STRIDE (3 × 3 × 3, whatever its size).
    let mut id = [EMPTY; 27];
    let mut springs = [0u32; 27];
    let mut pos = [[0.0f32; 3]; 27];
    for kz in lo[2]..=hi[2] {
        for iy in lo[1]..=hi[1] {
            let row = lattice.index(0, iy, kz);
            for ix in lo[0]..=hi[0] {
                let v = lattice.occupancy[row + ix];
                if v != EMPTY {
                    let b = box_index([ix - lo[0], iy - lo[1], kz - lo[2]]);
                    id[b] = v;
                    springs[b] = voxels.springs[v as usize];
                    pos[b] = voxels.pos[v as usize];
                }
            }
        }
    }
    let mut n_cands = 0;
    for kz in lo[2]..=hi[2] {
        for iy in lo[1]..=hi[1] {
            // The directions whose partner would leave the box from this row's cells.
            let row_out = leaving(1, iy, &lo, &hi) | leaving(2, kz, &lo, &hi);
            for ix in lo[0]..=hi[0] {
                // The springs of the voxel there (none where the cell is empty; each spring
                // once: even directions) whose partner's cell is in the box too, in direction
                // order, intact at both ends (as [`crate::springs::partner`]; an empty cell's
                // springs are none).
                let b = box_index([ix - lo[0], iy - lo[1], kz - lo[2]]);
                let out_of_box = row_out | leaving(0, ix, &lo, &hi);
                for k in ones(springs[b] & EVEN_DIRECTIONS & !out_of_box) {
                    let c = (b as isize + BOX_STRIDE[k]) as usize;
                    // Written whether or not the spring counts, and kept if it does: the
                    // test is too unpredictable to branch on.
                    let (p, q) = (pos[b], pos[c]);
                    for i in 0..3 {
                        cands.q0[i][n_cands] = p[i];
                        cands.q1[i][n_cands] = q[i];
                    }
                    cands.id[n_cands] = Listed {
                        v: id[b],
                        w: id[c],
                        k: k as u8,
                    };
                    n_cands += (springs[c] >> (k ^ 1) & 1) as usize;
                }
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    if cands.lanes {
        // SAFETY: `lanes` only where the CPU has AVX (`Candidates::new`).
        unsafe { cross_lanes(a, b, 0.5 * h, cands, n_cands, out) };
        return;
    }
    for i in 0..n_cands {
        let q = |e: &[[f32; MAX_CANDIDATES]; 3]| [e[0][i], e[1][i], e[2][i]];
        if segments_cross(a, b, q(&cands.q0), q(&cands.q1), 0.5 * h) {
            out.push(cands.id[i]);
        }
    }
}

/// The index in a 3 × 3 × 3 box of the cell at `c` from its low corner.
#[inline]
fn box_index(c: [usize; 3]) -> usize {
    c[0] + 3 * (c[1] + 3 * c[2])
}

/// The offset in a 3 × 3 × 3 box ([`box_index`]) of each direction's neighbour.
const BOX_STRIDE: [isize; NEIGHBOURS] = {
    let mut s = [0isize; NEIGHBOURS];
    let mut k = 0;
    while k < NEIGHBOURS {
        let o = OFFSETS[k];
        s[k] = (o[0] + 3 * (o[1] + 3 * o[2])) as isize;
        k += 1;
    }
    s
};

/// Most springs a segment tests: 27 cells × 9 even directions, rounded up to whole vectors.
const MAX_CANDIDATES: usize = 248;

/// The springs a crack segment is tested against ([`crossing_springs`]): their ends'
/// positions by axis and the springs, in the order found. Scratch of one thread,
/// reused from segment to segment (only the first ones found count).
struct Candidates {
    q0: [[f32; MAX_CANDIDATES]; 3],
    q1: [[f32; MAX_CANDIDATES]; 3],
    id: [Listed; MAX_CANDIDATES],
    /// Whether the tests run in AVX vectors ([`cross_lanes`]).
    lanes: bool,
}

impl Candidates {
    fn new() -> Box<Candidates> {
        #[cfg(target_arch = "x86_64")]
        let lanes = is_x86_feature_detected!("avx");
        #[cfg(not(target_arch = "x86_64"))]
        let lanes = false;
        Box::new(Candidates {
            q0: [[0.0; MAX_CANDIDATES]; 3],
            q1: [[0.0; MAX_CANDIDATES]; 3],
            id: [Listed::default(); MAX_CANDIDATES],
            lanes,
        })
    }
}

/// [`segments_cross`] of segment `p0`–`p1` against the first `n` candidates, eight at a time
/// in AVX vectors: the same IEEE operations in the same order on each lane, its branches
/// turned into masks that keep exactly what they keep (a comparison with a NaN fails in
/// both), so the same springs, pushed to `out` in the candidates' order.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn cross_lanes(
    p0: [f32; 3],
    p1: [f32; 3],
    dmax: f32,
    c: &Candidates,
    n: usize,
    out: &mut Vec<Listed>,
) {
    use std::arch::x86_64::*;
    let set = |x: f32| _mm256_set1_ps(x);
    let u = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]].map(set);
    let p0v = p0.map(set);
    let dot = |a: &[__m256; 3], b: &[__m256; 3]| {
        _mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(a[0], b[0]), _mm256_mul_ps(a[1], b[1])),
            _mm256_mul_ps(a[2], b[2]),
        )
    };
    let aa = dot(&u, &u);
    let (zero, tiny) = (set(0.0), set(PARALLEL));
    let (m, m1) = (set(END_MARGIN), set(1.0 - END_MARGIN));
    let (c09, c91, dmax2) = (set(PRE_FILTER.0), set(PRE_FILTER.1), set(dmax * dmax));
    for i in (0..n).step_by(8) {
        // Lanes past `n` hold what earlier segments left: tested, never kept.
        let live = if n - i >= 8 {
            0xff
        } else {
            (1u32 << (n - i)) - 1
        };
        let ld = |x: &[f32; MAX_CANDIDATES]| _mm256_loadu_ps(x.as_ptr().add(i));
        let q0 = [ld(&c.q0[0]), ld(&c.q0[1]), ld(&c.q0[2])];
        let q1 = [ld(&c.q1[0]), ld(&c.q1[1]), ld(&c.q1[2])];
        let v = [0, 1, 2].map(|k| _mm256_sub_ps(q1[k], q0[k]));
        let w = [0, 1, 2].map(|k| _mm256_sub_ps(p0v[k], q0[k]));
        let (b, cc, d, e) = (dot(&u, &v), dot(&v, &v), dot(&u, &w), dot(&v, &w));
        let den = _mm256_sub_ps(_mm256_mul_ps(aa, cc), _mm256_mul_ps(b, b));
        // `a <= 0 || c <= 0 || den <= PARALLEL·a·c` rejects.
        let mut ok = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_NLE_UQ>(aa, zero),
            _mm256_cmp_ps::<_CMP_NLE_UQ>(cc, zero),
        );
        let lim = _mm256_mul_ps(_mm256_mul_ps(tiny, aa), cc);
        ok = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_NLE_UQ>(den, lim));
        // The pre-filter: `ns < lo || ns > hi || nt < lo || nt > hi` rejects.
        let ns = _mm256_sub_ps(_mm256_mul_ps(b, e), _mm256_mul_ps(cc, d));
        let nt = _mm256_sub_ps(_mm256_mul_ps(aa, e), _mm256_mul_ps(b, d));
        let (lo, hi) = (_mm256_mul_ps(c09, den), _mm256_mul_ps(c91, den));
        for x in [ns, nt] {
            ok = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_NLT_UQ>(x, lo));
            ok = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_NGT_UQ>(x, hi));
        }
        if _mm256_movemask_ps(ok) as u32 & live == 0 {
            continue;
        }
        let s = _mm256_div_ps(ns, den);
        let t = _mm256_div_ps(nt, den);
        // `M <= s <= 1 − M`, the same for t.
        for x in [s, t] {
            ok = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_LE_OQ>(m, x));
            ok = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_LE_OQ>(x, m1));
        }
        let cp = [0, 1, 2].map(|k| _mm256_add_ps(p0v[k], _mm256_mul_ps(s, u[k])));
        let cq = [0, 1, 2].map(|k| _mm256_add_ps(q0[k], _mm256_mul_ps(t, v[k])));
        let dd = [0, 1, 2].map(|k| _mm256_sub_ps(cp[k], cq[k]));
        ok = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_LT_OQ>(dot(&dd, &dd), dmax2));
        out.extend(ones(_mm256_movemask_ps(ok) as u32 & live).map(|l| c.id[i + l]));
    }
}

/// The even members of the 18 directions: each spring once, from its end whose direction
/// to the other is even.
const EVEN_DIRECTIONS: u32 = {
    let mut m = 0;
    let mut k = 0;
    while k < NEIGHBOURS {
        m |= 1 << k;
        k += 2;
    }
    m
};

/// The directions (bits) whose offset along `axis` is `d` (−1 or 1).
const fn along(axis: usize, d: i32) -> u32 {
    let mut m = 0;
    let mut k = 0;
    while k < NEIGHBOURS {
        if OFFSETS[k][axis] == d {
            m |= 1 << k;
        }
        k += 1;
    }
    m
}

/// [`along`] for each axis, towards −1 and towards +1.
const ALONG: [[u32; 2]; 3] = [
    [along(0, -1), along(0, 1)],
    [along(1, -1), along(1, 1)],
    [along(2, -1), along(2, 1)],
];

/// The directions (bits) that leave the box `lo..=hi` along `axis` from a cell at coordinate
/// `c` in it: towards −1 from its low face, towards +1 from its high face. The offsets are
/// −1, 0 or 1 on each axis, so a neighbour of a cell in the box is in the box unless one of
/// its axes leaves it this way.
#[inline]
fn leaving(axis: usize, c: usize, lo: &[usize; 3], hi: &[usize; 3]) -> u32 {
    let [neg, pos] = ALONG[axis];
    (if c == lo[axis] { neg } else { 0 }) | (if c == hi[axis] { pos } else { 0 })
}

/// Segments whose crossing tests one task runs ([`run`]).
const SEGMENTS_PER_TASK: usize = 256;

/// Runs the cracks stage for one step.
///
/// The clustering (steps 1–4 without the crossing springs) runs point by point as the paper
/// orders it; the crossing tests of all segments then run in parallel on the state the stage
/// started with, and their springs break in segment order, each only if still intact: the
/// same springs, in the same order, as breaking them segment by segment.
pub fn run(state: &mut State, ctx: &StepContext) {
    let State {
        lattice,
        voxels,
        solver,
        cracks: cs,
        events,
        ..
    } = state;
    if cs.pending.is_empty() {
        return;
    }
    let r = (ctx.scene.mechanics.crack_radius_h * lattice.h) as f32;
    if cs.cell == 0.0 {
        cs.cell = CELL_RADII * r;
    }
    let segments = cs.cluster(|v| voxels.in_wall(v as usize), r);
    // Step 3.3: springs crossing each segment p–q break. In chunks of segments, so the
    // results are a few hundred lists in segment order, not one per segment.
    let found: Vec<Vec<Listed>> = {
        let (cs, vx) = (&*cs, &*voxels);
        segments
            .par_chunks(SEGMENTS_PER_TASK)
            .map_init(Candidates::new, |cands, chunk| {
                let mut out = Vec::new();
                for &(p, q) in chunk {
                    crossing_springs(
                        lattice,
                        vx,
                        (cs.points[p as usize], cs.voxel[p as usize]),
                        (cs.points[q as usize], cs.voxel[q as usize]),
                        cands,
                        &mut out,
                    );
                }
                out
            })
            .collect()
    };
    let ends = break_springs(voxels, &found, events, solver);
    cs.crossing_broken += ends.len() as u64 / 2;
}

/// Writes the cracks as polylines in ASCII PLY: one vertex per assigned crack point (patch
/// axes, m, with its crack id as property `crack`) and the edges joining each point to the
/// point it joined (one tree of edges per crack).
pub fn write_cracks_ply(path: &std::path::Path, cracks: &CrackSet) -> Result<(), OutputError> {
    let CrackView {
        points: pts,
        crack: ids,
        edges,
    } = cracks.assigned();
    let err = |e| OutputError::Io {
        path: path.display().to_string(),
        source: e,
    };
    let file = std::fs::File::create(path).map_err(err)?;
    let mut w = std::io::BufWriter::new(file);
    let mut body = String::new();
    body.push_str("ply\nformat ascii 1.0\n");
    body.push_str("comment deepweather cracks: patch axes (x across, y up, z into the wall), m\n");
    body.push_str(&format!("element vertex {}\n", pts.len()));
    body.push_str("property float x\nproperty float y\nproperty float z\nproperty int crack\n");
    body.push_str(&format!("element edge {}\n", edges.len()));
    body.push_str("property int vertex1\nproperty int vertex2\nend_header\n");
    w.write_all(body.as_bytes()).map_err(err)?;
    for (p, c) in pts.iter().zip(&ids) {
        writeln!(w, "{} {} {} {}", p[0], p[1], p[2], c).map_err(err)?;
    }
    for (a, b) in &edges {
        writeln!(w, "{a} {b}").map_err(err)?;
    }
    w.flush().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points added for a list of voxels together are those added one by one in its order:
    /// a voxel listed twice, or one that already has a point, places none.
    #[test]
    fn points_added_together_are_those_added_one_by_one() {
        let pos: Vec<[f32; 3]> = (0..50).map(|v| [v as f32, 0.5 * v as f32, 0.0]).collect();
        let (mut together, mut one_by_one) = (CrackSet::default(), CrackSet::default());
        for cs in [&mut together, &mut one_by_one] {
            cs.add_point(7, pos[7]);
            cs.add_point(40, pos[40]);
        }
        let voxels = [3, 7, 3, 49, 0, 40, 12, 0, 49, 5];
        together.add_points(&voxels, &pos);
        for &v in &voxels {
            one_by_one.add_point(v, pos[v as usize]);
        }
        assert_eq!(together.points.len(), 7);
        assert_same(&together, &one_by_one, "added together");
    }

    /// Every part of two crack sets is the same.
    fn assert_same(got: &CrackSet, want: &CrackSet, what: &str) {
        assert_eq!(got.points, want.points, "{what}: points");
        assert_eq!(got.voxel, want.voxel, "{what}: voxels");
        assert_eq!(got.crack, want.crack, "{what}: cracks");
        assert_eq!(got.link, want.link, "{what}: links");
        assert_eq!(got.removed, want.removed, "{what}: removed");
        assert_eq!(got.parent, want.parent, "{what}: parents");
        assert_eq!(got.pending, want.pending, "{what}: pending");
        assert_eq!(got.by_voxel, want.by_voxel, "{what}: by voxel");
        assert_eq!(got.grid, want.grid, "{what}: grid");
        assert_eq!(got.count, want.count, "{what}: count");
    }

    /// Steps 1–4 exactly as the paper orders them, point by point, each query against the
    /// points placed so far: the reference for [`CrackSet::cluster`].
    fn one_by_one(cs: &mut CrackSet, in_wall: impl Fn(u32) -> bool, r: f32) -> Vec<(u32, u32)> {
        let mut segments = Vec::new();
        for p in std::mem::take(&mut cs.pending) {
            let pi = p as usize;
            if !in_wall(cs.voxel[pi]) {
                cs.removed[pi] = true;
                cs.by_voxel.remove(&cs.voxel[pi]);
                continue;
            }
            let pos = cs.points[pi];
            let near = cs.near(pos, r, u32::MAX);
            cs.join(p, cs.nearest(pos, &near), &near);
            segments.extend(near.iter().map(|&q| (p, q)));
            let key = cs.key(pos);
            cs.grid.entry(key).or_default().push(p);
        }
        segments
    }

    #[test]
    fn the_neighbour_query_finds_every_point_within_r_whatever_the_cell_edge() {
        // Points on a lattice of spacing r/2 (many exactly r apart, on cell faces) and
        // scattered ones, in hashes of cells of edge r (older checkpoints), 2r and 0.7r.
        let r = 0.003f32;
        let mut rng = crate::rng::Rng::new(11, crate::rng::Stream::Generator, 0, 0);
        let mut draw = || rng.uniform() as f32;
        let mut pts = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..4 {
                    pts.push([i as f32 * r / 2.0, j as f32 * r / 2.0, k as f32 * r / 2.0]);
                }
            }
        }
        for _ in 0..300 {
            pts.push([0.012 * draw() - 0.004, 0.012 * draw(), 0.006 * draw()]);
        }
        for cell in [r, 2.0 * r, 0.7 * r] {
            let mut cs = CrackSet {
                cell,
                ..CrackSet::default()
            };
            for (id, &p) in pts.iter().enumerate() {
                cs.points.push(p);
                cs.grid.entry(cs.key(p)).or_default().push(id as u32);
            }
            for (id, &p) in pts.iter().enumerate() {
                let before = if id % 2 == 0 { u32::MAX } else { id as u32 };
                let want: Vec<u32> = (0..pts.len() as u32)
                    .filter(|&q| q < before && dist2(pts[q as usize], p) <= r * r)
                    .collect();
                assert_eq!(cs.near(p, r, before), want, "point {id}, cells of {cell} m");
            }
        }
    }

    #[test]
    fn clustering_with_parallel_queries_is_the_point_by_point_one() {
        // Dense points (many neighbours within r, chains that merge), over several steps that
        // overlap the last one's points, some of whose voxels fell; the parallel queries run
        // on two threads.
        let r = 0.015f32;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let fallen = |v: u32| v % 11 == 3;
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        let mut draw = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut cs = CrackSet {
            cell: r,
            ..CrackSet::default()
        };
        let mut want = cs.clone();
        for step in 0..4 {
            for i in 0..400 {
                let pos = [
                    0.15 * step as f32 + 0.2 * draw(),
                    0.2 * draw(),
                    0.02 * draw(),
                ];
                // Voxel ids repeat now and then: a voxel places one point only.
                let v = (step * 400 + i) as u32 / 2 * 2 + (i as u32).is_multiple_of(3) as u32;
                cs.add_point(v, pos);
                want.add_point(v, pos);
            }
            let got_segments = pool.install(|| cs.cluster(|v| !fallen(v), r));
            let want_segments = one_by_one(&mut want, |v| !fallen(v), r);
            assert!(
                want_segments.len() > 200,
                "{} segments",
                want_segments.len()
            );
            assert_eq!(got_segments, want_segments, "step {step}");
            assert_same(&cs, &want, &format!("step {step}"));
        }
        assert!(cs.removed.iter().any(|&x| x), "some points removed");
        assert!(cs.count > 10, "{} cracks", cs.count);
    }

    /// The vector test keeps exactly the springs the scalar one keeps, in the same order:
    /// segments and springs near one another at random, with zero-length, parallel and
    /// NaN ones among them, and candidate counts that leave part of a vector empty.
    #[test]
    fn lanes_keep_the_springs_of_the_scalar_test() {
        #[cfg(target_arch = "x86_64")]
        {
            if !is_x86_feature_detected!("avx") {
                return;
            }
            let mut rng = crate::rng::Rng::new(3, crate::rng::Stream::Walk, 0, 0);
            let mut draw = || rng.uniform() as f32 * 2.0 - 1.0;
            let mut c = Candidates::new();
            let (h, mut kept) = (1.0f32, 0);
            for round in 0..400 {
                let p0 = [draw(), draw(), draw()];
                let p1 = match round % 7 {
                    0 => p0,
                    _ => [p0[0] + draw(), p0[1] + draw(), p0[2] + draw()],
                };
                let n = 1 + round % MAX_CANDIDATES;
                for i in 0..n {
                    let q0 = [draw(), draw(), draw()];
                    let mut q1 = [q0[0] + draw(), q0[1] + draw(), q0[2] + draw()];
                    match i % 11 {
                        // Parallel to the segment.
                        0 => q1 = [0, 1, 2].map(|k| q0[k] + 0.5 * (p1[k] - p0[k])),
                        1 => q1 = q0,
                        2 => q1[1] = f32::NAN,
                        _ => {}
                    }
                    for k in 0..3 {
                        c.q0[k][i] = q0[k];
                        c.q1[k][i] = q1[k];
                    }
                    c.id[i] = Listed {
                        v: i as u32,
                        w: i as u32 + 1,
                        k: (round % 9 * 2) as u8,
                    };
                }
                let want: Vec<Listed> = (0..n)
                    .filter(|&i| {
                        let q = |e: &[[f32; MAX_CANDIDATES]; 3]| [e[0][i], e[1][i], e[2][i]];
                        segments_cross(p0, p1, q(&c.q0), q(&c.q1), 0.5 * h)
                    })
                    .map(|i| c.id[i])
                    .collect();
                let mut got = Vec::new();
                // SAFETY: the CPU has AVX (checked above).
                unsafe { cross_lanes(p0, p1, 0.5 * h, &c, n, &mut got) };
                assert_eq!(got, want, "round {round}");
                kept += want.len();
            }
            assert!(kept > 500, "{kept} crossings kept");
        }
    }
}
