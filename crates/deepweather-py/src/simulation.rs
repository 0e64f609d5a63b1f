//! `Simulation`: generation, stepping (GIL released), state as numpy arrays, outputs.

use deepweather_core::mesh::{surface_mesh, write_glb};
use deepweather_core::stats::STAGES;
use deepweather_core::voxel::{FALLEN, FIXED};
use deepweather_core::Simulation;
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;

use crate::errors::{checkpoint_err, output_err, scene_err};
use crate::scene::PyScene;

/// A run of a scene.
#[pyclass(name = "Simulation", module = "deepweather._core")]
pub struct PySimulation {
    inner: Simulation,
}

fn vec3<'py>(py: Python<'py>, data: &[[f32; 3]]) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let flat: Vec<f32> = data.iter().flatten().copied().collect();
    PyArray1::from_vec(py, flat).reshape([data.len(), 3])
}

#[pymethods]
impl PySimulation {
    /// Generates the wall of `scene` (seed overrides the scene's; threads 0 = scene's).
    #[new]
    #[pyo3(signature = (scene, seed = None, threads = 0))]
    fn new(py: Python<'_>, scene: &PyScene, seed: Option<u64>, threads: usize) -> PyResult<Self> {
        let mut s = scene.inner.clone();
        if let Some(seed) = seed {
            s.simulation.seed = seed;
        }
        let inner = py
            .allow_threads(|| Simulation::new(s, threads))
            .map_err(scene_err)?;
        Ok(PySimulation { inner })
    }

    /// Continues a run from the checkpoint file at `path`, which must belong to `scene`.
    #[staticmethod]
    #[pyo3(signature = (scene, path, threads = 0))]
    fn from_checkpoint(
        py: Python<'_>,
        scene: &PyScene,
        path: std::path::PathBuf,
        threads: usize,
    ) -> PyResult<Self> {
        let s = scene.inner.clone();
        let inner = py
            .allow_threads(|| {
                let bytes = deepweather_core::checkpoint::read(&path)?;
                Simulation::from_checkpoint(s, &bytes, &path.display().to_string(), threads)
            })
            .map_err(checkpoint_err)?;
        Ok(PySimulation { inner })
    }

    /// Writes a checkpoint of the whole state to `path` atomically.
    fn save_checkpoint(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let sim = &self.inner;
        py.allow_threads(|| sim.save_checkpoint(&path))
            .map_err(checkpoint_err)
    }

    /// Advances `n` steps, with the GIL released.
    #[pyo3(signature = (n = 1))]
    fn step(&mut self, py: Python<'_>, n: u64) {
        let sim = &mut self.inner;
        py.allow_threads(|| {
            for _ in 0..n {
                sim.step();
            }
        });
    }

    /// Simulated time, s.
    #[getter]
    fn time(&self) -> f64 {
        self.inner.time_s
    }

    /// Steps taken.
    #[getter]
    fn step_index(&self) -> u64 {
        self.inner.step_index
    }

    /// Worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    /// Seconds spent generating the wall.
    #[getter]
    fn generate_s(&self) -> f64 {
        self.inner.generate_s
    }

    /// Number of voxels ever created (fallen included).
    #[getter]
    fn voxel_count(&self) -> usize {
        self.inner.state.voxels.len()
    }

    /// Voxels at generation.
    #[getter]
    fn initial_voxel_count(&self) -> u64 {
        self.inner.state.events.initial_voxels
    }

    /// Intact springs.
    #[getter]
    fn spring_count(&self) -> u64 {
        self.inner.state.voxels.intact_springs()
    }

    /// Bytes of state per voxel, lattice included.
    #[getter]
    fn bytes_per_voxel(&self) -> f64 {
        self.inner.bytes_per_voxel()
    }

    /// (nx, ny, nz, margin) of the lattice.
    #[getter]
    fn lattice_dims(&self) -> (usize, usize, usize, usize) {
        let l = &self.inner.state.lattice;
        (l.nx, l.ny, l.nz, l.margin)
    }

    /// Number of bricks.
    #[getter]
    fn bricks(&self) -> u32 {
        self.inner.layout.bricks
    }

