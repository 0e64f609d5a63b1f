//! `connected_components()`: multi-label connected components of a 3-D grid (core
//! `components.rs`).

use deepweather_core::components::{label, Connectivity};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn run<'py, T>(
    py: Python<'py>,
    a: PyReadonlyArray3<'py, T>,
    conn: Connectivity,
) -> PyResult<(Bound<'py, PyArrayDyn<u32>>, u32)>
where
    T: numpy::Element + Copy + PartialEq + Default + Send + Sync,
{
    let shape = a.shape().to_vec();
    let data = a
        .as_slice()
        .map_err(|_| PyValueError::new_err("the array must be C-contiguous"))?;
    // numpy shape (a, b, c) in C order is the core's (nx, ny, nz) = (c, b, a).
    let l = py.allow_threads(|| label(data, [shape[2], shape[1], shape[0]], conn));
    Ok((PyArray1::from_vec(py, l.labels).reshape(shape)?, l.count))
}

/// Connected components of a C-contiguous 3-D uint8 or uint32 array: cells of equal non-zero
/// value that touch (`connectivity` 6, 18 or 26) are one component. Returns (labels, count):
/// uint32 labels of the same shape, 1.. in order of first appearance in memory, 0 for zero
/// cells. Parallel, and the same for any thread count.
#[pyfunction]
#[pyo3(signature = (labels, connectivity = 26))]
pub fn connected_components<'py>(
    py: Python<'py>,
    labels: &Bound<'py, PyAny>,
    connectivity: u32,
) -> PyResult<(Bound<'py, PyArrayDyn<u32>>, u32)> {
    let conn = Connectivity::from_number(connectivity).ok_or_else(|| {
        PyValueError::new_err(format!("connectivity {connectivity}: must be 6, 18 or 26"))
    })?;
    if let Ok(a) = labels.extract::<PyReadonlyArray3<'py, u8>>() {
        return run(py, a, conn);
    }
    if let Ok(a) = labels.extract::<PyReadonlyArray3<'py, u32>>() {
        return run(py, a, conn);
    }
    Err(PyValueError::new_err(
        "labels must be a 3-D uint8 or uint32 numpy array",
    ))
}
