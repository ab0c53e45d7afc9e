//! Mapping of the cores' errors onto the Python exception hierarchy of `fresh.exceptions`.

use pyo3::exceptions::{PyFileNotFoundError, PyIsADirectoryError, PyOSError, PyPermissionError};
use pyo3::marker::Ungil;
use pyo3::{PyErr, Python};

pyo3::import_exception!(fresh.exceptions, EventFileError);
pyo3::import_exception!(fresh.exceptions, FreshInternalError);
pyo3::import_exception!(fresh.exceptions, FreshValueError);
pyo3::import_exception!(fresh.exceptions, FreshError);

/// A core error on its way to Python (a local newtype: the orphan rule forbids
/// `impl From<EventError> for PyErr` here).
#[derive(Debug)]
pub struct PyFreshError(pub PyErr);

impl From<PyFreshError> for PyErr {
    fn from(e: PyFreshError) -> Self {
        e.0
    }
}

impl From<PyErr> for PyFreshError {
    fn from(e: PyErr) -> Self {
        Self(e)
    }
}

impl From<fresh_events::EventError> for PyFreshError {
    fn from(e: fresh_events::EventError) -> Self {
        use fresh_events::EventError as E;
        let msg = e.to_string();
        Self(match &e {
            E::Io { source, .. } => match source.kind() {
                std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(msg),
                std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(msg),
                std::io::ErrorKind::IsADirectory => PyIsADirectoryError::new_err(msg),
                _ => PyOSError::new_err(msg),
            },
            E::InvalidArgument { .. } => FreshValueError::new_err(msg),
            E::OutOfBounds { location: None, .. } | E::Unsorted { location: None, .. } => {
                FreshValueError::new_err(msg)
            }
            _ => EventFileError::new_err(msg),
        })
    }
}

/// Result alias of the binding functions.
pub type PyFreshResult<T> = Result<T, PyFreshError>;

impl From<std::convert::Infallible> for PyFreshError {
    fn from(e: std::convert::Infallible) -> Self {
        match e {}
    }
}

impl From<numpy::NotContiguousError> for PyFreshError {
    fn from(e: numpy::NotContiguousError) -> Self {
        Self(FreshValueError::new_err(format!(
            "{e}: pass a C-contiguous array (np.ascontiguousarray)"
        )))
    }
}

impl From<fresh_geometry::GeometryError> for PyFreshError {
    fn from(e: fresh_geometry::GeometryError) -> Self {
        // Every geometry error is a bad argument: a `ValueError` naming it.
        Self(FreshValueError::new_err(e.to_string()))
    }
}

/// `py.detach(f)` (the core call without the GIL) that turns a panic of `f`, a bug in
/// the cores, into `fresh.FreshInternalError` (a `fresh.FreshError`) carrying the panic
/// message, instead of pyo3's `PanicException`, which derives from `BaseException`
/// and escapes `except Exception` and `except fresh.FreshError` alike.
pub fn detach<T, F>(py: Python<'_>, f: F) -> PyFreshResult<T>
where
    F: Ungil + Send + FnOnce() -> T,
    T: Ungil + Send,
{
    py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)))
        .map_err(|payload| {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".to_string());
            PyFreshError(FreshInternalError::new_err(format!(
                "internal error in fresh's native code (please report it): {what}"
            )))
        })
}
