//! `Scene`: parsing, validation, resolution and estimates, all done by the core.

use deepweather_core::material::MaterialId;
use deepweather_core::scene::Scene;
use pyo3::prelude::*;

use crate::errors::scene_err;

/// A validated scene.
#[pyclass(name = "Scene", module = "deepweather._core", frozen)]
#[derive(Clone)]
pub struct PyScene {
    pub inner: Scene,
}

#[pymethods]
impl PyScene {
    /// Parses TOML bytes (must be UTF-8) with `overrides` [(dotted.key, toml_value)] applied.
    #[staticmethod]
    #[pyo3(signature = (data, overrides = Vec::new()))]
    fn from_toml_bytes(data: &[u8], overrides: Vec<(String, String)>) -> PyResult<PyScene> {
        Scene::from_toml_bytes(data, &overrides)
            .map(|inner| PyScene { inner })
            .map_err(scene_err)
    }

    /// The preset `name` with `overrides` applied.
    #[staticmethod]
    #[pyo3(signature = (name, overrides = Vec::new()))]
    fn preset(name: &str, overrides: Vec<(String, String)>) -> PyResult<PyScene> {
        let text = deepweather_core::preset(name).ok_or_else(|| {
            let names: Vec<&str> = deepweather_core::PRESETS.iter().map(|(n, _)| *n).collect();
            crate::errors::SceneError::new_err((
                format!(
                    "(preset): unknown preset `{name}`; known: {}",
                    names.join(", ")
                ),
                "(preset)".to_string(),
            ))
        })?;
        Scene::from_toml_str(text, &overrides)
            .map(|inner| PyScene { inner })
            .map_err(scene_err)
    }

    /// The fully resolved scene as TOML (every default written out).
    fn to_toml(&self) -> String {
        self.inner.to_toml()
    }

    /// The scene's description.
    #[getter]
    fn description(&self) -> String {
        self.inner.description.clone()
    }

    /// (nx, ny, nz, margin): lattice cells across, up, through the wall, and of air in front.
    #[getter]
    fn lattice_dims(&self) -> (usize, usize, usize, usize) {
        self.inner.lattice_dims()
    }

    /// Estimated memory of the state, bytes.
    fn memory_estimate_bytes(&self) -> u64 {
        self.inner.memory_estimate_bytes()
    }

    /// Voxel size h, m.
    #[getter]
    fn h(&self) -> f64 {
        self.inner.patch.h
    }

    /// Default number of steps.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.simulation.steps
    }

    /// Steps between snapshots.
    #[getter]
    fn snapshot_every(&self) -> u64 {
        self.inner.simulation.snapshot_every
    }

    /// Step length, s.
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.simulation.dt
    }

    /// The seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.simulation.seed
    }

    /// The scene as a JSON string (for summaries).
    fn to_json(&self) -> String {
        serde_json_string(&self.inner)
    }

    fn __repr__(&self) -> String {
        let (nx, ny, nz, _) = self.inner.lattice_dims();
        format!("Scene({nx}×{ny}×{nz} voxels of {} m)", self.inner.patch.h)
    }
}

fn serde_json_string(scene: &Scene) -> String {
    // The scene types are serde-serialisable; toml → json keeps the structure.
    let v: toml::Value = toml::Value::try_from(scene).expect("scene serialises");
    toml_to_json(&v)
}

fn toml_to_json(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("{s:?}"),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => {
            if f.is_finite() {
                format!("{f:?}")
            } else {
                "null".into()
            }
        }
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => format!("\"{d}\""),
        toml::Value::Array(a) => format!(
            "[{}]",
            a.iter().map(toml_to_json).collect::<Vec<_>>().join(",")
        ),
        toml::Value::Table(t) => format!(
            "{{{}}}",
            t.iter()
                .map(|(k, v)| format!("{k:?}:{}", toml_to_json(v)))
                .collect::<Vec<_>>()
                .join(",")
        ),
    }
}

/// The presets: [(name, description)].
#[pyfunction]
pub fn presets() -> Vec<(String, String)> {
    deepweather_core::PRESETS
        .iter()
        .map(|(name, text)| {
            let desc = Scene::from_toml_str(text, &[])
                .map(|s| s.description)
                .unwrap_or_default();
            (name.to_string(), desc)
        })
        .collect()
}

/// Material names in id order (the codes of `Simulation.materials`).
#[pyfunction]
pub fn material_names() -> Vec<&'static str> {
    MaterialId::ALL.iter().map(|m| m.name()).collect()
}
