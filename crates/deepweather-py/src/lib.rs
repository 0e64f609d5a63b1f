//! Python bindings of `deepweather-core`: thin wrappers, numpy arrays across the boundary,
//! typed exceptions. One file per domain: `scene.rs`, `simulation.rs`, `water.rs`, `errors.rs`,
//! and the grid tools `components.rs`, `marching_cubes.rs`, `smoothing.rs`, `bandwidth.rs`.

use pyo3::prelude::*;

mod bandwidth;
mod components;
mod errors;
mod marching_cubes;
mod scene;
mod simulation;
mod smoothing;
mod water;

/// The compiled core of the `deepweather` package.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_class::<scene::PyScene>()?;
    m.add_class::<simulation::PySimulation>()?;
    m.add_function(wrap_pyfunction!(scene::presets, m)?)?;
    m.add_function(wrap_pyfunction!(scene::material_names, m)?)?;
    m.add_function(wrap_pyfunction!(simulation::stage_names, m)?)?;
    m.add_function(wrap_pyfunction!(simulation::material_looks, m)?)?;
    m.add_function(wrap_pyfunction!(simulation::neighbour_offsets, m)?)?;
    m.add_function(wrap_pyfunction!(simulation::solver_isa, m)?)?;
    m.add_function(wrap_pyfunction!(bandwidth::bandwidth, m)?)?;
    m.add_function(wrap_pyfunction!(bandwidth::divider, m)?)?;
    m.add_function(wrap_pyfunction!(components::connected_components, m)?)?;
    m.add_function(wrap_pyfunction!(marching_cubes::marching_cubes, m)?)?;
    m.add_function(wrap_pyfunction!(smoothing::taubin, m)?)?;
    m.add_function(wrap_pyfunction!(smoothing::signed_volume6, m)?)?;
    m.add_function(wrap_pyfunction!(smoothing::write_mesh_glb, m)?)?;
    m.add_function(wrap_pyfunction!(water::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(water::validate_moisture, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
