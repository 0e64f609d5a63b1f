//! Marching cubes (Lorensen & Cline, "Marching cubes: a high resolution 3D surface
//! construction algorithm", SIGGRAPH 1987) over a scalar grid, in parallel and deterministic:
//! the iso-surface `f = level` as welded vertices and triangles.
//!
//! The 256-case table (which cube edges each case cuts and the triangles between them) is
//! built once from the cube's faces instead of typed in: on every face the cut edges are
//! joined by segments that cut off the face's inside corners (corners with f > level), so an
//! ambiguous face (two diagonal inside corners) separates them, whichever of the two cubes
//! sharing it looks. The segments of the six faces close into loops, each triangulated as a
//! fan. Both cubes sharing a face therefore cut it the same way and the surface is closed
//! (watertight) and consistently oriented, its normals pointing from f > level to f < level.
//!
//! Vertices lie on the grid edges where f crosses `level` (linear interpolation), one per
//! cut edge, shared by every triangle using that edge (welded by construction). Coordinates
//! are grid indices along the array axes (i, j, k), k fastest in memory — the convention of
//! `skimage.measure.marching_cubes`, so results compare directly.

use std::sync::OnceLock;

use rayon::prelude::*;

/// Corner offsets (i, j, k) of the unit cube, Lorensen & Cline numbering.
pub const CORNERS: [[usize; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [1, 1, 0],
    [0, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [1, 1, 1],
    [0, 1, 1],
];

/// The 12 cube edges as corner pairs.
pub const EDGES: [(usize, usize); 12] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// The case table: for each of the 256 corner sign patterns (bit c set = corner c inside),
/// the triangles as triples of cube edges.
pub struct CaseTable {
    pub triangles: Vec<Vec<[u8; 3]>>,
}

fn edge_of(a: usize, b: usize) -> usize {
    EDGES
        .iter()
        .position(|&(x, y)| (x, y) == (a, b) || (x, y) == (b, a))
        .expect("cube edge")
}

/// Whether cube edges `a` and `b` lie on a common face.
fn share_face(a: u8, b: u8) -> bool {
    let (ea, eb) = (EDGES[a as usize], EDGES[b as usize]);
    (0..3).any(|axis| {
        (0..2).any(|side| {
            [ea.0, ea.1, eb.0, eb.1]
                .iter()
                .all(|&c| CORNERS[c][axis] == side)
        })
    })
}

/// Triangulates the loop `lp` (cut edges in order) keeping its orientation, with no diagonal
/// lying in a cube face: such a diagonal (between two cuts of an ambiguous face) could
/// coincide with the neighbouring cube's and leave the surface non-manifold.
fn triangulate(lp: &[u8], out: &mut Vec<[u8; 3]>) {
    let n = lp.len();
    if n == 3 {
        out.push([lp[0], lp[1], lp[2]]);
        return;
    }
    for i in 0..n {
        for j in i + 2..n {
            if (i == 0 && j == n - 1) || share_face(lp[i], lp[j]) {
                continue;
            }
            triangulate(&lp[i..=j], out);
            let rest: Vec<u8> = lp[j..].iter().chain(&lp[..=i]).copied().collect();
            triangulate(&rest, out);
            return;
        }
    }
    // No such diagonal (not reached for the 256 cases, see the tests): a fan.
    for t in 1..n - 1 {
        out.push([lp[0], lp[t], lp[t + 1]]);
    }
}

fn build_table() -> CaseTable {
    // The six faces, corners in counter-clockwise order seen from outside the cube.
    let mut faces: Vec<[usize; 4]> = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in 0..2 {
            let at = |du: usize, dv: usize| {
                (0..8)
                    .find(|&c| {
                        CORNERS[c][axis] == side && CORNERS[c][u] == du && CORNERS[c][v] == dv
                    })
                    .expect("corner")
            };
            let mut f = [at(0, 0), at(1, 0), at(1, 1), at(0, 1)];
            // Orientation: (b − a) × (c − b) must point along the outward normal.
            let p = |c: usize| CORNERS[c].map(|x| x as i32);
            let (a, b, c) = (p(f[0]), p(f[1]), p(f[2]));
            let d1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let d2 = [c[0] - b[0], c[1] - b[1], c[2] - b[2]];
            let cross = [
                d1[1] * d2[2] - d1[2] * d2[1],
                d1[2] * d2[0] - d1[0] * d2[2],
                d1[0] * d2[1] - d1[1] * d2[0],
            ];
            let outward = if side == 1 { 1 } else { -1 };
            if cross[axis] * outward < 0 {
                f.reverse();
            }
            faces.push(f);
        }
    }
    let mut triangles = Vec::with_capacity(256);
    for case in 0..256usize {
        let inside = |c: usize| case >> c & 1 == 1;
        // succ[e]: the next cut edge along the surface loop.
        let mut succ = [usize::MAX; 12];
        for f in &faces {
            // Cut edges in traversal order, with whether the walk enters the inside there.
            let mut cuts: Vec<(usize, bool)> = Vec::new();
            for j in 0..4 {
                let (a, b) = (f[j], f[(j + 1) % 4]);
                if inside(a) != inside(b) {
                    cuts.push((edge_of(a, b), inside(b)));
                }
            }
            // A segment from each exit to the entry before it cuts off that inside arc.
            for p in 0..cuts.len() {
                let (e, enters) = cuts[p];
                if !enters {
                    let (prev, _) = cuts[(p + cuts.len() - 1) % cuts.len()];
                    succ[e] = prev;
                }
            }
        }
        let mut seen = [false; 12];
        let mut tris: Vec<[u8; 3]> = Vec::new();
        for start in 0..12 {
            if succ[start] == usize::MAX || seen[start] {
                continue;
            }
            let mut lp = Vec::new();
            let mut e = start;
            while !seen[e] {
                seen[e] = true;
                lp.push(e as u8);
                e = succ[e];
            }
            triangulate(&lp, &mut tris);
        }
        triangles.push(tris);
    }
    // Orient: with corner 0 alone inside, the normal must point away from it (+i +j +k).
    let mid = |e: u8| {
        let (a, b) = EDGES[e as usize];
        [0, 1, 2].map(|k| 0.5 * (CORNERS[a][k] + CORNERS[b][k]) as f64)
    };
    let t = triangles[1][0];
    let (a, b, c) = (mid(t[0]), mid(t[1]), mid(t[2]));
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let n = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    if n[0] + n[1] + n[2] < 0.0 {
        for tris in &mut triangles {
            for t in tris.iter_mut() {
                t.swap(1, 2);
            }
        }
    }
    CaseTable { triangles }
}

/// The case table, built on first use.
pub fn case_table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(build_table)
}

