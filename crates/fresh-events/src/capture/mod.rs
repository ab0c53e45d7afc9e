//! The real-time capture path: events and RGB frames in, `(τ_n, RGB frame, event frame)`
//! pairs out, as in the FRESH paper's capture rig ("Temporal synchronization").
//!
//! The paper's rig runs three threads: an RGB producer at 30 fps that keeps only the most
//! recent frame in a global slot, an event producer appending to a global event buffer,
//! and a consumer that every Δτ builds the event frame of `W_n = [τ_n − Δτ, τ_n)` and pairs
//! it with the RGB frame of τ_n. Here:
//!
//! - events go through a bounded lock-free SPSC [`ring`] (batch push and pop, explicit
//!   [`FullPolicy`]: block the producer or drop the newest with a counter);
//! - RGB frames from a live source go through a latest-value [`slot`] (triple buffer:
//!   the producer never waits, the consumer never sees a torn frame); a replay or
//!   synthetic source hands every frame over a small bounded queue instead (it waits,
//!   nothing is skipped). Either way each frame carries its place in the event stream
//!   (the events accepted before it), and the worker shows it to the windower exactly
//!   there, so which frame a window gets never depends on thread timing;
//! - a worker thread drains the ring on the frame clock, windows
//!   `[t0_us + n·window_us, t0_us + (n+1)·window_us)` (sensor clock), histograms each
//!   window with [`crate::frames::build`] (the one histogramming implementation) and
//!   hands [`Pair`]s to [`Session::next_pair`], which waits with a timeout.
//!
//! A window is complete when an event at or after its end has been popped (event time,
//! deterministic), or when the source is closed. Events earlier than the current window
//! are *late*: counted, and folded into the current window (their time clamped to its
//! start) or dropped, by [`LatePolicy`]. Nothing is lost silently:
//! [`Session::stats`] gives produced, consumed, dropped and late counts, exact
//! (`produced == consumed + dropped`) once the session has ended.
//!
//! Sources: the push API ([`Session::push`], then [`Session::push_events`] /
//! [`Session::push_rgb`] from a camera SDK callback), replay of recorded events
//! ([`Session::replay`]) at real-time pace or as fast as possible, and a seeded
//! [`SyntheticSensor`] used by tests and benches ([`Session::synthetic`]).
//!
//! The ring and the slot are hand-written atomics, model-checked with `loom`:
//!
//! ```text
//! RUSTFLAGS="--cfg loom" cargo test -p fresh-events --release --lib capture::
//! ```
//!
//! (use a separate `CARGO_TARGET_DIR` or expect a full rebuild when switching).

// `cfg(loom)` is set through RUSTFLAGS only, for the model checks above.
#![allow(unexpected_cfgs)]

pub mod error;
pub mod ring;
pub mod slot;
mod sync;

#[cfg(not(loom))]
pub mod record;
#[cfg(not(loom))]
mod session;
#[cfg(not(loom))]
mod source;
#[cfg(not(loom))]
mod window;

pub use error::{CaptureError, CaptureResult};
pub use ring::{FullPolicy, PushOutcome, RingCounters};
#[cfg(not(loom))]
pub use session::{CaptureStats, Pace, Pair, Pairs, Session, WindowStats};
#[cfg(not(loom))]
pub use source::SyntheticSensor;

use crate::event::SensorSize;
use crate::frames::{Affine2, DEFAULT_WINDOW_US, FrameMode};

/// What happens to an event earlier than the window being built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LatePolicy {
    /// Count it and bin it into the current window, its time clamped to the window start.
    #[default]
    FoldIntoNext,
    /// Count it and drop it.
    Drop,
}

/// One RGB frame, as a camera SDK hands it over: interleaved 8-bit pixels, row-major
/// `[row][column][channel]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbFrame {
    /// Exposure time stamp in microseconds on the sensor clock (the frame's τ).
    pub t_us: i64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Channels per pixel (1 grey, 3 RGB, 4 RGBA).
    pub channels: u32,
    /// `height · width · channels` bytes.
    pub data: Vec<u8>,
}