    /// Material code per voxel (`material_names()[code]`).
    #[getter]
    fn materials<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.material)
    }

    /// Position per voxel, patch axes (x across, y up, z into the wall), m; shape (N, 3).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        vec3(py, &self.inner.state.voxels.pos)
    }

    /// Velocity per voxel, m/s; shape (N, 3).
    #[getter]
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        vec3(py, &self.inner.state.voxels.vel)
    }

    /// Water saturation per voxel, 0–1.
    #[getter]
    fn saturation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.saturation)
    }

    /// Volumetric growth per voxel (≥ 1).
    #[getter]
    fn growth<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.growth)
    }

    /// Energy per voxel (voxel volumes of product still to create).
    #[getter]
    fn energy<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.energy)
    }

    /// Whether each voxel is fixed.
    #[getter]
    fn fixed<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let v: Vec<bool> = self
            .inner
            .state
            .voxels
            .flags
            .iter()
            .map(|f| f & FIXED != 0)
            .collect();
        PyArray1::from_vec(py, v)
    }

    /// Whether each voxel has fallen.
    #[getter]
    fn fallen<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let v: Vec<bool> = self
            .inner
            .state
            .voxels
            .flags
            .iter()
            .map(|f| f & FALLEN != 0)
            .collect();
        PyArray1::from_vec(py, v)
    }

    /// Raw flag bits per voxel (1 fixed, 2 loose, 4 exposed, 8 fallen, 16 frost-damaged).
    #[getter]
    fn flags<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.flags)
    }

    /// Brick (piece) id per voxel; 0 = none.
    #[getter]
    fn pieces<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.piece)
    }

    /// Home lattice cell (ix, iy, kz) per voxel; shape (N, 3).
    #[getter]
    fn cells<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<u32>>> {
        let l = &self.inner.state.lattice;
        let flat: Vec<u32> = self
            .inner
            .state
            .voxels
            .cell
            .iter()
            .flat_map(|&c| {
                let (x, y, z) = l.coords(c as usize);
                [x as u32, y as u32, z as u32]
            })
            .collect();
        PyArray1::from_vec(py, flat).reshape([self.inner.state.voxels.len(), 3])
    }

    /// Intact-spring mask per voxel over the 18 lattice neighbours.
    #[getter]
    fn spring_masks<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_slice(py, &self.inner.state.voxels.springs)
    }

    /// The current stats row as ordered (column, value) pairs.
    fn stats_row(&self) -> Vec<(String, f64)> {
        self.inner.stats()
    }

    /// Total wall-clock time per stage so far, s.
    fn stage_seconds(&self) -> Vec<(String, f64)> {
        STAGES
            .iter()
            .zip(self.inner.times.total.iter())
            .map(|(s, d)| (s.to_string(), d.as_secs_f64()))
            .collect()
    }

    /// State digest as 16 hex digits.
    fn digest(&self) -> String {
        format!("{:016x}", self.inner.digest())
    }

    /// Writes the voxel surface mesh of the wall (fallen voxels excluded) as a GLB file;
    /// materials named in `hide` are left out as if they were air (a cutaway).
    #[pyo3(signature = (path, hide = Vec::new()))]
    fn export_glb(
        &self,
        py: Python<'_>,
        path: std::path::PathBuf,
        hide: Vec<String>,
    ) -> PyResult<()> {
        let mut hidden = [false; deepweather_core::material::MATERIAL_COUNT];
        for name in &hide {
            let m = deepweather_core::MaterialId::from_name(name).ok_or_else(|| {
                crate::errors::OutputError::new_err(format!(
                    "hide: unknown material `{name}`; known: {}",
                    deepweather_core::MaterialId::names_list()
                ))
            })?;
            hidden[m.index()] = true;
        }
        let s = &self.inner.state;
        py.allow_threads(|| {
            let meshes = surface_mesh(&s.lattice, &s.voxels, |v| {
                s.voxels.in_wall(v) && !hidden[s.voxels.material[v] as usize]
            });
            write_glb(&path, &meshes)
        })
        .map_err(output_err)
    }
}

/// Names of the nine stages, in loop order.
#[pyfunction]
pub fn stage_names() -> Vec<&'static str> {
    STAGES.to_vec()
}