/// An iso-surface: vertices (grid index coordinates) and triangles (vertex indices).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IsoSurface {
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// The iso-surface `f = level` of `f` (dims `[n0, n1, n2]`, index k + n2·(j + n1·i)).
/// Corners with f > level are inside; normals point outwards (towards f < level).
pub fn marching_cubes(f: &[f32], dims: [usize; 3], level: f32) -> IsoSurface {
    let [n0, n1, n2] = dims;
    assert_eq!(f.len(), n0 * n1 * n2, "grid size does not match its dims");
    if n0 < 2 || n1 < 2 || n2 < 2 {
        return IsoSurface::default();
    }
    let plane = n1 * n2;
    let stride = [plane, n2, 1];
    // 0. Which grid points are inside, plane by plane in parallel.
    let mut ins = vec![0u8; f.len()];
    ins.par_chunks_mut(plane)
        .zip(f.par_chunks(plane))
        .for_each(|(o, x)| {
            o.iter_mut()
                .zip(x)
                .for_each(|(o, &x)| *o = (x > level) as u8)
        });
    // 1. One vertex per cut grid edge, plane by plane (i) in parallel: the local index of the
    //    vertex on the edge from each grid point along each axis, and the vertices. Entries
    //    of uncut edges are never read (the zeroed allocation costs no pass).
    let mut edge_id = vec![[0u32; 3]; f.len()];
    let planes: Vec<Vec<[f32; 3]>> = edge_id
        .par_chunks_mut(plane)
        .enumerate()
        .map(|(i, ids)| {
            let mut verts = Vec::new();
            for j in 0..n1 {
                let row = n2 * (j + n1 * i);
                for k in 0..n2 {
                    let p = row + k;
                    let lim = [i + 1 < n0, j + 1 < n1, k + 1 < n2];
                    for a in 0..3 {
                        if lim[a] && ins[p] != ins[p + stride[a]] {
                            let (v0, v1) = (f[p], f[p + stride[a]]);
                            let t = (level - v0) / (v1 - v0);
                            let mut x = [i as f32, j as f32, k as f32];
                            x[a] += t;
                            ids[p - i * plane][a] = verts.len() as u32;
                            verts.push(x);
                        }
                    }
                }
            }
            verts
        })
        .collect();
    let mut offset = Vec::with_capacity(n0 + 1);
    let mut total = 0u32;
    for v in &planes {
        offset.push(total);
        total += v.len() as u32;
    }
    let vertices: Vec<[f32; 3]> = planes.into_iter().flatten().collect();
    // 2. Triangles, cube plane by cube plane in parallel, concatenated in order.
    let table = case_table();
    let edge_base: [([usize; 3], usize); 12] = EDGES.map(|(a, b)| {
        let (ca, cb) = (CORNERS[a], CORNERS[b]);
        let axis = (0..3).find(|&k| ca[k] != cb[k]).expect("axis");
        let base = [0, 1, 2].map(|k| ca[k].min(cb[k]));
        (base, axis)
    });
    let corner_off: [usize; 8] = CORNERS.map(|o| o[2] + n2 * (o[1] + n1 * o[0]));
    let tris: Vec<Vec<[u32; 3]>> = (0..n0 - 1)
        .into_par_iter()
        .map(|i| {
            let mut out = Vec::new();
            for j in 0..n1 - 1 {
                let row = n2 * (j + n1 * i);
                for k in 0..n2 - 1 {
                    let p = row + k;
                    let mut case = 0usize;
                    for (c, &o) in corner_off.iter().enumerate() {
                        case |= (ins[p + o] as usize) << c;
                    }
                    if case == 0 || case == 255 {
                        continue;
                    }
                    let vid = |e: u8| {
                        let (b, axis) = edge_base[e as usize];
                        let bi = i + b[0];
                        let q = (k + b[2]) + n2 * ((j + b[1]) + n1 * bi);
                        offset[bi] + edge_id[q][axis]
                    };
                    for t in &table.triangles[case] {
                        out.push([vid(t[0]), vid(t[1]), vid(t[2])]);
                    }
                }
            }
            out
        })
        .collect();
    IsoSurface {
        vertices,
        triangles: tris.into_iter().flatten().collect(),
    }
}

