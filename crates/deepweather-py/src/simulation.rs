//! `Simulation`: generation, stepping (GIL released), state as numpy arrays, outputs.

use deepweather_core::mesh::{surface_mesh, write_glb};
use deepweather_core::stats::STAGES;
use deepweather_core::voxel::{FALLEN, FIXED, LOOSE};
use deepweather_core::Simulation;
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyIndexError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::errors::{checkpoint_err, numerical_err, output_err, scene_err};
use crate::scene::PyScene;

/// A run of a scene.
#[pyclass(name = "Simulation", module = "deepweather._core")]
pub struct PySimulation {
    inner: Simulation,
    /// Seconds spent in the fall dynamics (`fall_tracks`).
    fall_seconds: f64,
}

fn vec3<'py>(py: Python<'py>, data: &[[f32; 3]]) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let flat: Vec<f32> = data.iter().flatten().copied().collect();
    PyArray1::from_vec(py, flat).reshape([data.len(), 3])
}

/// Whether each voxel has flag `bit`, as a numpy bool array.
fn flag_array<'py>(py: Python<'py>, flags: &[u8], bit: u8) -> Bound<'py, PyArray1<bool>> {
    PyArray1::from_vec(py, flags.iter().map(|f| f & bit != 0).collect())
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
        Ok(PySimulation {
            inner,
            fall_seconds: 0.0,
        })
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
            .allow_threads(|| Simulation::from_checkpoint_file(s, &path, threads))
            .map_err(checkpoint_err)?;
        Ok(PySimulation {
            inner,
            fall_seconds: 0.0,
        })
    }

    /// Writes a checkpoint of the whole state to `path` atomically.
    fn save_checkpoint(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let sim = &self.inner;
        py.allow_threads(|| sim.save_checkpoint(&path))
            .map_err(checkpoint_err)
    }

    /// Advances `n` steps, with the GIL released. Raises `NumericalError` after the step in
    /// which a stage produced a non-finite value (once; the state is quarantined).
    #[pyo3(signature = (n = 1))]
    fn step(&mut self, py: Python<'_>, n: u64) -> PyResult<()> {
        let sim = &mut self.inner;
        let had = sim.numerical_error().is_some();
        let error = py.allow_threads(|| {
            for _ in 0..n {
                sim.step();
                if let (false, Some(e)) = (had, sim.numerical_error()) {
                    return Some(e.clone());
                }
            }
            None
        });
        match error {
            Some(e) => Err(numerical_err(&e)),
            None => Ok(()),
        }
    }

    /// The first non-finite value caught, or None: a dict with `message`, `stage`, `step`,
    /// `quantity`, `voxel`, `cell` (ix, iy, kz), `material` and `parameters` (key paths).
    #[getter]
    fn numerical_error<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(e) = self.inner.numerical_error() else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("message", e.message())?;
        d.set_item("stage", e.stage)?;
        d.set_item("step", e.step)?;
        d.set_item("quantity", e.quantity.name())?;
        d.set_item("voxel", e.voxel)?;
        d.set_item("cell", e.cell)?;
        d.set_item("material", e.material)?;
        d.set_item("parameters", e.parameters.clone())?;
        Ok(Some(d))
    }

    /// Seconds spent in the numerical checks after the stages, all steps.
    #[getter]
    fn check_seconds(&self) -> f64 {
        self.inner.check_seconds()
    }

    /// Test hook: after stage `stage` of the first step ≥ `step` (0-based) in which it writes
    /// something, one value it wrote becomes NaN (`Simulation::inject_nonfinite`).
    fn _inject_nonfinite(&mut self, stage: &str, step: u64) -> PyResult<()> {
        self.inner
            .inject_nonfinite(stage, step)
            .map_err(pyo3::exceptions::PyValueError::new_err)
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

    /// Prescribes the saturation of every voxel (an array of one value per voxel, clamped to
    /// 0–1); the water added is booked as initial water so the ledger stays balanced.
    fn set_saturation(&mut self, s: numpy::PyReadonlyArray1<'_, f32>) -> PyResult<()> {
        let s = s
            .as_slice()
            .map_err(|e| crate::errors::OutputError::new_err(e.to_string()))?;
        self.inner
            .set_saturation(s)
            .map_err(pyo3::exceptions::PyValueError::new_err)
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
        flag_array(py, &self.inner.state.voxels.flags, FIXED)
    }

    /// Whether each voxel has fallen.
    #[getter]
    fn fallen<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        flag_array(py, &self.inner.state.voxels.flags, FALLEN)
    }

    /// Whether each voxel is loose (cut off from every fixed voxel, not yet fallen).
    #[getter]
    fn loose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        flag_array(py, &self.inner.state.voxels.flags, LOOSE)
    }

    /// The lattice springs between voxels in the wall, each once: a dict of numpy arrays
    /// `a`, `b` (voxel ids at each end, uint32) and `intact` (bool).
    fn springs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (a, b, intact) = py.allow_threads(|| self.inner.springs());
        let d = PyDict::new(py);
        d.set_item("a", PyArray1::from_vec(py, a))?;
        d.set_item("b", PyArray1::from_vec(py, b))?;
        d.set_item("intact", PyArray1::from_vec(py, intact))?;
        Ok(d)
    }

    /// The crack points assigned to cracks: a dict with `points` ((N, 3) float32, patch axes,
    /// m), `crack` (crack id per point, uint32, 0.. in order of appearance) and `edges`
    /// ((E, 2) uint32 indices into `points`: each crack is a tree of edges).
    fn cracks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.inner.cracks();
        let d = PyDict::new(py);
        d.set_item("points", vec3(py, &c.points)?)?;
        d.set_item("crack", PyArray1::from_vec(py, c.crack))?;
        let n = c.edges.len();
        let flat: Vec<u32> = c.edges.iter().flat_map(|&(a, b)| [a, b]).collect();
        d.set_item("edges", PyArray1::from_vec(py, flat).reshape([n, 2])?)?;
        Ok(d)
    }

    /// The pieces that fell, in order: a list of dicts with `id`, `step`, `time_s` and
    /// `voxels` (uint32 voxel ids).
    fn fallen_pieces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let out = PyList::empty(py);
        for p in self.inner.fallen_pieces() {
            let d = PyDict::new(py);
            d.set_item("id", p.id)?;
            d.set_item("step", p.step)?;
            d.set_item("time_s", p.time_s)?;
            d.set_item("voxels", PyArray1::from_slice(py, &p.voxels))?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Animated falls (`simulation.animate_falls`): the motion of every fallen piece on the
    /// animation timeline, advanced to the current step (and, with `finish`, until every piece
    /// rests). A list of dicts: `piece`, `start_s`, `release_s`, `landed_s`, `rest_s` (animation
    /// s, None when not reached), `release_height_m`, `com` (patch axes, m), `mass_kg`, `times`
    /// (K,), `translations` (K, 3: centre of mass, patch axes), `rotations` (K, 4: x, y, z, w).
    #[pyo3(signature = (finish = false))]
    fn fall_tracks<'py>(&mut self, py: Python<'py>, finish: bool) -> PyResult<Bound<'py, PyList>> {
        let sim = &mut self.inner;
        let tracks = py.allow_threads(|| {
            let t0 = std::time::Instant::now();
            let t = deepweather_core::fall_dynamics::advance(sim, finish).to_vec();
            (t, t0.elapsed().as_secs_f64())
        });
        let (tracks, secs) = tracks;
        self.fall_seconds += secs;
        let out = PyList::empty(py);
        for t in tracks {
            let d = PyDict::new(py);
            d.set_item("piece", t.piece)?;
            d.set_item("start_s", t.start_s)?;
            d.set_item("release_s", t.release_s)?;
            d.set_item("landed_s", t.landed_s)?;
            d.set_item("rest_s", t.rest_s)?;
            d.set_item("release_height_m", t.release_height_m)?;
            d.set_item("com", t.com.to_vec())?;
            d.set_item("mass_kg", t.mass_kg)?;
            d.set_item("times", PyArray1::from_vec(py, t.times))?;
            d.set_item("translations", vec3(py, &t.translations)?)?;
            let n = t.rotations.len();
            let flat: Vec<f32> = t.rotations.iter().flatten().copied().collect();
            d.set_item("rotations", PyArray1::from_vec(py, flat).reshape([n, 4])?)?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Wall-clock seconds spent in the fall dynamics so far (`fall_tracks`).
    #[getter]
    fn fall_dynamics_s(&self) -> f64 {
        self.fall_seconds
    }

    /// Wall-clock seconds spent in the rigid-brick updates (part of the springs stage): (last
    /// step, all steps), and brick updates in the last step.
    fn rigid_stage_seconds(&self) -> (f64, f64, u64) {
        let r = &self.inner.state.rigid;
        (r.last_s, r.total_s, r.last_updates)
    }

    /// Voxel surface mesh of fallen piece `piece` around `origin` (patch axes, m; e.g. its
    /// centre of mass): a list of (material name, positions (N, 3) glTF axes, normals (N, 3),
    /// indices (M,) uint32).
    #[allow(clippy::type_complexity)]
    fn piece_mesh<'py>(
        &self,
        py: Python<'py>,
        piece: usize,
        origin: [f32; 3],
    ) -> PyResult<
        Vec<(
            String,
            Bound<'py, PyArray2<f32>>,
            Bound<'py, PyArray2<f32>>,
            Bound<'py, PyArray1<u32>>,
        )>,
    > {
        let sim = &self.inner;
        let Some(p) = sim.fallen_pieces().get(piece) else {
            return Err(PyIndexError::new_err(format!("no fallen piece {piece}")));
        };
        let member: std::collections::HashSet<u32> = p.voxels.iter().copied().collect();
        let s = &sim.state;
        let meshes = py.allow_threads(|| {
            surface_mesh(&s.lattice, &s.voxels, |v| member.contains(&(v as u32)))
        });
        let o = [origin[0], origin[1], -origin[2]];
        let mut out = Vec::new();
        for m in meshes {
            if m.indices.is_empty() {
                continue;
            }
            let pos: Vec<[f32; 3]> = m
                .positions
                .iter()
                .map(|p| [p[0] - o[0], p[1] - o[1], p[2] - o[2]])
                .collect();
            out.push((
                m.name.clone(),
                vec3(py, &pos)?,
                vec3(py, &m.normals)?,
                PyArray1::from_vec(py, m.indices),
            ));
        }
        Ok(out)
    }

    /// Non-finite values caught so far: (count, [(stage, step, voxel), ...] first reports).
    fn nonfinite_reports(&self) -> (u64, Vec<(String, u64, u32)>) {
        let (n, r) = self.inner.nonfinite_reports();
        (
            n,
            r.iter()
                .map(|x| (x.stage.to_string(), x.step, x.voxel))
                .collect(),
        )
    }

    /// Writes the cracks as polylines (ASCII PLY: vertices with a `crack` id, edges).
    fn export_cracks_ply(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let sim = &self.inner;
        py.allow_threads(|| sim.export_cracks_ply(&path))
            .map_err(output_err)
    }

    /// Writes fallen piece number `piece` as a GLB file (its voxels where they fell from).
    fn export_piece_glb(
        &self,
        py: Python<'_>,
        piece: usize,
        path: std::path::PathBuf,
    ) -> PyResult<()> {
        let sim = &self.inner;
        let found = py
            .allow_threads(|| sim.export_piece_glb(piece, &path))
            .map_err(output_err)?;
        if !found {
            return Err(PyIndexError::new_err(format!(
                "no fallen piece {piece} ({} fell)",
                sim.fallen_pieces().len()
            )));
        }
        Ok(())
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

    /// The wall's voxels on their home cells, for the fields file and the smoothed meshes
    /// (`deepweather_core::fields`): a dict of `material` (int16, −1 = empty or fallen),
    /// `displacement` (float32 × 3, m, from the home cell's centre),
    /// `displacement_magnitude`, `saturation` and `damage` (float32), each of shape
    /// (nk, ny, nx[, 3]) in lattice order (x fastest).
    fn cell_fields<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let sim = &self.inner;
        let f = py.allow_threads(|| sim.cell_fields());
        let l = &sim.state.lattice;
        let shape = [l.nk(), l.ny, l.nx];
        let d = PyDict::new(py);
        d.set_item(
            "material",
            PyArray1::from_vec(py, f.material).reshape(shape)?,
        )?;
        d.set_item(
            "displacement",
            vec3(py, &f.displacement)?.reshape([shape[0], shape[1], shape[2], 3])?,
        )?;
        for (name, v) in [
            ("displacement_magnitude", f.displacement_magnitude),
            ("saturation", f.saturation),
            ("damage", f.damage),
        ] {
            d.set_item(name, PyArray1::from_vec(py, v).reshape(shape)?)?;
        }
        Ok(d)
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

    /// Work done by the stages since the simulation was created or resumed (not
    /// checkpointed): a dict of counts — `steps`, `sweeps`, `voxel_updates`, `spring_updates`
    /// (spring evaluations of the solver), `particles_processed`, `hops`, `flight_substeps`,
    /// `continuum_cell_updates`, `continuum_substeps`.
    fn counters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in self.inner.counters.fields() {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// Runs one stage (a name from `stage_names()`) alone at the current step, with the GIL
    /// released; time does not advance. Returns its wall-clock time, s. For benchmarks and
    /// experiments, not for runs.
    fn run_stage(&mut self, py: Python<'_>, stage: &str) -> PyResult<f64> {
        let i = STAGES.iter().position(|s| *s == stage).ok_or_else(|| {
            pyo3::exceptions::PyValueError::new_err(format!(
                "unknown stage `{stage}`; known: {}",
                STAGES.join(", ")
            ))
        })?;
        let sim = &mut self.inner;
        Ok(py.allow_threads(|| sim.run_stage(i)).as_secs_f64())
    }

    /// What the continuum transport (`diffusion` mode) reads at the start of the next step,
    /// for re-implementing the scheme and comparing: a dict with `dims` (nx, ny, nk), `h`,
    /// `dt`, per cell `cell_mat` (uint8, 255 = no water; index x + nx·(y + ny·kz)) and
    /// `theta_r`, per material code `theta_s`, `theta_i`, `delta_theta`, `d0_m2_s`, `b`,
    /// `porous`, `film`, per face column `landing` (uint32) and `weight`, `q_m_s`, `raining`
    /// and `wet` ((lo, hi) cell box or None).
    fn continuum_inputs<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let sim = &mut self.inner;
        let c = py.allow_threads(|| {
            deepweather_core::water::continuum_inputs(&mut sim.state, &sim.scene, sim.time_s)
        });
        let d = PyDict::new(py);
        d.set_item("dims", c.dims.to_vec())?;
        d.set_item("h", c.h)?;
        d.set_item("dt", c.dt)?;
        d.set_item("cell_mat", PyArray1::from_vec(py, c.cell_mat))?;
        d.set_item("theta_r", PyArray1::from_vec(py, c.theta_r))?;
        d.set_item("theta_s", PyArray1::from_vec(py, c.theta_s))?;
        d.set_item("theta_i", PyArray1::from_vec(py, c.theta_i))?;
        d.set_item("delta_theta", PyArray1::from_vec(py, c.delta_theta))?;
        d.set_item("d0_m2_s", PyArray1::from_vec(py, c.d0_m2_s))?;
        d.set_item("b", PyArray1::from_vec(py, c.b))?;
        d.set_item("porous", PyArray1::from_vec(py, c.porous))?;
        d.set_item("film", PyArray1::from_vec(py, c.film))?;
        d.set_item("landing", PyArray1::from_vec(py, c.landing))?;
        d.set_item("weight", PyArray1::from_vec(py, c.weight))?;
        d.set_item("q_m_s", c.q_m_s)?;
        d.set_item("raining", c.raining)?;
        d.set_item("wet", c.wet.map(|b| (b.lo.to_vec(), b.hi.to_vec())))?;
        Ok(d)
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

/// (name, linear RGB base colour, metalness, roughness) of every material, as in the GLB files.
#[pyfunction]
pub fn material_looks() -> Vec<(&'static str, [f32; 3], f32, f32)> {
    deepweather_core::MaterialId::ALL
        .iter()
        .map(|&m| {
            let (rgb, metal, rough) = deepweather_core::mesh::material_look(m);
            (m.name(), rgb, metal, rough)
        })
        .collect()
}

/// The vector build of the solver's sweep this CPU runs (`sse2`, `avx2` or `avx512`; `scalar`,
/// the portable kernel, off x86-64; each gives the same bits).
#[pyfunction]
pub fn solver_isa() -> &'static str {
    if cfg!(target_arch = "x86_64") {
        deepweather_core::springs::Isa::detect().name()
    } else {
        "scalar"
    }
}

/// The 18 lattice neighbour offsets (dx, dy, dz) in spring-bit order (`spring_masks` bit k).
#[pyfunction]
pub fn neighbour_offsets() -> Vec<[i32; 3]> {
    deepweather_core::lattice::OFFSETS.to_vec()
}
