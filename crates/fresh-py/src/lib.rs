//! `fresh._fresh`: the thin PyO3 layer over the Rust cores.
//!
//! Binding functions only borrow NumPy arrays (zero-copy), release the GIL around the
//! core call (`py.detach`), and move results into NumPy arrays without copying. All
//! checks and all logic live in the cores.

mod capture;
mod errors;
mod events;
mod geometry;
mod synth;

use pyo3::prelude::*;

#[pymodule]
fn _fresh(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    capture::register(m)?;
    events::register(m)?;
    geometry::register(m)?;
    synth::register(m)?;
    Ok(())
}
