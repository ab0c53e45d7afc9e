//! `fresh-events`: the event-camera engine of fresh.
//!
//! - [`event`]: the in-memory event record (16 bytes, the layout of the NumPy dtype);
//! - [`io`]: streaming decoders and encoders of event files (EVT3, EVT2, DAT, AEDAT4,
//!   CSV, NPY/NPZ), format detection and `info`;
//! - [`frames`]: event frames per window on an external clock, in the modes of the FRESH
//!   paper, with an optional event → RGB affine warp;
//! - [`source`]: what frames are built from: a slice of events, or typed strided columns
//!   (any integer widths, any structured layout) converted block by block;
//! - [`cli`]: the `fresh-events` command line (also reachable from Python).

pub mod capture;
pub mod cli;
pub mod error;
pub mod event;
pub mod frames;
pub mod io;
mod mem;
pub mod output;
pub mod source;

pub use error::{EventError, Result};
pub use event::{Event, SensorSize, Trigger};
