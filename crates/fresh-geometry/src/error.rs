//! The one error type of `fresh-geometry`.

/// Everything that can go wrong when calling into `fresh-geometry` with bad inputs.
///
/// Every message names the argument and the offending values, so that a binding can
/// forward it unchanged to its user (the Python layer raises it as a `ValueError`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    /// An argument holds a NaN or an infinite value.
    #[error("{argument}: element {index} is not finite ({value})")]
    NonFinite {
        /// Name of the argument.
        argument: &'static str,
        /// Flat index of the first bad element.
        index: usize,
        /// The bad value.
        value: f64,
    },
    /// Two arguments that must have the same length do not.
    #[error("{left} has {left_len} rows but {right} has {right_len}: they must match")]
    LengthMismatch {
        /// First argument.
        left: &'static str,
        /// Its length.
        left_len: usize,
        /// Second argument.
        right: &'static str,
        /// Its length.
        right_len: usize,
    },
    /// Fewer points than the solver needs.
    #[error("{argument}: {got} points given, at least {needed} are needed")]
    TooFewPoints {
        /// Name of the argument.
        argument: &'static str,
        /// Points given.
        got: usize,
        /// Points needed.
        needed: usize,
    },
    /// The intrinsic matrix cannot be inverted or is not an upper-triangular camera matrix.
    #[error("K is not a valid camera matrix: {reason}")]
    InvalidIntrinsics {
        /// Why.
        reason: String,
    },
    /// An option or argument is out of its domain.
    #[error("{argument} = {value}: {reason}")]
    InvalidArgument {
        /// Name of the argument.
        argument: &'static str,
        /// The value, formatted.
        value: String,
        /// Why it is refused.
        reason: String,
    },
}

/// Result alias of `fresh-geometry`.
pub type Result<T> = std::result::Result<T, GeometryError>;

/// Fails with [`GeometryError::NonFinite`] on the first NaN or infinite value.
pub(crate) fn check_finite<'a>(
    argument: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
) -> Result<()> {
    for (index, &value) in values.into_iter().enumerate() {
        if !value.is_finite() {
            return Err(GeometryError::NonFinite {
                argument,
                index,
                value,
            });
        }
    }
    Ok(())
}

/// Fails with [`GeometryError::LengthMismatch`] unless both lengths agree.
pub(crate) fn check_same_len(
    left: &'static str,
    left_len: usize,
    right: &'static str,
    right_len: usize,
) -> Result<()> {
    if left_len != right_len {
        return Err(GeometryError::LengthMismatch {
            left,
            left_len,
            right,
            right_len,
        });
    }
    Ok(())
}

/// Builds an [`GeometryError::InvalidArgument`].
pub(crate) fn invalid(
    argument: &'static str,
    value: impl ToString,
    reason: impl ToString,
) -> GeometryError {
    GeometryError::InvalidArgument {
        argument,
        value: value.to_string(),
        reason: reason.to_string(),
    }
}
