//! The one error type of the capture path.

use std::time::Duration;

use crate::error::EventError;

/// Everything that can go wrong while capturing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CaptureError {
    /// A configuration value cannot be used.
    #[error("invalid capture setting `{name}`: {reason}")]
    InvalidConfig {
        /// Setting name as the user spells it.
        name: &'static str,
        /// Why it cannot be used.
        reason: String,
    },
    /// An event handed to `push_events` lies outside the sensor; nothing of that batch
    /// was pushed.
    #[error(
        "event {index} of the batch at (x={x}, y={y}) lies outside the {width}x{height} sensor; the batch was not pushed"
    )]
    OutOfBounds {
        /// Index of the event in its batch.
        index: usize,
        /// Column of the event.
        x: u16,
        /// Row of the event.
        y: u16,
        /// Sensor width.
        width: u16,
        /// Sensor height.
        height: u16,
    },
    /// An RGB frame's buffer does not match its declared shape.
    #[error("RGB frame at t = {t_us} us: {reason}")]
    InvalidRgb {
        /// The frame's timestamp.
        t_us: i64,
        /// What is wrong.
        reason: String,
    },
    /// Something was pushed after `close()`.
    #[error("the capture session is closed; nothing more can be pushed")]
    Closed,
    /// `push_events`/`push_rgb` on a session fed by its own source thread (replay,
    /// synthetic sensor).
    #[error(
        "this session is fed by its {source_kind} source; push_events/push_rgb are only for push sessions"
    )]
    NotPushSource {
        /// The source that feeds the session.
        source_kind: &'static str,
    },
    /// The consumer side is gone (worker stopped), so pushed events could never be read.
    #[error(
        "the capture consumer has stopped; {lost} events of this batch were counted as dropped"
    )]
    Disconnected {
        /// Events of the batch that were not accepted (counted in the drop counter).
        lost: u64,
    },
    /// A blocking push from the thread that collects the pairs, while the ring is full
    /// and the worker waits for that same thread to collect: waiting would never end.
    #[error(
        "push_events would wait forever: the event ring is full and the capture worker is \
         waiting for this thread to collect pairs (the pair queue is full); {accepted} of \
         {len} events were accepted. Collect pairs with next_pair (or push from another \
         thread), then push the remaining {}",
        len - accepted
    )]
    WouldDeadlock {
        /// Events of the batch that went into the ring (the rest were not taken: they are
        /// neither produced nor dropped, and can be pushed again).
        accepted: usize,
        /// Events in the batch.
        len: usize,
    },
    /// `next_pair` waited its whole timeout without a pair: call it again.
    #[error("no pair within {waited:?}")]
    Timeout {
        /// How long it waited.
        waited: Duration,
    },
    /// An event's time lies so far after the current window that absurdly many empty
    /// windows would have to be delivered (usually a wrong `t0_us` or a clock jump).
    #[error(
        "event at t = {t_us} us lies {windows} windows after the current window [{window_start_us}, {window_end_us}) us; at most {max} empty windows are delivered in a row (set t0_us near the first event or raise max_gap_windows)"
    )]
    ClockJump {
        /// The event's time.
        t_us: i64,
        /// Start of the current window.
        window_start_us: i64,
        /// End of the current window.
        window_end_us: i64,
        /// Windows that would be skipped.
        windows: u64,
        /// The configured limit.
        max: u64,
    },
    /// Building an event frame failed.
    #[error(transparent)]
    Event(#[from] EventError),
    /// A capture thread panicked; the panic stopped at the thread boundary.
    #[error("the capture {thread} thread panicked: {message}")]
    WorkerPanicked {
        /// Which thread (`worker`, `source`).
        thread: &'static str,
        /// The panic message.
        message: String,
    },
    /// The session stopped on an earlier error, reported once by `next_pair`.
    #[error("the capture session stopped on an earlier error: {reason}")]
    Stopped {
        /// The earlier error's message.
        reason: String,
    },
}

impl CaptureError {
    /// Builds a [`CaptureError::InvalidConfig`].
    pub fn config(name: &'static str, reason: impl Into<String>) -> Self {
        Self::InvalidConfig {
            name,
            reason: reason.into(),
        }
    }

    /// Whether this is a [`CaptureError::Timeout`] (wait again) rather than a failure.
    pub fn is_timeout(&self) -> bool {
        matches!(self, Self::Timeout { .. })
    }

    /// Converts a caught panic payload into [`CaptureError::WorkerPanicked`].
    pub(crate) fn from_panic(thread: &'static str, payload: Box<dyn std::any::Any + Send>) -> Self {
        let message = if let Some(s) = payload.downcast_ref::<&str>() {
            (*s).to_string()
        } else if let Some(s) = payload.downcast_ref::<String>() {
            s.clone()
        } else {
            "non-string panic payload".to_string()
        };
        Self::WorkerPanicked { thread, message }
    }
}

/// Result alias of the capture path.
pub type CaptureResult<T> = std::result::Result<T, CaptureError>;
