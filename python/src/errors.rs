//! The one place where engine and pipeline errors become Python exceptions.
//!
//! ```text
//!  IoError::Io (the OS refused)            -> FileNotFoundError / PermissionError / OSError
//!  IoError (any other: bad file content)    -> marus.FormatError   (a ValueError)
//!  ConfigError, CompareError, bad keyword   -> marus.ConfigError   (a ValueError)
//!  CompoundError (GPU, memory, no frames)   -> marus.CompoundError (a RuntimeError; config problems inside
//!                                              it stay marus.ConfigError)
//!  VisionError, PlanningError, Registration-/RobustFitError, CameraError -> marus.PipelineError (a ValueError)
//!  wrong dtype / shape of an argument        -> ValueError naming the argument (see `arrays`)
//! ```
//! The message is the engine's `Display`, unchanged, so Python users read what CLI users read.

use std::io::ErrorKind;

use marus_engine::compare::CompareError;
use marus_engine::compound::{
    CompoundError as EngineCompoundError, ConfigError as EngineConfigError, ReconstructionFileError,
};
use marus_engine::io::IoError;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyPermissionError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;

pyo3::create_exception!(
    marus,
    FormatError,
    PyValueError,
    "A sequence, volume or configuration file that cannot be read or written (the message names the file and the problem)."
);
pyo3::create_exception!(
    marus,
    ConfigError,
    PyValueError,
    "Compounding or comparison parameters that cannot run (the message names the parameter)."
);
pyo3::create_exception!(
    marus,
    CompoundError,
    PyRuntimeError,
    "Compounding failed: no GPU adapter for backend='gpu', a GPU error, a volume over the memory cap, no valid frame."
);
pyo3::create_exception!(
    marus,
    PipelineError,
    PyValueError,
    "The vision, planning, registration or calibration stage cannot run on the data given (the message says why)."
);

/// Every error the binding converts, so that each conversion is written once.
pub enum Error {
    /// File I/O (boxed: the engine's error enums are large, and errors are the rare path).
    Io(Box<IoError>),
    /// Compounding.
    Compound(Box<EngineCompoundError>),
    /// Parameters.
    Config(String),
    /// The pipeline.
    Pipeline(String),
}

impl From<IoError> for Error {
    fn from(e: IoError) -> Self {
        Self::Io(Box::new(e))
    }
}

impl From<EngineCompoundError> for Error {
    fn from(e: EngineCompoundError) -> Self {
        Self::Compound(Box::new(e))
    }
}

impl From<ReconstructionFileError> for Error {
    fn from(e: ReconstructionFileError) -> Self {
        match e {
            // The reading error keeps its own exception type; it already names the file.
            ReconstructionFileError::Read { source, .. } => Self::Io(source),
            other => {
                let mut message = other.to_string();
                if let Some(cause) = std::error::Error::source(&other) {
                    message = format!("{message}: {cause}");
                }
                Self::Config(message)
            }
        }
    }
}

impl From<EngineConfigError> for Error {
    fn from(e: EngineConfigError) -> Self {
        Self::Config(e.to_string())
    }
}

impl From<CompareError> for Error {
    fn from(e: CompareError) -> Self {
        Self::Config(e.to_string())
    }
}

impl From<marus_engine::GeometryError> for Error {
    fn from(e: marus_engine::GeometryError) -> Self {
        Self::Config(e.to_string())
    }
}

impl From<Error> for PyErr {
    fn from(e: Error) -> Self {
        match e {
            Error::Io(io) => match *io {
                IoError::Io { path, source } => {
                    let message = format!("{}: {source}", path.display());
                    match source.kind() {
                        ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
                        ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
                        _ => PyOSError::new_err(message),
                    }
                }
                other => FormatError::new_err(other.to_string()),
            },
            Error::Compound(compound) => match *compound {
                EngineCompoundError::Config(c) => ConfigError::new_err(c.to_string()),
                other => CompoundError::new_err(other.to_string()),
            },
            Error::Config(message) => ConfigError::new_err(message),
            Error::Pipeline(message) => PipelineError::new_err(message),
        }
    }
}

/// Converts any engine error at the boundary: `result.map_err(py_err)?`.
pub fn py_err(e: impl Into<Error>) -> PyErr {
    e.into().into()
}

/// A pipeline error (vision, planning, registration, calibration, camera) as `marus.PipelineError`.
pub fn pipeline_err(e: &impl std::fmt::Display) -> PyErr {
    Error::Pipeline(e.to_string()).into()
}

/// A bad keyword value as `marus.ConfigError`.
pub fn config_err(message: impl Into<String>) -> PyErr {
    Error::Config(message.into()).into()
}

/// Registers the exception types on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("FormatError", py.get_type::<FormatError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("CompoundError", py.get_type::<CompoundError>())?;
    m.add("PipelineError", py.get_type::<PipelineError>())?;
    Ok(())
}
