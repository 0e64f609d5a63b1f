//! Taubin smoothing of triangle meshes (G. Taubin, "A signal processing approach to fair
//! surface design", SIGGRAPH 1995), for the smoothed snapshot meshes (`meshes.py`): steps
//! towards the mean of each vertex's neighbours (λ) alternate with steps away from it (−μ),
//! which rounds the voxels' staircase without the shrinking of plain Laplacian smoothing.
//!
//! The operator is trimesh's `smoothing.filter_taubin` with its default umbrella Laplacian
//! (`laplacian_calculation(equal_weight=True)`): the mean, over the faces around vertex `a`,
//! of the vertex that follows `a` in the face; on a closed, consistently oriented mesh those
//! are `a`'s neighbours, each once. Each mean is summed in the order of the neighbours'
//! indices, as trimesh's sparse product does, so on such meshes the results are trimesh's bit
//! for bit (the tests compare them). Two differences, off such meshes: a vertex in no face
//! stays where it is (trimesh's pulls it towards the origin), and a neighbour that follows
//! `a` in two faces (an edge shared by four faces) counts twice, so that the weights still sum
//! to one (trimesh's count it once in the sum and twice in the divisor). Each step updates
//! every vertex from the last step's positions, in parallel, so the result does not depend on
//! the thread count. The neighbour table takes 4 bytes per face corner, against the ~100
//! bytes per face of trimesh's edge list and sparse matrix.

use rayon::prelude::*;

/// Vertices a parallel task smooths or sums at a time.
const CHUNK: usize = 4096;

/// A value per face corner, grouped by the corner's vertex: `values[start[a]..start[a + 1]]`
/// are those of vertex `a`'s corners, in face order.
struct Corners {
    start: Vec<u32>,
    values: Vec<u32>,
}

impl Corners {
    /// `value(face index, corner 0..3)` for every corner of `faces`.
    fn of(vertices: usize, faces: &[[u32; 3]], value: impl Fn(usize, usize) -> u32) -> Corners {
        let mut start = vec![0u32; vertices + 1];
        for f in faces {
            for &a in f {
                start[a as usize + 1] += 1;
            }
        }
        for a in 0..vertices {
            start[a + 1] += start[a];
        }
        let mut fill = start.clone();
        let mut values = vec![0u32; 3 * faces.len()];
        for (fi, f) in faces.iter().enumerate() {
            for (j, &a) in f.iter().enumerate() {
                values[fill[a as usize] as usize] = value(fi, j);
                fill[a as usize] += 1;
            }
        }
        Corners { start, values }
    }

    fn of_vertex(&self, a: usize) -> &[u32] {
        &self.values[self.start[a] as usize..self.start[a + 1] as usize]
    }
}

/// For each vertex, the vertices following it in its faces, in increasing order (the rows of
/// the umbrella Laplacian, compressed and sorted as trimesh's sparse matrix has them).
fn neighbours(vertices: usize, faces: &[[u32; 3]]) -> Corners {
    let mut nb = Corners::of(vertices, faces, |fi, j| faces[fi][(j + 1) % 3]);
    let Corners { start, values } = &mut nb;
    let mut rest = values.as_mut_slice();
    for a in 0..vertices {
        let (row, tail) = rest.split_at_mut((start[a + 1] - start[a]) as usize);
        row.sort_unstable();
        rest = tail;
    }
    nb
}

/// Checks that every face names three vertices of `vertices`.
fn check_faces(vertices: usize, faces: &[[u32; 3]]) -> Result<(), String> {
    if 3 * faces.len() > u32::MAX as usize {
        return Err(format!(
            "{} faces: at most {} (their corners are counted in 32 bits)",
            faces.len(),
            u32::MAX / 3
        ));
    }
    match faces.iter().flatten().find(|&&i| i as usize >= vertices) {
        Some(i) => Err(format!(
            "a face names vertex {i}, the mesh has {vertices} vertices (0..{vertices})"
        )),
        None => Ok(()),
    }
}

/// Smooths `vertices` in place: `iterations` steps, the even ones `x += λ (L x − x)`, the odd
/// ones `x −= μ (L x − x)`, with `L x` the mean of the vertices following `x` in its faces.
/// A vertex in no face stays where it is. Errors if a face names a vertex that is not there.
pub fn taubin(
    vertices: &mut [[f64; 3]],
    faces: &[[u32; 3]],
    lambda: f64,
    mu: f64,
    iterations: u32,
) -> Result<(), String> {
    check_faces(vertices.len(), faces)?;
    if iterations == 0 || vertices.is_empty() {
        return Ok(());
    }
    let nb = neighbours(vertices.len(), faces);
    let mut from = vertices.to_vec();
    let mut to = vec![[0.0f64; 3]; vertices.len()];
    for it in 0..iterations {
        let (c, towards) = if it % 2 == 0 {
            (lambda, true)
        } else {
            (mu, false)
        };
        to.par_chunks_mut(CHUNK).enumerate().for_each(|(ci, out)| {
            for (i, x) in out.iter_mut().enumerate() {
                let a = ci * CHUNK + i;
                let row = nb.of_vertex(a);
                if row.is_empty() {
                    *x = from[a];
                    continue;
                }
                // 1/deg as trimesh's operator holds it (each row of ones over its sum).
                let w = 1.0 / row.len() as f64;
                let mut sum = [0.0f64; 3];
                for &b in row {
                    let y = from[b as usize];
                    for k in 0..3 {
                        sum[k] += w * y[k];
                    }
                }
                for k in 0..3 {
                    let dot = sum[k] - from[a][k];
                    // As numpy evaluates `v += lamb * dot` and `v -= nu * dot`.
                    x[k] = if towards {
                        from[a][k] + c * dot
                    } else {
                        from[a][k] - c * dot
                    };
                }
            }
        });
        std::mem::swap(&mut from, &mut to);
    }
    vertices.copy_from_slice(&from);
    Ok(())
}