impl RgbFrame {
    /// Checks that the buffer matches the declared shape.
    pub fn validate(&self) -> CaptureResult<()> {
        let need = (self.width as u64) * (self.height as u64) * (self.channels as u64);
        if self.channels == 0 || self.width == 0 || self.height == 0 {
            return Err(CaptureError::InvalidRgb {
                t_us: self.t_us,
                reason: format!(
                    "shape {}x{}x{} has a zero dimension",
                    self.height, self.width, self.channels
                ),
            });
        }
        if need != self.data.len() as u64 {
            return Err(CaptureError::InvalidRgb {
                t_us: self.t_us,
                reason: format!(
                    "{} bytes for a {}x{}x{} frame, which needs {need}",
                    self.data.len(),
                    self.height,
                    self.width,
                    self.channels
                ),
            });
        }
        Ok(())
    }
}

/// Settings of a capture session.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureConfig {
    /// Event sensor size: pushed events outside it are rejected.
    pub sensor: SensorSize,
    /// Event-frame size; `None` = the sensor size (set it with a warp to the RGB size).
    pub frame_size: Option<SensorSize>,
    /// Pixel mode of the event frames.
    pub mode: FrameMode,
    /// Optional event → RGB affine warp applied before binning.
    pub warp: Option<Affine2>,
    /// Start of window 0 in microseconds on the sensor clock.
    pub t0_us: i64,
    /// Window length Δτ in microseconds.
    pub window_us: i64,
    /// Ring capacity in events (rounded up to a power of two). Memory stays bounded by
    /// this plus the events of one window.
    pub ring_capacity: usize,
    /// What a producer does when the ring is full.
    pub full_policy: FullPolicy,
    /// What happens to late events.
    pub late_policy: LatePolicy,
    /// Pairs built ahead of `next_pair` before the worker waits (≥ 1).
    pub pair_queue: usize,
    /// Most empty windows delivered in a row before an event far in the future is
    /// treated as a clock error ([`CaptureError::ClockJump`]).
    pub max_gap_windows: u64,
    /// Record the session to this MCAP file ([`record`]): accepted event packets, the
    /// RGB frames and event frames of the delivered pairs, and the window statistics.
    pub record: Option<std::path::PathBuf>,
}

impl CaptureConfig {
    /// Defaults for a sensor: `Count` frames of the sensor size, windows of one 30 fps
    /// frame period from t = 0, a ring of 2^22 events (64 MiB), blocking when full, late
    /// events folded, 4 pairs of look-ahead, at most 10^6 empty windows in a row, no
    /// recording.
    pub fn new(sensor: SensorSize) -> Self {
        Self {
            sensor,
            frame_size: None,
            mode: FrameMode::Count { wide: false },
            warp: None,
            t0_us: 0,
            window_us: DEFAULT_WINDOW_US,
            ring_capacity: 1 << 22,
            full_policy: FullPolicy::Block,
            late_policy: LatePolicy::FoldIntoNext,
            pair_queue: 4,
            max_gap_windows: 1_000_000,
            record: None,
        }
    }

    /// Checks every setting.
    pub fn validate(&self) -> CaptureResult<()> {
        if self.sensor.width == 0 || self.sensor.height == 0 {
            return Err(CaptureError::config(
                "sensor",
                format!(
                    "size must be positive, got {}x{}",
                    self.sensor.width, self.sensor.height
                ),
            ));
        }
        if let Some(f) = self.frame_size
            && (f.width == 0 || f.height == 0)
        {
            return Err(CaptureError::config(
                "frame_size",
                format!("must be positive, got {}x{}", f.width, f.height),
            ));
        }
        if self.window_us <= 0 {
            return Err(CaptureError::config(
                "window_us",
                format!("must be positive, got {}", self.window_us),
            ));
        }
        if self.ring_capacity == 0 || self.ring_capacity > (1 << 31) {
            return Err(CaptureError::config(
                "ring_capacity",
                format!(
                    "must be between 1 and 2^31 events, got {}",
                    self.ring_capacity
                ),
            ));
        }
        if self.pair_queue == 0 {
            return Err(CaptureError::config("pair_queue", "must be at least 1"));
        }
        if self.warp.is_none()
            && let Some(f) = self.frame_size
            && (f.width < self.sensor.width || f.height < self.sensor.height)
        {
            return Err(CaptureError::config(
                "frame_size",
                format!(
                    "{}x{} is smaller than the {}x{} sensor and no warp maps events into it",
                    f.width, f.height, self.sensor.width, self.sensor.height
                ),
            ));
        }
        Ok(())
    }

    /// The event-frame size.
    pub fn frame_size(&self) -> SensorSize {
        self.frame_size.unwrap_or(self.sensor)
    }
}
