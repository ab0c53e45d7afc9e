//! `fresh._fresh`: the thin PyO3 layer over the Rust cores.
//!
//! Binding functions only borrow NumPy arrays (zero-copy), release the GIL around the
//! core call (`errors::detach`, which also turns a panic of the cores into
//! `fresh.FreshInternalError`), and move results into NumPy arrays without copying. All
//! checks and all logic live in the cores.

mod capture;
mod errors;
mod events;
mod geometry;
mod synth;
mod track;

use pyo3::prelude::*;

/// Panics in native code, without the GIL, with `message`: the test of the panic
/// mapping (a panic reaches Python as `fresh.FreshInternalError`, not as pyo3's
/// `PanicException`).
#[pyfunction]
fn _debug_panic(py: Python<'_>, message: String) -> errors::PyFreshResult<()> {
    errors::detach(py, move || -> () { panic!("{message}") })
}

#[pymodule]
fn _fresh(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(_debug_panic, m)?)?;
    capture::register(m)?;
    events::register(m)?;
    geometry::register(m)?;
    synth::register(m)?;
    track::register(m)?;
    Ok(())
}
