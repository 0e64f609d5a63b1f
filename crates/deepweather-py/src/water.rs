//! Water: material calibration and the moisture validation experiment (core `calibrate.rs`,
//! `validate.rs`). Thin: parameters in, dicts of floats and numpy arrays out.

use deepweather_core::material::{MaterialId, MaterialTable};
use deepweather_core::validate::{
    calibration_report, validate_moisture as run_validation, ValidationConfig,
};
use numpy::PyArray1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::scene::PyScene;

fn material(name: &str) -> PyResult<MaterialId> {
    MaterialId::from_name(name).ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown material `{name}`; known: {}",
            MaterialId::names_list()
        ))
    })
}

/// A serde value as Python objects (through JSON).
fn to_py<'py, T: serde::Serialize>(py: Python<'py>, v: &T) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyValueError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

fn table(scene: Option<&PyScene>) -> (MaterialTable, f64) {
    match scene {
        Some(s) => (s.inner.material_table(), s.inner.patch.h),
        None => (
            MaterialTable::default(),
            deepweather_core::Scene::default().patch.h,
        ),
    }
}

/// Derived water parameters of `material_name` (from the scene's materials and lattice
/// spacing, or the defaults) and the sorptivity each transport mode achieves.
#[pyfunction]
#[pyo3(signature = (material_name, scene = None))]
pub fn calibrate<'py>(
    py: Python<'py>,
    material_name: &str,
    scene: Option<&PyScene>,
) -> PyResult<Bound<'py, PyAny>> {
    let m = material(material_name)?;
    let (t, h) = table(scene);
    let p = *t.get(m);
    let report = py.allow_threads(|| calibration_report(m, &p, h));
    to_py(py, &report)
}

/// The ponded-face uptake experiment in both modes: {"profiles": {time_s, depth_m,
/// theta_particles, theta_continuum}, "uptake": {time_s, uptake_particles_m,
/// uptake_continuum_m}} as numpy arrays, and "summary" (a dict).
#[pyfunction]
#[pyo3(signature = (material_name, scene = None, h = None, lateral = None, steps = None, seed = None))]
pub fn validate_moisture<'py>(
    py: Python<'py>,
    material_name: &str,
    scene: Option<&PyScene>,
    h: Option<f64>,
    lateral: Option<usize>,
    steps: Option<u64>,
    seed: Option<u64>,
) -> PyResult<Bound<'py, PyDict>> {
    let m = material(material_name)?;
    let (t, _) = table(scene);
    let p = *t.get(m);
    let mut cfg = ValidationConfig::default();
    if let Some(h) = h {
        if !(h > 0.0 && h.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "h = {h} must be a positive length in m"
            )));
        }
        cfg.h = h;
    }
    if let Some(l) = lateral {
        cfg.lateral = l.max(1);
    }
    if let Some(s) = steps {
        cfg.steps = s.max(16);
    }
    if let Some(s) = seed {
        cfg.seed = s;
    }
    let v = py.allow_threads(|| run_validation(m, &p, &cfg));
    let out = PyDict::new(py);
    let prof = PyDict::new(py);
    prof.set_item("time_s", PyArray1::from_vec(py, v.profiles.time_s))?;
    prof.set_item("depth_m", PyArray1::from_vec(py, v.profiles.depth_m))?;
    prof.set_item(
        "theta_particles",
        PyArray1::from_vec(py, v.profiles.theta_particles),
    )?;
    prof.set_item(
        "theta_continuum",
        PyArray1::from_vec(py, v.profiles.theta_continuum),
    )?;
    let up = PyDict::new(py);
    up.set_item("time_s", PyArray1::from_vec(py, v.uptake.time_s))?;
    up.set_item(
        "uptake_particles_m",
        PyArray1::from_vec(py, v.uptake.uptake_particles_m),
    )?;
    up.set_item(
        "uptake_continuum_m",
        PyArray1::from_vec(py, v.uptake.uptake_continuum_m),
    )?;
    out.set_item("profiles", prof)?;
    out.set_item("uptake", up)?;
    out.set_item("summary", to_py(py, &v.summary)?)?;
    Ok(out)
}
