//! Python bindings of `deepweather-core`: thin wrappers, numpy arrays across the boundary,
//! typed exceptions. One file per domain: `scene.rs`, `simulation.rs`, `water.rs`, `errors.rs`.

use pyo3::prelude::*;

mod errors;
mod scene;
mod simulation;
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
    m.add_function(wrap_pyfunction!(simulation::bandwidth, m)?)?;
    m.add_function(wrap_pyfunction!(water::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(water::validate_moisture, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
