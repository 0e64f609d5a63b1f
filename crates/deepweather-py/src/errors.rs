//! The exception tree: `DeepweatherError` ⊃ `SceneError`, `OutputError`, `CheckpointError`,
//! `NumericalError`.

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

create_exception!(
    _core,
    DeepweatherError,
    PyException,
    "Base of every deepweather error."
);
create_exception!(
    _core,
    SceneError,
    DeepweatherError,
    "A scene is malformed or out of range; args are (message, key_path)."
);
create_exception!(
    _core,
    OutputError,
    DeepweatherError,
    "An output could not be written."
);
create_exception!(
    _core,
    CheckpointError,
    DeepweatherError,
    "A checkpoint is missing, truncated, corrupted, or from another scene or format version."
);

create_exception!(
    _core,
    NumericalError,
    DeepweatherError,
    "A stage produced a non-finite value; args are (message, stage, step, voxel or None)."
);

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("DeepweatherError", py.get_type::<DeepweatherError>())?;
    m.add("SceneError", py.get_type::<SceneError>())?;
    m.add("OutputError", py.get_type::<OutputError>())?;
    m.add("CheckpointError", py.get_type::<CheckpointError>())?;
    m.add("NumericalError", py.get_type::<NumericalError>())?;
    Ok(())
}

pub fn scene_err(e: deepweather_core::SceneError) -> PyErr {
    SceneError::new_err((e.to_string(), e.path.clone()))
}

pub fn output_err(e: deepweather_core::OutputError) -> PyErr {
    OutputError::new_err(e.to_string())
}

pub fn checkpoint_err(e: deepweather_core::CheckpointError) -> PyErr {
    CheckpointError::new_err(e.to_string())
}

pub fn numerical_err(e: &deepweather_core::NumericalError) -> PyErr {
    NumericalError::new_err((e.message(), e.stage, e.step, e.voxel))
}
