//! Connected-component labelling of a 3-D label grid (multi-label: cells of equal non-zero
//! value that touch are one component), in parallel and deterministic.
//!
//! Run-based union-find (He, Chao & Suzuki, "Fast connected-component labeling", Pattern
//! Recognition 2009, in its 3-D run form): each x-row is cut into runs of equal value; a run
//! is united with the runs of its already-scanned neighbour rows that have the same value and
//! overlap it (for 26- and the in-plane 18-neighbours, overlap extended by one cell). Planes
//! are labelled in parallel in fixed slabs, the slab boundaries merged after, and components
//! numbered 1, 2, … in order of first appearance in the grid's memory order (x fastest, then
//! y, then z), 0 for the background, so the result depends neither on the thread count nor on
//! the slabbing. On a wall, where rows are a few long runs, this does a few operations per
//! run instead of 13 neighbour tests per voxel.

use std::mem::MaybeUninit;

use rayon::prelude::*;

/// A run of equal non-zero value in one x-row: cells [x0, x1).
#[derive(Clone, Copy, Debug)]
struct Run<T> {
    x0: u32,
    x1: u32,
    value: T,
}

/// Which cells touch: faces (6), faces and edges (18), faces, edges and corners (26).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Connectivity {
    Six,
    Eighteen,
    TwentySix,
}

impl Connectivity {
    /// From 6, 18 or 26.
    pub fn from_number(n: u32) -> Option<Connectivity> {
        match n {
            6 => Some(Connectivity::Six),
            18 => Some(Connectivity::Eighteen),
            26 => Some(Connectivity::TwentySix),
            _ => None,
        }
    }
}

/// The labelled grid: component id per cell (0 = background) and the number of components.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Labels {
    pub labels: Vec<u32>,
    pub count: u32,
}

/// Planes per parallel slab.
fn slab_planes(nz: usize) -> usize {
    nz.div_ceil(32).max(1)
}

#[inline]
fn find(parent: &[u32], base: usize, mut x: u32) -> u32 {
    while parent[x as usize - base] != x {
        x = parent[x as usize - base];
    }
    x
}

/// Unites the sets of `a` and `b` (path halving; the smaller root wins).
#[inline]
fn unite(parent: &mut [u32], base: usize, a: u32, b: u32) {
    let (mut a, mut b) = (a, b);
    loop {
        let pa = parent[a as usize - base];
        let pb = parent[b as usize - base];
        if pa == pb {
            return;
        }
        if pa < pb {
            if pb == b {
                parent[b as usize - base] = pa;
                return;
            }
            parent[b as usize - base] = parent[pb as usize - base];
            b = pb;
        } else {
            if pa == a {
                parent[a as usize - base] = pb;
                return;
            }
            parent[a as usize - base] = parent[pa as usize - base];
            a = pa;
        }
    }
}

/// Unites each run of row `cur` (ids from `cur_id`) with the runs of row `prev` (ids from
/// `prev_id`) of the same value that overlap it, the overlap widened by `widen` cells.
#[inline]
#[allow(clippy::too_many_arguments)]
fn unite_rows<T: Copy + PartialEq>(
    parent: &mut [u32],
    base: usize,
    cur: &[Run<T>],
    cur_id: u32,
    prev: &[Run<T>],
    prev_id: u32,
    widen: u32,
) {
    let mut j = 0;
    for (i, a) in cur.iter().enumerate() {
        // Skip the runs of `prev` that end before `a` starts.
        while j < prev.len() && prev[j].x1 + widen <= a.x0 {
            j += 1;
        }
        let mut k = j;
        while k < prev.len() && prev[k].x0 < a.x1 + widen {
            if prev[k].value == a.value {
                unite(parent, base, cur_id + i as u32, prev_id + k as u32);
            }
            k += 1;
        }
    }
}

/// The end of the run of `v` in `row` from `x` on (the first index ≥ x whose cell differs, or
/// the row's length): sixteen cells at a time, as a bit mask of the cells that differ, which
/// the compiler turns into vector compares.
#[inline]
fn run_end<T: Copy + PartialEq>(row: &[T], mut x: usize, v: T) -> usize {
    const W: usize = 16;
    while x + W <= row.len() {
        let cells: &[T; W] = row[x..x + W].try_into().expect("W cells");
        let mut differ = 0u32;
        for (i, &c) in cells.iter().enumerate() {
            differ |= ((c != v) as u32) << i;
        }
        if differ != 0 {
            return x + differ.trailing_zeros() as usize;
        }
        x += W;
    }
    while x < row.len() && row[x] == v {
        x += 1;
    }
    x
}