impl IsoSurface {
    /// Surface area, in grid units².
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].map(|x| x as f64));
                let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                let n = [
                    u[1] * v[2] - u[2] * v[1],
                    u[2] * v[0] - u[0] * v[2],
                    u[0] * v[1] - u[1] * v[0],
                ];
                0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
            })
            .sum()
    }

    /// Enclosed volume by the divergence theorem, grid units³ (positive for outward normals).
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].map(|x| x as f64));
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Every directed edge appears once and its reverse once: a closed, consistently
    /// oriented surface.
    fn assert_closed(s: &IsoSurface) {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &s.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *directed.entry((a, b)).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &directed {
            assert_eq!(n, 1, "directed edge {a}→{b} used {n} times");
            assert_eq!(directed.get(&(b, a)), Some(&1), "edge {a}–{b} is open");
        }
    }

    fn sphere(n: usize, r: f64) -> Vec<f32> {
        let c = (n as f64 - 1.0) / 2.0;
        let mut f = vec![0.0f32; n * n * n];
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let d =
                        ((i as f64 - c).powi(2) + (j as f64 - c).powi(2) + (k as f64 - c).powi(2))
                            .sqrt();
                    f[k + n * (j + n * i)] = (r - d) as f32;
                }
            }
        }
        f
    }

    /// A sphere of radius 15 cells: closed, area and volume within 1 % of 4πr², 4/3·πr³
    /// (the chordal error of linear interpolation is O(1/r²)).
    #[test]
    fn sphere_is_closed_with_the_right_area_and_volume() {
        let r = 15.0;
        let s = marching_cubes(&sphere(40, r), [40, 40, 40], 0.0);
        assert_closed(&s);
        let pi = std::f64::consts::PI;
        let (area, vol) = (s.area(), s.volume());
        assert!(
            (area / (4.0 * pi * r * r) - 1.0).abs() < 0.01,
            "area {area}"
        );
        assert!(
            (vol / (4.0 / 3.0 * pi * r * r * r) - 1.0).abs() < 0.01,
            "volume {vol}"
        );
        // One vertex per cut edge: the Euler characteristic of a sphere.
        let e = s.triangles.len() * 3 / 2;
        assert_eq!(
            s.vertices.len() as i64 - e as i64 + s.triangles.len() as i64,
            2
        );
    }

    /// Random fields (every case, ambiguous faces included) inside an empty border give closed
    /// surfaces, identical for 1 and 3 threads.
    #[test]
    fn random_fields_give_closed_surfaces_on_any_thread_count() {
        let mut rng = crate::rng::Rng::new(3, crate::rng::Stream::Generator, 0, 0);
        let d = [12, 9, 14];
        let mut f = vec![0.0f32; d[0] * d[1] * d[2]];
        for i in 1..d[0] - 1 {
            for j in 1..d[1] - 1 {
                for k in 1..d[2] - 1 {
                    f[k + d[2] * (j + d[1] * i)] = rng.uniform() as f32;
                }
            }
        }
        let run = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| marching_cubes(&f, d, 0.5))
        };
        let s = run(1);
        assert!(!s.triangles.is_empty());
        assert_closed(&s);
        assert_eq!(s, run(3));
        assert!(s.volume() > 0.0);
    }

    /// The table: no case but 0 and 255 is empty, no case uses more than 12 triangles, and
    /// no interior diagonal of a case lies in a cube face.
    #[test]
    fn every_case_but_the_trivial_two_has_triangles() {
        let t = case_table();
        for (c, tris) in t.triangles.iter().enumerate() {
            assert_eq!(tris.is_empty(), c == 0 || c == 255, "case {c}");
            assert!(tris.len() <= 12);
            let mut uses: HashMap<(u8, u8), u32> = HashMap::new();
            for t in tris {
                for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                    *uses.entry((a.min(b), a.max(b))).or_default() += 1;
                }
            }
            for (&(a, b), &n) in &uses {
                assert!(
                    n == 1 || !share_face(a, b),
                    "case {c}: diagonal {a}–{b} in a face"
                );
            }
        }
    }
}
