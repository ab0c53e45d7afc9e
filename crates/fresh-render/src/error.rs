//! The crate's error type.

use thiserror::Error;

/// Errors of `fresh-render`: invalid inputs, with the values that were wrong.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum RenderError {
    /// An image size that is zero or too large for 16-bit coordinates.
    #[error("image size {width}x{height} is invalid (each side must be in 1..=65535)")]
    BadSize { width: usize, height: usize },
    /// A buffer whose length does not match the image size.
    #[error("{what}: expected {expected} values, got {got}")]
    BufferLength {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A triangle refers to a vertex or material that does not exist.
    #[error("triangle {triangle}: {what} index {index} out of range (have {len})")]
    BadIndex {
        triangle: usize,
        what: &'static str,
        index: usize,
        len: usize,
    },
    /// A parameter outside its valid range.
    #[error("{name} = {value} is invalid: {reason}")]
    BadParameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    /// Frames fed to the event simulator out of time order.
    #[error("frame time {t_us} µs is not after the previous frame time {prev_t_us} µs")]
    TimeOrder { t_us: i64, prev_t_us: i64 },
    /// An unknown procedural target name.
    #[error("unknown target {0:?} (expected satty, cassini or soho)")]
    UnknownTarget(String),
    /// A user target (mesh, landmarks or wireframe) that cannot be rendered or labelled.
    #[error("target {name:?}: {reason}")]
    BadTarget { name: String, reason: String },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, RenderError>;

pub(crate) fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 || width > 65535 || height > 65535 {
        return Err(RenderError::BadSize { width, height });
    }
    Ok(())
}

pub(crate) fn check_param(
    name: &'static str,
    value: f64,
    ok: bool,
    reason: &'static str,
) -> Result<()> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(RenderError::BadParameter {
            name,
            value,
            reason,
        })
    }
}
