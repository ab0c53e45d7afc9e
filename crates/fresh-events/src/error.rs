//! The one error type of `fresh-events`.

use std::path::PathBuf;

/// Everything that can go wrong in `fresh-events`.
///
/// Messages carry the values that went wrong (offsets, indices, expected and actual
/// values) and end with the file they concern, so that a user can find the problem.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EventError {
    /// The operating system refused an operation on a file.
    #[error("I/O error: {source} (file: {})", path.display())]
    Io {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start like any supported event format.
    #[error("unknown event file format: {reason} (file: {})", path.display())]
    UnknownFormat {
        /// File concerned.
        path: PathBuf,
        /// What was seen instead.
        reason: String,
    },
    /// The file has no bytes at all.
    #[error("the file is empty (file: {})", path.display())]
    Empty {
        /// File concerned.
        path: PathBuf,
    },
    /// A binary file is malformed or truncated at a known byte offset.
    #[error("malformed {format} data at byte {offset}: {reason} (file: {})", path.display())]
    Malformed {
        /// Format name, e.g. `EVT3`.
        format: &'static str,
        /// Byte offset from the start of the file.
        offset: u64,
        /// What is wrong there.
        reason: String,
        /// File concerned.
        path: PathBuf,
    },
    /// A text file has a bad line.
    #[error("line {line}: {reason} (file: {})", path.display())]
    BadLine {
        /// 1-based line number.
        line: u64,
        /// What is wrong on that line.
        reason: String,
        /// File concerned.
        path: PathBuf,
    },
    /// An event lies outside the declared sensor.
    #[error(
        "event {index} at (x={x}, y={y}) lies outside the {width}x{height} sensor{}",
        location.as_ref().map(|l| format!(" ({l})")).unwrap_or_default()
    )]
    OutOfBounds {
        /// Index of the event in its stream.
        index: u64,
        /// Column of the event.
        x: u16,
        /// Row of the event.
        y: u16,
        /// Sensor width.
        width: u16,
        /// Sensor height.
        height: u16,
        /// Where the event came from (file and byte offset or line), if known.
        location: Option<String>,
    },
    /// Timestamps must not decrease where order matters.
    #[error(
        "event {index} has t = {t_us} us, earlier than the previous event's {previous_t_us} us{}",
        location.as_ref().map(|l| format!(" ({l})")).unwrap_or_default()
    )]
    Unsorted {
        /// Index of the event in its stream.
        index: u64,
        /// Its timestamp.
        t_us: i64,
        /// The previous event's timestamp.
        previous_t_us: i64,
        /// Where the event came from, if known.
        location: Option<String>,
    },
    /// A caller passed an argument that cannot be used.
    #[error("invalid argument `{name}`: {reason}")]
    InvalidArgument {
        /// Argument name as the user spells it.
        name: &'static str,
        /// Why it cannot be used.
        reason: String,
    },
}

impl EventError {
    /// Builds an [`EventError::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// Builds an [`EventError::InvalidArgument`].
    pub fn invalid(name: &'static str, reason: impl Into<String>) -> Self {
        Self::InvalidArgument {
            name,
            reason: reason.into(),
        }
    }

    /// Builds an [`EventError::Malformed`].
    pub fn malformed(
        format: &'static str,
        offset: u64,
        reason: impl Into<String>,
        path: impl Into<PathBuf>,
    ) -> Self {
        Self::Malformed {
            format,
            offset,
            reason: reason.into(),
            path: path.into(),
        }
    }
}

/// Result alias of `fresh-events`.
pub type Result<T, E = EventError> = std::result::Result<T, E>;
