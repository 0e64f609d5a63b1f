//! `marching_cubes()`: the iso-surface of a 3-D grid (core `marching_cubes.rs`).

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// The iso-surface `volume = level` of a C-contiguous 3-D float32 array: (vertices (N, 3)
/// float32 in index coordinates along the array axes, faces (M, 3) uint32), one vertex per
/// cut grid edge, closed where the surface does not leave the array, faces oriented with
/// normals towards values below `level` (skimage winds its faces the other way round).
#[pyfunction]
#[pyo3(signature = (volume, level))]
#[allow(clippy::type_complexity)]
pub fn marching_cubes<'py>(
    py: Python<'py>,
    volume: PyReadonlyArray3<'py, f32>,
    level: f32,
) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<u32>>)> {
    let shape = volume.shape().to_vec();
    let data = volume
        .as_slice()
        .map_err(|_| PyValueError::new_err("the volume must be C-contiguous"))?;
    let s = py.allow_threads(|| {
        deepweather_core::marching_cubes::marching_cubes(
            data,
            [shape[0], shape[1], shape[2]],
            level,
        )
    });
    let (nv, nf) = (s.vertices.len(), s.triangles.len());
    let v: Vec<f32> = s.vertices.into_iter().flatten().collect();
    let f: Vec<u32> = s.triangles.into_iter().flatten().collect();
    Ok((
        PyArray1::from_vec(py, v).reshape([nv, 3])?,
        PyArray1::from_vec(py, f).reshape([nf, 3])?,
    ))
}