/// The cross product u × v.
fn cross(u: [f64; 3], v: [f64; 3]) -> [f64; 3] {
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

/// Six times the signed volume enclosed by the faces, Σ v₀ · (v₁ × v₂): positive when their
/// normals (counter-clockwise winding) point outwards. Summed in fixed chunks of faces, in
/// order, so the result does not depend on the thread count.
pub fn signed_volume6(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Result<f64, String> {
    check_faces(vertices.len(), faces)?;
    let parts: Vec<f64> = faces
        .par_chunks(CHUNK)
        .map(|fs| {
            fs.iter()
                .map(|f| {
                    let [a, b, c] = f.map(|i| vertices[i as usize]);
                    let n = cross(b, c);
                    a[0] * n[0] + a[1] * n[1] + a[2] * n[2]
                })
                .sum::<f64>()
        })
        .collect();
    Ok(parts.iter().sum())
}

/// Unit normal of each vertex: the sum of its faces' normals weighted by their areas (the
/// faces' cross products), normalised; (0, 0, 1) where that sum vanishes. For the smooth
/// shading of the smoothed meshes (glTF draws a mesh without normals faceted).
pub fn vertex_normals(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Result<Vec<[f32; 3]>, String> {
    check_faces(vertices.len(), faces)?;
    let face_normal = |f: &[u32; 3]| {
        let [a, b, c] = f.map(|i| vertices[i as usize]);
        cross(
            [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
            [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
        )
    };
    let normals: Vec<[f64; 3]> = faces.par_iter().map(face_normal).collect();
    // The faces around each vertex, in face order, so each sum runs in a fixed order.
    let around = Corners::of(vertices.len(), faces, |fi, _| fi as u32);
    Ok((0..vertices.len())
        .into_par_iter()
        .map(|a| {
            let mut n = [0.0f64; 3];
            for &fi in around.of_vertex(a) {
                let m = normals[fi as usize];
                for k in 0..3 {
                    n[k] += m[k];
                }
            }
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 && len.is_finite() {
                [
                    (n[0] / len) as f32,
                    (n[1] / len) as f32,
                    (n[2] / len) as f32,
                ]
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The unit cube as 12 outward triangles.
    fn cube() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let v: Vec<[f64; 3]> = (0..8)
            .map(|i| [(i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64])
            .collect();
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let f = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        (v, f)
    }

    #[test]
    fn the_cube_is_outward_and_its_volume_is_one() {
        let (v, f) = cube();
        assert!((signed_volume6(&v, &f).unwrap() - 6.0).abs() < 1e-12);
        let n = vertex_normals(&v, &f).unwrap();
        // Corner 7 = (1, 1, 1): its normal points along the diagonal, outwards.
        let d = 1.0 / 3f32.sqrt();
        for k in 0..3 {
            assert!((n[7][k] - d).abs() < 1e-6, "{:?}", n[7]);
        }
    }

    /// Smoothing keeps the cube's centroid and symmetry, shrinks it less than plain
    /// Laplacian smoothing (μ = 0), and leaves a vertex in no face where it was.
    #[test]
    fn smoothing_is_symmetric_and_shrinks_less_than_laplacian() {
        let (mut v, f) = cube();
        v.push([5.0, 5.0, 5.0]);
        let mut plain = v.clone();
        taubin(&mut v, &f, 0.5, 0.53, 10).unwrap();
        for _ in 0..5 {
            taubin(&mut plain, &f, 0.5, 0.0, 2).unwrap();
        }
        assert_eq!(v[8], [5.0, 5.0, 5.0]);
        let centre = |p: &[[f64; 3]]| {
            let mut c = [0.0; 3];
            for x in &p[..8] {
                for k in 0..3 {
                    c[k] += x[k] / 8.0;
                }
            }
            c
        };
        for c in centre(&v) {
            assert!((c - 0.5).abs() < 1e-12);
        }
        let size = |p: &[[f64; 3]]| p[7][0] - p[0][0];
        assert!(size(&plain) < size(&v), "{} {}", size(&plain), size(&v));
        assert!(size(&v) < 1.0);
        // Opposite corners stay mirror images.
        for (a, b) in v[0].iter().zip(v[7]) {
            assert!((a + b - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn a_face_naming_a_missing_vertex_is_an_error() {
        let (mut v, mut f) = cube();
        f.push([0, 1, 8]);
        let e = taubin(&mut v, &f, 0.5, 0.53, 1).unwrap_err();
        assert!(e.contains("vertex 8") && e.contains("8 vertices"), "{e}");
        assert!(signed_volume6(&v, &f).is_err());
        assert!(vertex_normals(&v, &f).is_err());
    }
}
