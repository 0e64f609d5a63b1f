//! Mesh tools of the smoothed snapshot meshes (`meshes.py`): Taubin smoothing, the signed
//! volume, and a GLB writer with smooth vertex normals (core `smoothing.rs`, `mesh.rs`).

use std::borrow::Cow;

use deepweather_core::mesh::{write_glb, MaterialMesh};
use deepweather_core::smoothing;
use deepweather_core::MaterialId;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Rows of an (N, 3) array, or a ValueError naming `what`: the array's own memory where it is
/// C-contiguous and aligned (what `meshes.py` passes), else a copy.
fn rows<'a, T: numpy::Element + Copy>(
    a: &'a PyReadonlyArray2<'_, T>,
    what: &str,
) -> PyResult<Cow<'a, [[T; 3]]>> {
    if a.shape()[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape (N, 3), not {:?}",
            a.shape()
        )));
    }
    if a.is_c_contiguous() {
        if let Ok(flat) = a.as_slice() {
            if flat.as_ptr().align_offset(std::mem::align_of::<[T; 3]>()) == 0 {
                // SAFETY: [T; 3] has the layout of three consecutive T (and T's alignment,
                // checked above), and a C-contiguous (N, 3) array is N such triples in a row.
                return Ok(Cow::Borrowed(unsafe {
                    std::slice::from_raw_parts(flat.as_ptr().cast::<[T; 3]>(), flat.len() / 3)
                }));
            }
        }
    }
    let view = a.as_array();
    Ok(Cow::Owned(
        view.rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect(),
    ))
}

/// `vertices` (N, 3) float64 after `iterations` Taubin steps over the triangles `faces`
/// (M, 3) uint32: trimesh's `filter_taubin(lamb, nu)` with its umbrella Laplacian, bit for
/// bit on closed meshes, in parallel (core `smoothing::taubin`).
#[pyfunction]
#[pyo3(signature = (vertices, faces, lamb = 0.5, nu = 0.53, iterations = 10))]
pub fn taubin<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, u32>,
    lamb: f64,
    nu: f64,
    iterations: u32,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let mut v = rows(&vertices, "vertices")?.to_vec();
    let f = rows(&faces, "faces")?;
    py.allow_threads(|| smoothing::taubin(&mut v, &f, lamb, nu, iterations))
        .map_err(PyValueError::new_err)?;
    let n = v.len();
    PyArray1::from_vec(py, v.into_iter().flatten().collect()).reshape([n, 3])
}

/// Six times the signed volume of the triangles (positive when they wind counter-clockwise
/// seen from outside).
#[pyfunction]
pub fn signed_volume6(
    py: Python<'_>,
    vertices: PyReadonlyArray2<'_, f64>,
    faces: PyReadonlyArray2<'_, u32>,
) -> PyResult<f64> {
    let v = rows(&vertices, "vertices")?;
    let f = rows(&faces, "faces")?;
    py.allow_threads(|| smoothing::signed_volume6(&v, &f))
        .map_err(PyValueError::new_err)
}

/// Writes triangle meshes `[(material name, vertices (N, 3) float64, faces (M, 3) uint32)]`
/// as one GLB (glTF axes as given): a node, mesh and PBR material per entry with faces, in
/// the material's colours, with area-weighted vertex normals for smooth shading.
#[pyfunction]
#[allow(clippy::type_complexity)]
pub fn write_mesh_glb(
    py: Python<'_>,
    path: std::path::PathBuf,
    meshes: Vec<(String, PyReadonlyArray2<'_, f64>, PyReadonlyArray2<'_, u32>)>,
) -> PyResult<()> {
    let mut parts = Vec::with_capacity(meshes.len());
    for (name, vertices, faces) in &meshes {
        if faces.len() == 0 {
            continue; // glTF has no empty meshes (an accessor needs a count ≥ 1)
        }
        parts.push((
            name.clone(),
            rows(vertices, &format!("{name}: vertices"))?,
            rows(faces, &format!("{name}: faces"))?,
        ));
    }
    let out: Result<Vec<MaterialMesh>, String> = py.allow_threads(|| {
        parts
            .iter()
            .map(|(name, v, f)| {
                let normals =
                    smoothing::vertex_normals(v, f).map_err(|e| format!("{name}: {e}"))?;
                Ok(MaterialMesh {
                    material: MaterialId::from_name(name),
                    name: name.clone(),
                    positions: v.iter().map(|p| p.map(|x| x as f32)).collect(),
                    normals,
                    indices: f.iter().flatten().copied().collect(),
                })
            })
            .collect()
    });
    let out = out.map_err(PyValueError::new_err)?;
    py.allow_threads(|| write_glb(&path, &out))
        .map_err(|e| crate::errors::OutputError::new_err(e.to_string()))
}
