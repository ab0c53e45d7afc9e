//! Bindings of `fresh-geometry`.

use pyo3::prelude::*;

/// Adds the geometry functions to the module.
pub fn register(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}