/// Labels the connected components of `grid` (dims `[nx, ny, nz]`, index x + nx·(y + ny·z)):
/// cells of equal value ≠ `T::default()` that touch under `conn` form one component.
pub fn label<T>(grid: &[T], dims: [usize; 3], conn: Connectivity) -> Labels
where
    T: Copy + PartialEq + Default + Send + Sync,
{
    let [nx, ny, nz] = dims;
    assert_eq!(
        grid.len(),
        nx * ny * nz,
        "grid size does not match its dims"
    );
    if grid.is_empty() {
        return Labels {
            labels: Vec::new(),
            count: 0,
        };
    }
    let bg = T::default();
    let plane = nx * ny;
    // 1. Runs of every row, plane by plane in parallel; row r = y + ny·z starts at row_start[r].
    let per_plane: Vec<(Vec<Run<T>>, Vec<u32>)> = (0..nz)
        .into_par_iter()
        .map(|z| {
            let mut runs = Vec::new();
            let mut starts = Vec::with_capacity(ny);
            for y in 0..ny {
                starts.push(runs.len() as u32);
                let row = &grid[(y + ny * z) * nx..(y + ny * z + 1) * nx];
                let mut x = 0;
                while x < nx {
                    let v = row[x];
                    if v == bg {
                        x = run_end(row, x, v);
                        continue;
                    }
                    let x0 = x;
                    x = run_end(row, x, v);
                    runs.push(Run {
                        x0: x0 as u32,
                        x1: x as u32,
                        value: v,
                    });
                }
            }
            (runs, starts)
        })
        .collect();
    let mut row_start = Vec::with_capacity(ny * nz + 1);
    let mut runs: Vec<Run<T>> = Vec::new();
    for (r, s) in &per_plane {
        let off = runs.len() as u32;
        row_start.extend(s.iter().map(|x| x + off));
        runs.extend_from_slice(r);
    }
    row_start.push(runs.len() as u32);
    drop(per_plane);
    let n_runs = runs.len();
    let row = |y: usize, z: usize| -> (usize, usize) {
        let r = y + ny * z;
        (row_start[r] as usize, row_start[r + 1] as usize)
    };
    let (w_face, w_diag) = match conn {
        Connectivity::Six => (0, None),
        Connectivity::Eighteen => (1, Some(0)),
        Connectivity::TwentySix => (1, Some(1)),
    };
    // Unites the runs of row (y, z) with those of its scanned neighbour rows; `lo_z` is the
    // first plane whose runs this parent slice holds.
    let unite_row = |parent: &mut [u32], base: usize, y: usize, z: usize, lo_z: usize| {
        let (a0, a1) = row(y, z);
        if a0 == a1 {
            return;
        }
        let cur = &runs[a0..a1];
        let with = |yy: usize, zz: usize, widen: u32, parent: &mut [u32]| {
            let (b0, b1) = row(yy, zz);
            if b0 < b1 {
                unite_rows(
                    parent,
                    base,
                    cur,
                    a0 as u32,
                    &runs[b0..b1],
                    b0 as u32,
                    widen,
                );
            }
        };
        if y > 0 {
            with(y - 1, z, w_face, parent);
        }
        if z > lo_z {
            with(y, z - 1, w_face, parent);
            if let Some(wd) = w_diag {
                if y > 0 {
                    with(y - 1, z - 1, wd, parent);
                }
                if y + 1 < ny {
                    with(y + 1, z - 1, wd, parent);
                }
            }
        }
    };
    // 2. Union-find inside fixed slabs of planes, in parallel, on disjoint parts of `parent`.
    let mut parent: Vec<u32> = (0..n_runs as u32).collect();
    let sp = slab_planes(nz);
    let slabs: Vec<usize> = (0..nz).step_by(sp).collect();
    {
        let mut parts: Vec<(usize, &mut [u32])> = Vec::with_capacity(slabs.len());
        let mut rest: &mut [u32] = &mut parent;
        let mut at = 0usize;
        for &z0 in &slabs {
            let z1 = (z0 + sp).min(nz);
            let end = row_start[ny * z1] as usize;
            let (head, tail) = rest.split_at_mut(end - at);
            parts.push((z0, head));
            rest = tail;
            at = end;
        }
        parts.into_par_iter().for_each(|(z0, part)| {
            let base = row_start[ny * z0] as usize;
            for z in z0..(z0 + sp).min(nz) {
                for y in 0..ny {
                    unite_row(part, base, y, z, z0);
                }
            }
        });
    }
    // 3. Slab boundaries, in order: the first plane of each slab with the plane before it.
    for &z0 in slabs.iter().skip(1) {
        for y in 0..ny {
            let (a0, a1) = row(y, z0);
            if a0 == a1 {
                continue;
            }
            let cur = &runs[a0..a1];
            let mut with = |yy: usize, widen: u32| {
                let (b0, b1) = row(yy, z0 - 1);
                if b0 < b1 {
                    unite_rows(
                        &mut parent,
                        0,
                        cur,
                        a0 as u32,
                        &runs[b0..b1],
                        b0 as u32,
                        widen,
                    );
                }
            };
            with(y, w_face);
            if let Some(wd) = w_diag {
                if y > 0 {
                    with(y - 1, wd);
                }
                if y + 1 < ny {
                    with(y + 1, wd);
                }
            }
        }
    }
    // 4. Number the components by first appearance (run order is memory order).
    let mut id = vec![0u32; n_runs];
    let mut count = 0u32;
    for r in 0..n_runs {
        let root = find(&parent, 0, r as u32) as usize;
        if id[root] == 0 {
            count += 1;
            id[root] = count;
        }
        id[r] = id[root];
    }
    // 5. Paint the runs and the gaps between them (0), plane by plane in parallel, into
    // memory not zeroed first: every cell is written once.
    let mut labels: Vec<u32> = Vec::with_capacity(grid.len());
    labels.spare_capacity_mut()[..grid.len()]
        .par_chunks_mut(plane)
        .enumerate()
        .for_each(|(z, out)| {
            for (y, line) in out.chunks_mut(nx).enumerate() {
                let (a0, a1) = row(y, z);
                let mut x = 0;
                for r in a0..a1 {
                    let run = runs[r];
                    let (x0, x1) = (run.x0 as usize, run.x1 as usize);
                    line[x..x0].fill(MaybeUninit::new(0));
                    line[x0..x1].fill(MaybeUninit::new(id[r]));
                    x = x1;
                }
                line[x..].fill(MaybeUninit::new(0));
            }
        });
    // SAFETY: the planes cover the grid and every cell of every row was written above (the
    // runs of a row are disjoint and ascending in x).
    unsafe { labels.set_len(grid.len()) };
    Labels { labels, count }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference: flood fill over explicit neighbour offsets, numbered by first appearance.
    fn flood<T: Copy + PartialEq + Default>(g: &[T], d: [usize; 3], conn: Connectivity) -> Labels {
        let [nx, ny, nz] = d;
        let mut offs = Vec::new();
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let nnz = (dx != 0) as u32 + (dy != 0) as u32 + (dz != 0) as u32;
                    let ok = match conn {
                        Connectivity::Six => nnz == 1,
                        Connectivity::Eighteen => (1..=2).contains(&nnz),
                        Connectivity::TwentySix => nnz >= 1,
                    };
                    if ok {
                        offs.push((dx, dy, dz));
                    }
                }
            }
        }
        let mut lab = vec![0u32; g.len()];
        let mut count = 0;
        for s in 0..g.len() {
            if g[s] == T::default() || lab[s] != 0 {
                continue;
            }
            count += 1;
            lab[s] = count;
            let mut stack = vec![s];
            while let Some(c) = stack.pop() {
                let (x, y, z) = (c % nx, (c / nx) % ny, c / (nx * ny));
                for &(dx, dy, dz) in &offs {
                    let (a, b, e) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                    if a < 0 || b < 0 || e < 0 || a >= nx as i64 || b >= ny as i64 || e >= nz as i64
                    {
                        continue;
                    }
                    let n = a as usize + nx * (b as usize + ny * e as usize);
                    if lab[n] == 0 && g[n] == g[c] {
                        lab[n] = count;
                        stack.push(n);
                    }
                }
            }
        }
        Labels { labels: lab, count }
    }

    /// On random multi-label grids, every connectivity gives exactly the flood fill's labels
    /// (same components, same first-appearance numbering), for any slabbing and threads.
    #[test]
    fn matches_flood_fill_on_random_grids() {
        let mut rng = crate::rng::Rng::new(7, crate::rng::Stream::Generator, 0, 0);
        for (trial, d) in [[7, 5, 3], [16, 9, 70], [1, 1, 40], [33, 2, 65]]
            .iter()
            .enumerate()
        {
            let n = d[0] * d[1] * d[2];
            for density in [0.3, 0.6, 0.9] {
                let g: Vec<u8> = (0..n)
                    .map(|_| {
                        if rng.uniform() < density {
                            1 + (rng.uniform() * 2.0) as u8
                        } else {
                            0
                        }
                    })
                    .collect();
                for conn in [
                    Connectivity::Six,
                    Connectivity::Eighteen,
                    Connectivity::TwentySix,
                ] {
                    let want = flood(&g, *d, conn);
                    for threads in [1, 3] {
                        let pool = rayon::ThreadPoolBuilder::new()
                            .num_threads(threads)
                            .build()
                            .unwrap();
                        let got = pool.install(|| label(&g, *d, conn));
                        assert_eq!(got, want, "trial {trial} density {density} {conn:?}");
                    }
                }
            }
        }
    }
}
