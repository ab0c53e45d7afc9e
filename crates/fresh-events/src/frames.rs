//! Event frames: one image per time window, windows on an external clock.
//!
//! Windows are never anchored to the first event of a stream. They come either from a
//! regular clock, window `n` = `[t0_us + n·window_us, t0_us + (n+1)·window_us)`, or from
//! a list of frame times τ_n (for example a FRESH `timestamps.txt` or the RGB camera's
//! exposure times), window `n` = `[τ_n − window_us, τ_n)` as in the FRESH paper's
//! W_n = [τ_n − Δτ, τ_n).
//!
//! Modes ([`FrameMode`]):
//! - `Count`: events per pixel, both polarities together (u16 saturating, or u32);
//! - `Fresh`: the 8-bit frames of the FRESH dataset: grey 127 background and, for a pixel
//!   with `n_on` ON and `n_off` OFF events, `clamp(127 + contrast·(n_on − n_off), 0, 255)`;
//! - `Folded`: the paper's IgnorePolarity, `clamp(127 + contrast·|n_on − n_off|, 127, 255)`,
//!   which equals `|v − 127| + 127` of the `Fresh` value `v` wherever that is not clamped;
//! - `Normalized`: counts as f32 in [0, 1], divided by the frame's maximum or clipped at a
//!   percentile of the frame's non-zero counts;
//! - `Polarity`: two u16 channels, OFF counts then ON counts.
//!
//! An optional [`Affine2`] warp (event → RGB alignment) moves each event before binning;
//! events that land outside the frame are counted in [`Frames::dropped_outside`].
//! Frames of different windows are independent and are built in parallel.

use rayon::prelude::*;

use crate::error::{EventError, Result};
use crate::event::Event;
use crate::mem::zeroed;
use crate::source::{BLOCK, EventSource, IndexOut};

/// Default window: one RGB frame period at 30 fps, in microseconds.
pub const DEFAULT_WINDOW_US: i64 = 33_333;

/// Default contrast step of the `Fresh` and `Folded` modes: one net event saturates.
pub const DEFAULT_CONTRAST: u8 = 127;

/// The grey level of a pixel without events in the 8-bit modes.
pub const GREY: u8 = 127;

/// How the frame clock is given.
#[derive(Clone, Debug, PartialEq)]
pub enum Windows {
    /// Window `n` = `[t0_us + n·window_us, t0_us + (n+1)·window_us)` for `n < count`.
    /// `count = None` covers the stream up to its last event.
    Regular {
        /// Start of window 0 in microseconds.
        t0_us: i64,
        /// Window length in microseconds.
        window_us: i64,
        /// Number of windows, or `None` for as many as the events need.
        count: Option<usize>,
    },
    /// Window `n` = `[ends_us[n] − window_us, ends_us[n])`: frame times of another camera.
    EndTimes {
        /// Frame times in microseconds (non-decreasing).
        ends_us: Vec<i64>,
        /// Window length in microseconds.
        window_us: i64,
    },
}

impl Windows {
    /// The `(start, end)` microsecond bounds of every window, validated.
    pub fn bounds(&self, events: &[Event]) -> Result<Vec<(i64, i64)>> {
        self.bounds_to(events.last().map(|e| e.t_us))
    }

    /// [`Windows::bounds`] of a stream whose last event is at `last_t_us`.
    pub fn bounds_to(&self, last_t_us: Option<i64>) -> Result<Vec<(i64, i64)>> {
        match self {
            Windows::Regular {
                t0_us,
                window_us,
                count,
            } => {
                check_window(*window_us)?;
                let n = match count {
                    Some(n) => *n,
                    None => match last_t_us {
                        Some(last) if last >= *t0_us => {
                            let span = (last - t0_us) as u128 + 1;
                            span.div_ceil(*window_us as u128) as usize
                        }
                        _ => 0,
                    },
                };
                if n > 10_000_000 {
                    return Err(EventError::invalid(
                        "window_us",
                        format!(
                            "{n} windows of {window_us} us would be needed; pass fewer windows or a longer window"
                        ),
                    ));
                }
                Ok((0..n as i64)
                    .map(|i| {
                        let s = t0_us + i * window_us;
                        (s, s + window_us)
                    })
                    .collect())
            }
            Windows::EndTimes { ends_us, window_us } => {
                check_window(*window_us)?;
                if let Some(i) = ends_us.windows(2).position(|w| w[1] < w[0]) {
                    return Err(EventError::invalid(
                        "timestamps",
                        format!(
                            "frame times must not decrease: entry {} is {} us after {} us",
                            i + 1,
                            ends_us[i + 1],
                            ends_us[i]
                        ),
                    ));
                }
                Ok(ends_us.iter().map(|&e| (e - window_us, e)).collect())
            }
        }
    }
}

fn check_window(window_us: i64) -> Result<()> {
    if window_us <= 0 {
        return Err(EventError::invalid(
            "window_us",
            format!("must be positive, got {window_us}"),
        ));
    }
    Ok(())
}

/// How [`FrameMode::Normalized`] scales counts to [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Normalization {
    /// Divide by the frame's largest count.
    Max,
    /// Clip at this percentile (0 < p ≤ 100) of the frame's non-zero counts, then divide.
    Percentile(f64),
}

/// What a frame's pixels hold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameMode {
    /// Event counts, u16 saturating (`wide = false`) or u32.
    Count {
        /// Use u32 counters.
        wide: bool,
    },
    /// FRESH 8-bit frames: 127 background, ON brighter, OFF darker.
    Fresh {
        /// Grey-level step per net event.
        contrast: u8,
    },
    /// IgnorePolarity 8-bit frames: both polarities brighter than 127.
    Folded {
        /// Grey-level step per net event.
        contrast: u8,
    },
    /// f32 counts scaled to [0, 1].
    Normalized(Normalization),
    /// Two u16 channels: OFF counts, ON counts.
    Polarity,
}

impl FrameMode {
    /// Bytes of one pixel of a frame of this mode (all channels).
    pub fn bytes_per_pixel(&self) -> usize {
        match self {
            FrameMode::Count { wide: false } => 2,
            FrameMode::Count { wide: true } => 4,
            FrameMode::Fresh { .. } | FrameMode::Folded { .. } => 1,
            FrameMode::Normalized(_) => 4,
            FrameMode::Polarity => 4,
        }
    }

    /// Parses a mode name (`count`, `count32`, `fresh`, `folded`, `normalized`, `polarity`).
    pub fn from_name(name: &str, contrast: u8, percentile: Option<f64>) -> Result<Self> {
        Ok(match name {
            "count" => FrameMode::Count { wide: false },
            "count32" => FrameMode::Count { wide: true },
            "fresh" => FrameMode::Fresh { contrast },
            "folded" => FrameMode::Folded { contrast },
            "normalized" => FrameMode::Normalized(match percentile {
                Some(p) => Normalization::Percentile(p),
                None => Normalization::Max,
            }),
            "polarity" => FrameMode::Polarity,
            other => {
                return Err(EventError::invalid(
                    "mode",
                    format!(
                        "unknown frame mode {other:?}; expected count, count32, fresh, folded, normalized or polarity"
                    ),
                ));
            }
        })
    }

    /// Whether the mode tells ON from OFF events.
    pub const fn uses_polarity(self) -> bool {
        matches!(
            self,
            FrameMode::Fresh { .. } | FrameMode::Folded { .. } | FrameMode::Polarity
        )
    }

    /// Channels per frame.
    pub const fn channels(self) -> usize {
        match self {
            FrameMode::Polarity => 2,
            _ => 1,
        }
    }
}

/// A 2×3 affine map of event pixel coordinates: `x' = a·x + b·y + c`, `y' = d·x + e·y + f`.
///
/// It maps event-camera pixels to RGB-camera pixels (the paper's alignment warp, the
/// matrix OpenCV's `warpAffine` takes). Event `(x, y)` is the pixel centre; the warped
/// position is rounded to the nearest pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine2 {
    /// Row-major `[a, b, c, d, e, f]`.
    pub m: [f64; 6],
}

impl Affine2 {
    /// The identity map.
    pub const IDENTITY: Affine2 = Affine2 {
        m: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    };

    /// Builds a warp, rejecting non-finite or singular matrices.
    pub fn new(m: [f64; 6]) -> Result<Self> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(EventError::invalid(
                "warp",
                format!("entries must be finite, got {m:?}"),
            ));
        }
        let det = m[0] * m[4] - m[1] * m[3];
        if det.abs() < 1e-12 {
            return Err(EventError::invalid(
                "warp",
                format!("the 2x2 part is singular (determinant {det:e})"),
            ));
        }
        Ok(Self { m })
    }

    /// Applies the map to a point.
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.m;
        (m[0] * x + m[1] * y + m[2], m[3] * x + m[4] * y + m[5])
    }
}

/// Everything [`build`] needs besides the events.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameSpec {
    /// Frame width in pixels.
    pub width: u16,
    /// Frame height in pixels.
    pub height: u16,
    /// The windows.
    pub windows: Windows,
    /// The pixel mode.
    pub mode: FrameMode,
    /// Optional event → frame warp.
    pub warp: Option<Affine2>,
}

/// Pixel storage of a frame stack, row-major `[frame][channel][row][column]`.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameData {
    /// 8-bit frames (`Fresh`, `Folded`).
    U8(Vec<u8>),
    /// 16-bit counts (`Count`, `Polarity`).
    U16(Vec<u16>),
    /// 32-bit counts (`Count { wide: true }`).
    U32(Vec<u32>),
    /// Normalised floats.
    F32(Vec<f32>),
}

/// A stack of event frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// Pixels.
    pub data: FrameData,
    /// Number of frames.
    pub count: usize,
    /// Channels per frame.
    pub channels: usize,
    /// Rows per frame.
    pub height: usize,
    /// Columns per frame.
    pub width: usize,
    /// Window bounds `(start_us, end_us)` of each frame.
    pub windows_us: Vec<(i64, i64)>,
    /// Events that fell in each window (before any warp dropped some).
    pub events_per_frame: Vec<u64>,
    /// Events moved outside the frame by the warp, summed over all frames.
    pub dropped_outside: u64,
}

/// Checks, in index order, that every value fits its field, that events are sorted by
/// time and, without a warp, inside the frame; the error names the first offender.
fn validate<S: EventSource + ?Sized>(src: &S, width: u16, height: u16, warp: bool) -> Result<()> {
    let mut prev = i64::MIN;
    let mut start = 0;
    while start < src.len() {
        let end = (start + BLOCK).min(src.len());
        let mut found = Ok(());
        src.for_blocks((start, end), false, |block, unfit| {
            for (k, e) in block.iter().enumerate() {
                let i = start + k;
                if unfit && let Err(err) = src.check(i) {
                    found = Err(err);
                    return;
                }
                if e.t_us < prev {
                    found = Err(EventError::Unsorted {
                        index: i as u64,
                        t_us: e.t_us,
                        previous_t_us: prev,
                        location: None,
                    });
                    return;
                }
                prev = e.t_us;
                if !warp && (e.x >= width || e.y >= height) {
                    found = Err(EventError::OutOfBounds {
                        index: i as u64,
                        x: e.x,
                        y: e.y,
                        width,
                        height,
                        location: None,
                    });
                    return;
                }
            }
        });
        found?;
        start = end;
    }
    Ok(())
}

/// The first index in `lo..src.len()` whose time is not before `t` (time-sorted events).
fn first_at_or_after<S: EventSource + ?Sized>(src: &S, mut lo: usize, t: i64) -> usize {
    let mut hi = src.len();
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if src.t_us(mid) < t {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The events of each window, as index ranges into a sorted source.
fn window_ranges<S: EventSource + ?Sized>(src: &S, bounds: &[(i64, i64)]) -> Vec<(usize, usize)> {
    bounds
        .iter()
        .map(|&(s, e)| {
            let a = first_at_or_after(src, 0, s);
            let b = first_at_or_after(src, a, e).max(a);
            (a, b)
        })
        .collect()
}

/// Destination pixel index of every source pixel under a warp, `u32::MAX` if outside.
struct WarpTable {
    src_width: usize,
    src_height: usize,
    dest: Vec<u32>,
}

impl WarpTable {
    fn new(warp: &Affine2, src_width: usize, src_height: usize, width: u16, height: u16) -> Self {
        let mut dest = vec![u32::MAX; src_width * src_height];
        for y in 0..src_height {
            for x in 0..src_width {
                let (u, v) = warp.apply(x as f64, y as f64);
                let (u, v) = (u.round(), v.round());
                if u >= 0.0 && v >= 0.0 && u < width as f64 && v < height as f64 {
                    dest[y * src_width + x] = (v as u32) * width as u32 + u as u32;
                }
            }
        }
        Self {
            src_width,
            src_height,
            dest,
        }
    }

    /// The destination of `e`; `None` if `e` lies outside the table's source area.
    #[inline]
    fn map(&self, e: &Event) -> Option<u32> {
        let (x, y) = (e.x as usize, e.y as usize);
        if x < self.src_width && y < self.src_height {
            self.dest.get(y * self.src_width + x).copied()
        } else {
            None
        }
    }
}

/// Turns events into pixel indices (row-major `y·w + x`, or the warp table's destination
/// with `u32::MAX` outside the frame), checking the stream on the way.
struct Indexer<'a> {
    w: u32,
    h: u32,
    table: Option<&'a WarpTable>,
    /// Whether the binning reads the events' polarity.
    polarity: bool,
}

impl Indexer<'_> {
    /// Calls `bin(indices, events)` on consecutive blocks of the events `a..b` and
    /// returns the checks that failed ([`UNSORTED`]: an event earlier than the one before
    /// it, also across `a`; [`OUTSIDE`]: without a warp, an event outside the frame;
    /// [`UNFIT`]: a value that does not fit its field). An event outside the frame gets an
    /// index inside it, so binning stays in bounds; the caller then reports the error and
    /// discards the result. `bin` may read only the polarity of the events.
    #[inline]
    fn for_blocks<S: EventSource + ?Sized>(
        &self,
        src: &S,
        (a, b): (usize, usize),
        mut bin: impl FnMut(&[u32], &[Event]),
    ) -> u8 {
        let mut idx = [0u32; BLOCK];
        let mut prev_t = match a.checked_sub(1) {
            Some(i) if i < src.len() => src.t_us(i),
            _ => i64::MIN,
        };
        let mut faults = 0;
        if self.table.is_none() && src.indexes_directly() {
            // The source reads its events straight into indices (and polarities): the
            // block handed to `bin` then holds only `p`, all that binning reads.
            let mut buf = [Event::default(); BLOCK];
            let mut i = a;
            while i < b {
                let n = (b - i).min(BLOCK);
                let out = IndexOut {
                    idx: &mut idx[..n],
                    block: &mut buf[..n],
                };
                let c = src.index_block(i, prev_t, (self.w, self.h), out, self.polarity);
                faults |= (c.unsorted as u8 * UNSORTED)
                    | (c.outside as u8 * OUTSIDE)
                    | (c.unfit as u8 * UNFIT);
                prev_t = c.last_t;
                bin(&idx[..n], &buf[..n]);
                i += n;
            }
            return faults;
        }
        src.for_blocks((a, b), self.polarity, |block, unfit| {
            let idx = &mut idx[..block.len()];
            faults |= match self.table {
                None => index_direct(block, prev_t, self.w, self.h, idx),
                Some(t) => index_warped(block, prev_t, t, idx),
            };
            faults |= unfit as u8 * UNFIT;
            if let Some(last) = block.last() {
                prev_t = last.t_us;
            }
            bin(idx, block);
        });
        faults
    }
}

/// A check of [`Indexer::for_blocks`] failed: an event earlier than the one before it.
const UNSORTED: u8 = 1;
/// A check of [`Indexer::for_blocks`] failed: an event outside the frame (no warp).
const OUTSIDE: u8 = 2;
/// A check of [`Indexer::for_blocks`] failed: a value that does not fit its field.
const UNFIT: u8 = 4;

/// Indices of events without a warp, and the checks that failed.
/// Written as flat loops without early exits so that they vectorise (AVX2 where the CPU
/// has it: measured 1.5× faster binning than SSE2 on a stream of random events).
#[inline]
fn index_direct(events: &[Event], prev_t: i64, w: u32, h: u32, idx: &mut [u32]) -> u8 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, the only requirement of `index_direct_avx2`.
            return unsafe { index_direct_avx2(events, prev_t, w, h, idx) };
        }
    }
    index_direct_body(events, prev_t, w, h, idx)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn index_direct_avx2(events: &[Event], prev_t: i64, w: u32, h: u32, idx: &mut [u32]) -> u8 {
    index_direct_body(events, prev_t, w, h, idx)
}

#[inline(always)]
fn index_direct_body(events: &[Event], prev_t: i64, w: u32, h: u32, idx: &mut [u32]) -> u8 {
    let last = (w * h).saturating_sub(1);
    let unsorted = unsorted(events, prev_t);
    let mut outside = 0u8;
    for (o, e) in idx.iter_mut().zip(events) {
        let (x, y) = (e.x as u32, e.y as u32);
        outside |= ((x >= w) | (y >= h)) as u8;
        *o = (y * w + x).min(last);
    }
    (unsorted * UNSORTED) | (outside * OUTSIDE)
}

/// Indices of events through a warp table, and the checks that failed ([`OUTSIDE`]
/// here: outside the table's source area, the sensor).
#[inline]
fn index_warped(events: &[Event], prev_t: i64, table: &WarpTable, idx: &mut [u32]) -> u8 {
    let mut outside = 0u8;
    for (o, e) in idx.iter_mut().zip(events) {
        let d = table.map(e);
        outside |= d.is_none() as u8;
        *o = d.unwrap_or(u32::MAX);
    }
    (unsorted(events, prev_t) * UNSORTED) | (outside * OUTSIDE)
}

/// 1 if an event is earlier than the one before it (the first against `prev_t`), else 0;
/// a flat loop without an early exit, so that it vectorises.
#[inline(always)]
fn unsorted(events: &[Event], prev_t: i64) -> u8 {
    let mut unsorted = match events.first() {
        Some(e) => (e.t_us < prev_t) as u8,
        None => 0,
    };
    for pair in events.windows(2) {
        unsorted |= (pair[1].t_us < pair[0].t_us) as u8;
    }
    unsorted
}

/// The checks of [`validate`] on the events that no window covers (before, between and
/// after the windows), by an indexing pass without binning; the windows' own events are
/// checked while they are binned.
fn validate_outside<S: EventSource + ?Sized>(
    src: &S,
    ranges: &[(usize, usize)],
    ix: &Indexer,
) -> bool {
    let mut covered: Vec<(usize, usize)> = ranges.iter().copied().filter(|r| r.0 < r.1).collect();
    covered.sort_unstable();
    let mut faults = 0;
    let mut at = 0;
    for &(a, b) in covered
        .iter()
        .chain(std::iter::once(&(src.len(), src.len())))
    {
        if a > at {
            // Events at..a, the first checked against the one before it.
            faults |= ix.for_blocks(src, (at, a), |_, _| {});
        }
        at = at.max(b);
    }
    faults == 0
}

/// Rejects an empty frame size or a percentile outside (0, 100].
fn check_spec(width: u16, height: u16, mode: FrameMode) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(EventError::invalid(
            "size",
            format!("frame size must be positive, got {width}x{height}"),
        ));
    }
    if let FrameMode::Normalized(Normalization::Percentile(p)) = mode
        && !(p > 0.0 && p <= 100.0)
    {
        return Err(EventError::invalid(
            "percentile",
            format!("must be in (0, 100], got {p}"),
        ));
    }
    Ok(())
}

/// Builds one frame per window.
pub fn build(events: &[Event], spec: &FrameSpec) -> Result<Frames> {
    build_from(events, spec)
}

/// Builds one frame per window from any [`EventSource`]: a slice of [`Event`]s (read in
/// place) or [`crate::source::Columns`] of any integer types and strides (converted block
/// by block while binning), with identical results.
pub fn build_from<S: EventSource + ?Sized>(events: &S, spec: &FrameSpec) -> Result<Frames> {
    check_spec(spec.width, spec.height, spec.mode)?;
    // The stream checks (values that fit, time order, and coordinates inside the frame
    // when there is no warp) ride along with the binning instead of costing a pass of
    // their own: the events of each window are checked as they are indexed, the events
    // outside every window by an indexing pass here. The exact error comes from
    // `validate`, run only if a check failed.
    let last_t = events.len().checked_sub(1).map(|i| events.t_us(i));
    let bounds = spec.windows.bounds_to(last_t)?;
    let ranges = window_ranges(events, &bounds);
    let (w, h) = (spec.width as usize, spec.height as usize);
    let pixels = w * h;
    let channels = spec.mode.channels();
    let plane = pixels * channels;
    let table = spec.warp.map(|warp| {
        let (mut mx, mut my) = (0u16, 0u16);
        events.for_blocks((0, events.len()), false, |block, _| {
            for e in block {
                mx = mx.max(e.x);
                my = my.max(e.y);
            }
        });
        WarpTable::new(
            &warp,
            mx as usize + 1,
            my as usize + 1,
            spec.width,
            spec.height,
        )
    });
    let table = table.as_ref();
    let ix = Indexer {
        w: spec.width as u32,
        h: spec.height as u32,
        table,
        polarity: spec.mode.uses_polarity(),
    };
    let ix = &ix;
    let outside_clean = validate_outside(events, &ranges, ix);
    let n = bounds.len();
    let events_per_frame: Vec<u64> = ranges.iter().map(|&(a, b)| (b - a) as u64).collect();

    let binned: Binned;
    let data = match spec.mode {
        FrameMode::Count { wide: false } => {
            let mut out = zeroed::<u16>(n * plane);
            binned = par_frames(&mut out, plane, &ranges, |frame, r| {
                count(events, r, ix, frame)
            });
            FrameData::U16(out)
        }
        FrameMode::Count { wide: true } => {
            let mut out = zeroed::<u32>(n * plane);
            binned = par_frames(&mut out, plane, &ranges, |frame, r| {
                count(events, r, ix, frame)
            });
            FrameData::U32(out)
        }
        FrameMode::Polarity => {
            let mut out = zeroed::<u16>(n * plane);
            binned = par_frames(&mut out, plane, &ranges, |frame, r| {
                polarity_u16(events, r, ix, frame, pixels)
            });
            FrameData::U16(out)
        }
        FrameMode::Fresh { contrast } | FrameMode::Folded { contrast } => {
            let folded = matches!(spec.mode, FrameMode::Folded { .. });
            let step = contrast as i32;
            let mut out = vec![GREY; n * plane];
            binned = par_frames_scratch(&mut out, plane, &ranges, pixels, |frame, r, scratch| {
                let d = scratch.accumulate_net(events, r, ix);
                scratch.write_net(frame, folded, step);
                scratch.reset();
                d
            });
            FrameData::U8(out)
        }
        FrameMode::Normalized(norm) => {
            let mut out = zeroed::<f32>(n * plane);
            binned = par_frames_scratch(&mut out, plane, &ranges, pixels, |frame, r, scratch| {
                let d = scratch.accumulate_counts(events, r, ix);
                normalize(scratch, frame, norm);
                scratch.reset();
                d
            });
            FrameData::F32(out)
        }
    };
    if binned.faults != 0 || !outside_clean {
        validate(events, spec.width, spec.height, spec.warp.is_some())?;
    }
    Ok(Frames {
        data,
        count: n,
        channels,
        height: h,
        width: w,
        windows_us: bounds,
        events_per_frame,
        dropped_outside: binned.dropped,
    })
}

/// One frame built from events fed in batches, in any order: the streaming form of
/// [`build`] for one window, with the same pixel rules and the same binning code. The
/// capture consumer feeds each window's events as they leave the ring, so that a window
/// is never buffered nor sorted.
pub struct Accumulator {
    width: u16,
    height: u16,
    mode: FrameMode,
    table: Option<WarpTable>,
    acc: Acc,
    events: u64,
    dropped: u64,
}

/// What an [`Accumulator`] adds into: the output plane itself, or a [`Scratch`] that is
/// turned into the frame at the end.
enum Acc {
    Count16(Vec<u16>),
    Count32(Vec<u32>),
    Polarity(Vec<u16>),
    Net {
        scratch: Box<Scratch>,
        folded: bool,
        step: i32,
    },
    Counts {
        scratch: Box<Scratch>,
        norm: Normalization,
    },
}

impl std::fmt::Debug for Accumulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Accumulator")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("mode", &self.mode)
            .field("events", &self.events)
            .finish_non_exhaustive()
    }
}

impl Accumulator {
    /// An empty frame of `width × height` pixels in `mode`. With a warp, events come
    /// from a sensor of `sensor` size (their coordinates must lie inside it).
    pub fn new(
        width: u16,
        height: u16,
        mode: FrameMode,
        warp: Option<Affine2>,
        sensor: crate::event::SensorSize,
    ) -> Result<Self> {
        check_spec(width, height, mode)?;
        let table = warp.map(|warp| {
            WarpTable::new(
                &warp,
                sensor.width as usize,
                sensor.height as usize,
                width,
                height,
            )
        });
        let mut a = Self {
            width,
            height,
            mode,
            table,
            acc: Acc::Count16(Vec::new()),
            events: 0,
            dropped: 0,
        };
        a.acc = a.fresh_acc();
        Ok(a)
    }

    fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    fn fresh_acc(&self) -> Acc {
        let pixels = self.pixels();
        let scratch = || Box::new(Scratch::new(pixels));
        match self.mode {
            FrameMode::Count { wide: false } => Acc::Count16(zeroed(pixels)),
            FrameMode::Count { wide: true } => Acc::Count32(zeroed(pixels)),
            FrameMode::Polarity => Acc::Polarity(zeroed(2 * pixels)),
            FrameMode::Fresh { contrast } | FrameMode::Folded { contrast } => Acc::Net {
                scratch: scratch(),
                folded: matches!(self.mode, FrameMode::Folded { .. }),
                step: contrast as i32,
            },
            FrameMode::Normalized(norm) => Acc::Counts {
                scratch: scratch(),
                norm,
            },
        }
    }

    /// Events added since the last [`Accumulator::finish`].
    pub fn events(&self) -> u64 {
        self.events
    }

    /// Bins `events` (in any order). An event outside the frame (without a warp) or,
    /// with a warp, outside the sensor is an error that names it; the frame under
    /// construction is then wrong and must be discarded (the capture session ends).
    pub fn add(&mut self, events: &[Event]) -> Result<()> {
        let ix = Indexer {
            w: self.width as u32,
            h: self.height as u32,
            table: self.table.as_ref(),
            polarity: self.mode.uses_polarity(),
        };
        let all = (0, events.len());
        let pixels = self.pixels();
        let binned = match &mut self.acc {
            Acc::Count16(frame) => count(events, all, &ix, frame),
            Acc::Count32(frame) => count(events, all, &ix, frame),
            Acc::Polarity(frame) => polarity_u16(events, all, &ix, frame, pixels),
            Acc::Net { scratch, .. } => scratch.accumulate_net(events, all, &ix),
            Acc::Counts { scratch, .. } => scratch.accumulate_counts(events, all, &ix),
        };
        if binned.faults & OUTSIDE != 0 {
            // Name the first offender (the binned counts are discarded with the frame):
            // outside the sensor with a warp, outside the frame without one.
            let (width, height) = match &self.table {
                Some(t) => (t.src_width as u16, t.src_height as u16),
                None => (self.width, self.height),
            };
            let (i, e) = events
                .iter()
                .enumerate()
                .find(|(_, e)| e.x >= width || e.y >= height)
                .ok_or_else(|| EventError::invalid("events", "inconsistent frame check"))?;
            return Err(EventError::OutOfBounds {
                index: self.events + i as u64,
                x: e.x,
                y: e.y,
                width,
                height,
                location: None,
            });
        }
        self.events += events.len() as u64;
        self.dropped += binned.dropped;
        Ok(())
    }

    /// The frame of everything added, as a one-frame [`Frames`] for `window_us`; the
    /// accumulator starts over empty.
    pub fn finish(&mut self, window_us: (i64, i64)) -> Frames {
        let pixels = self.pixels();
        let data = match &mut self.acc {
            Acc::Count16(v) | Acc::Polarity(v) => {
                FrameData::U16(std::mem::replace(v, zeroed(v.len())))
            }
            Acc::Count32(v) => FrameData::U32(std::mem::replace(v, zeroed(v.len()))),
            Acc::Net {
                scratch,
                folded,
                step,
            } => {
                let mut frame = vec![GREY; pixels];
                scratch.write_net(&mut frame, *folded, *step);
                // The (large) scratch stays: its reset costs O(touched pixels).
                scratch.reset();
                FrameData::U8(frame)
            }
            Acc::Counts { scratch, norm } => {
                let mut frame = zeroed::<f32>(pixels);
                normalize(scratch, &mut frame, *norm);
                scratch.reset();
                FrameData::F32(frame)
            }
        };
        let frames = Frames {
            data,
            count: 1,
            channels: self.mode.channels(),
            height: self.height as usize,
            width: self.width as usize,
            windows_us: vec![window_us],
            events_per_frame: vec![self.events],
            dropped_outside: self.dropped,
        };
        self.events = 0;
        self.dropped = 0;
        frames
    }
}

/// What binning one or more windows found: events the warp moved outside the frame,
/// and the stream checks that failed ([`UNSORTED`], [`OUTSIDE`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Binned {
    dropped: u64,
    faults: u8,
}

impl Binned {
    const EMPTY: Binned = Binned {
        dropped: 0,
        faults: 0,
    };

    fn merge(self, other: Binned) -> Binned {
        Binned {
            dropped: self.dropped + other.dropped,
            faults: self.faults | other.faults,
        }
    }
}

/// Runs `f` on each frame's pixel plane in parallel and merges what it returns.
fn par_frames<T: Send>(
    out: &mut [T],
    plane: usize,
    ranges: &[(usize, usize)],
    f: impl Fn(&mut [T], (usize, usize)) -> Binned + Sync,
) -> Binned {
    if plane == 0 {
        return Binned::EMPTY;
    }
    out.par_chunks_mut(plane)
        .zip(ranges.par_iter())
        .map(|(frame, &r)| f(frame, r))
        .reduce(|| Binned::EMPTY, Binned::merge)
}

/// Per-worker buffers of the modes that need a pass before the output: net or total
/// counts per pixel, and the pixels touched in this window (so that finishing and
/// resetting a window costs O(events), not O(pixels)).
struct Scratch {
    net: Vec<i32>,
    counts: Vec<u32>,
    touched: Vec<u32>,
}

impl Scratch {
    fn new(pixels: usize) -> Self {
        Self {
            net: vec![0; pixels],
            counts: vec![0; pixels],
            touched: Vec::new(),
        }
    }

    /// Net (ON − OFF) counts; a pixel is listed in `touched` once.
    #[inline]
    fn accumulate_net<S: EventSource + ?Sized>(
        &mut self,
        events: &S,
        range: (usize, usize),
        ix: &Indexer,
    ) -> Binned {
        let mut dropped = 0;
        let faults = ix.for_blocks(events, range, |idx, block| {
            for (&i, e) in idx.iter().zip(block) {
                let i = i as usize;
                let (Some(v), Some(c)) = (self.net.get_mut(i), self.counts.get_mut(i)) else {
                    dropped += 1;
                    continue;
                };
                if *c == 0 {
                    self.touched.push(i as u32);
                }
                *c += 1;
                *v += if e.p != 0 { 1 } else { -1 };
            }
        });
        Binned { dropped, faults }
    }

    /// Total counts; a pixel is listed in `touched` once.
    #[inline]
    fn accumulate_counts<S: EventSource + ?Sized>(
        &mut self,
        events: &S,
        range: (usize, usize),
        ix: &Indexer,
    ) -> Binned {
        let mut dropped = 0;
        let faults = ix.for_blocks(events, range, |idx, _| {
            for &i in idx {
                match self.counts.get_mut(i as usize) {
                    Some(c) => {
                        if *c == 0 {
                            self.touched.push(i);
                        }
                        *c = c.saturating_add(1);
                    }
                    None => dropped += 1,
                }
            }
        });
        Binned { dropped, faults }
    }

    /// Writes the 8-bit `Fresh` (or `Folded`) value of every touched pixel into `frame`,
    /// which holds [`GREY`] everywhere else.
    fn write_net(&self, frame: &mut [u8], folded: bool, step: i32) {
        for &i in &self.touched {
            let i = i as usize;
            let v = self.net[i];
            frame[i] = if folded {
                (127 + step.saturating_mul(v.abs())).clamp(127, 255) as u8
            } else {
                (127 + step.saturating_mul(v)).clamp(0, 255) as u8
            };
        }
    }

    fn reset(&mut self) {
        for &i in &self.touched {
            self.net[i as usize] = 0;
            self.counts[i as usize] = 0;
        }
        self.touched.clear();
    }
}

/// [`par_frames`] with one [`Scratch`] per worker thread.
fn par_frames_scratch<T: Send>(
    out: &mut [T],
    plane: usize,
    ranges: &[(usize, usize)],
    pixels: usize,
    f: impl Fn(&mut [T], (usize, usize), &mut Scratch) -> Binned + Sync,
) -> Binned {
    if plane == 0 {
        return Binned::EMPTY;
    }
    out.par_chunks_mut(plane)
        .zip(ranges.par_iter())
        .map_init(
            || Scratch::new(pixels),
            |scratch, (frame, &r)| f(frame, r, scratch),
        )
        .reduce(|| Binned::EMPTY, Binned::merge)
}

/// A saturating per-pixel event counter (u16 or u32 frames).
trait Counter: Copy {
    fn incremented(self) -> Self;
}

impl Counter for u16 {
    #[inline]
    fn incremented(self) -> Self {
        self.saturating_add(1)
    }
}

impl Counter for u32 {
    #[inline]
    fn incremented(self) -> Self {
        self.saturating_add(1)
    }
}

/// Counts the events of `range` per pixel.
#[inline]
fn count<T: Counter, S: EventSource + ?Sized>(
    events: &S,
    range: (usize, usize),
    ix: &Indexer,
    frame: &mut [T],
) -> Binned {
    let mut dropped = 0;
    let faults = ix.for_blocks(events, range, |idx, _| {
        for &i in idx {
            match frame.get_mut(i as usize) {
                Some(c) => *c = c.incremented(),
                None => dropped += 1,
            }
        }
    });
    Binned { dropped, faults }
}

/// Counts the events of `range` per pixel and polarity: OFF plane, then ON plane.
#[inline]
fn polarity_u16<S: EventSource + ?Sized>(
    events: &S,
    range: (usize, usize),
    ix: &Indexer,
    frame: &mut [u16],
    pixels: usize,
) -> Binned {
    let mut dropped = 0;
    let faults = ix.for_blocks(events, range, |idx, block| {
        for (&i, e) in idx.iter().zip(block) {
            let i = i as usize;
            if i >= pixels {
                dropped += 1;
                continue;
            }
            // Any non-zero polarity is ON, as everywhere else (a u8 of 2 must not index
            // past the ON plane).
            let c = &mut frame[((e.p != 0) as usize) * pixels + i];
            *c = c.saturating_add(1);
        }
    });
    Binned { dropped, faults }
}

fn normalize(scratch: &Scratch, frame: &mut [f32], norm: Normalization) {
    let counts = &scratch.counts;
    let scale = match norm {
        Normalization::Max => scratch
            .touched
            .iter()
            .map(|&i| counts[i as usize])
            .max()
            .unwrap_or(0) as f64,
        Normalization::Percentile(p) => {
            let mut nz: Vec<u32> = scratch
                .touched
                .iter()
                .map(|&i| counts[i as usize])
                .collect();
            if nz.is_empty() {
                0.0
            } else {
                // Nearest-rank percentile of the non-zero counts.
                let rank = ((p / 100.0) * nz.len() as f64).ceil().max(1.0) as usize - 1;
                let rank = rank.min(nz.len() - 1);
                let (_, v, _) = nz.select_nth_unstable(rank);
                *v as f64
            }
        }
    };
    if scale <= 0.0 {
        return;
    }
    for &i in &scratch.touched {
        let i = i as usize;
        frame[i] = ((counts[i] as f64).min(scale) / scale) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(t: i64, x: u16, y: u16, p: u8) -> Event {
        Event::new(t, x, y, p)
    }

    fn spec(mode: FrameMode, windows: Windows) -> FrameSpec {
        FrameSpec {
            width: 4,
            height: 3,
            windows,
            mode,
            warp: None,
        }
    }

    #[test]
    fn regular_windows_are_anchored_to_t0_not_to_the_first_event() {
        let events = [ev(150, 0, 0, 1), ev(250, 1, 0, 1), ev(260, 1, 0, 0)];
        let f = build(
            &events,
            &spec(
                FrameMode::Count { wide: false },
                Windows::Regular {
                    t0_us: 0,
                    window_us: 100,
                    count: None,
                },
            ),
        )
        .unwrap();
        assert_eq!(f.count, 3);
        assert_eq!(f.windows_us, vec![(0, 100), (100, 200), (200, 300)]);
        assert_eq!(f.events_per_frame, vec![0, 1, 2]);
        let FrameData::U16(d) = f.data else { panic!() };
        assert_eq!(d[12], 1);
        assert_eq!(d[24 + 1], 2);
    }

    #[test]
    fn end_time_windows_exclude_their_end() {
        let events = [ev(0, 0, 0, 1), ev(99, 0, 0, 1), ev(100, 0, 0, 1)];
        let f = build(
            &events,
            &spec(
                FrameMode::Count { wide: true },
                Windows::EndTimes {
                    ends_us: vec![100],
                    window_us: 100,
                },
            ),
        )
        .unwrap();
        assert_eq!(f.events_per_frame, vec![2]);
    }

    #[test]
    fn fresh_and_folded_follow_the_documented_rule() {
        let events = [
            ev(0, 0, 0, 1),
            ev(1, 1, 0, 0),
            ev(2, 2, 0, 1),
            ev(3, 2, 0, 0),
        ];
        let w = Windows::Regular {
            t0_us: 0,
            window_us: 10,
            count: Some(1),
        };
        let f = build(&events, &spec(FrameMode::Fresh { contrast: 50 }, w.clone())).unwrap();
        let FrameData::U8(d) = f.data else { panic!() };
        assert_eq!(&d[..4], &[177, 77, 127, 127]);
        let f = build(&events, &spec(FrameMode::Folded { contrast: 50 }, w)).unwrap();
        let FrameData::U8(d) = f.data else { panic!() };
        assert_eq!(&d[..4], &[177, 177, 127, 127]);
    }

    #[test]
    fn out_of_bounds_and_unsorted_are_errors() {
        let w = Windows::Regular {
            t0_us: 0,
            window_us: 10,
            count: None,
        };
        let e = build(&[ev(0, 4, 0, 1)], &spec(FrameMode::Polarity, w.clone())).unwrap_err();
        assert!(matches!(e, EventError::OutOfBounds { index: 0, .. }));
        let e = build(
            &[ev(5, 0, 0, 1), ev(4, 0, 0, 1)],
            &spec(FrameMode::Polarity, w),
        )
        .unwrap_err();
        assert!(matches!(e, EventError::Unsorted { index: 1, .. }));
    }

    #[test]
    fn checks_cover_events_outside_every_window_and_across_blocks() {
        let gaps = Windows::EndTimes {
            ends_us: vec![10, 100],
            window_us: 10,
        };
        // Unsorted before the first window, in the gap, and after the last one.
        for events in [
            vec![ev(-5, 0, 0, 1), ev(-6, 0, 0, 1), ev(5, 0, 0, 1)],
            vec![
                ev(5, 0, 0, 1),
                ev(50, 0, 0, 1),
                ev(40, 0, 0, 1),
                ev(95, 0, 0, 1),
            ],
            vec![ev(95, 0, 0, 1), ev(200, 0, 0, 1), ev(150, 0, 0, 1)],
        ] {
            let e = build(
                &events,
                &spec(FrameMode::Count { wide: false }, gaps.clone()),
            );
            assert!(matches!(e, Err(EventError::Unsorted { .. })), "{events:?}");
        }
        // Out of the frame in the gap between the windows.
        let events = [ev(5, 0, 0, 1), ev(50, 9, 0, 1), ev(95, 0, 0, 1)];
        let e = build(&events, &spec(FrameMode::Fresh { contrast: 1 }, gaps)).unwrap_err();
        assert!(matches!(e, EventError::OutOfBounds { index: 1, .. }));
        // Out of order at a block boundary and deep inside a window, in every mode.
        for bad in [BLOCK, 3 * BLOCK + 7] {
            let mut events: Vec<Event> = (0..4 * BLOCK as i64).map(|t| ev(t, 1, 1, 1)).collect();
            events[bad].t_us = events[bad - 1].t_us - 1;
            for mode in [
                FrameMode::Count { wide: false },
                FrameMode::Count { wide: true },
                FrameMode::Polarity,
                FrameMode::Fresh { contrast: 1 },
                FrameMode::Folded { contrast: 1 },
                FrameMode::Normalized(Normalization::Max),
            ] {
                let w = Windows::Regular {
                    t0_us: 0,
                    window_us: 1 << 20,
                    count: None,
                };
                let e = build(&events, &spec(mode, w)).unwrap_err();
                assert!(
                    matches!(e, EventError::Unsorted { index, .. } if index == bad as u64),
                    "{mode:?}: {e:?}"
                );
            }
        }
    }

    #[test]
    fn accumulator_in_shuffled_batches_equals_build_in_every_mode() {
        use rand::seq::SliceRandom;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (w, h) = (37u16, 23u16);
        let mut events: Vec<Event> = (0..5000)
            .map(|_| {
                ev(
                    rng.random_range(0..1000),
                    rng.random_range(0..w),
                    rng.random_range(0..h),
                    rng.random_range(0..2),
                )
            })
            .collect();
        events.sort_by_key(|e| e.t_us);
        let warps = [
            None,
            Some(Affine2::new([1.1, 0.05, -2.0, -0.03, 0.9, 1.5]).unwrap()),
        ];
        for warp in warps {
            for mode in [
                FrameMode::Count { wide: false },
                FrameMode::Count { wide: true },
                FrameMode::Polarity,
                FrameMode::Fresh { contrast: 40 },
                FrameMode::Folded { contrast: 40 },
                FrameMode::Normalized(Normalization::Max),
                FrameMode::Normalized(Normalization::Percentile(90.0)),
            ] {
                let spec = FrameSpec {
                    width: w,
                    height: h,
                    windows: Windows::Regular {
                        t0_us: 0,
                        window_us: 1000,
                        count: Some(1),
                    },
                    mode,
                    warp,
                };
                let direct = build(&events, &spec).unwrap();
                let mut acc =
                    Accumulator::new(w, h, mode, warp, crate::event::SensorSize::new(w, h))
                        .unwrap();
                let mut shuffled = events.clone();
                shuffled.shuffle(&mut rng);
                for part in shuffled.chunks(1700) {
                    acc.add(part).unwrap();
                }
                assert_eq!(acc.events(), events.len() as u64);
                let streamed = acc.finish((0, 1000));
                assert_eq!(streamed, direct, "{mode:?} warp {warp:?}");
                // It starts over empty.
                acc.add(&events[..10]).unwrap();
                let again = acc.finish((0, 1000));
                assert_eq!(again.events_per_frame, vec![10]);
            }
        }
        let mut acc = Accumulator::new(
            w,
            h,
            FrameMode::Polarity,
            None,
            crate::event::SensorSize::new(w, h),
        )
        .unwrap();
        acc.add(&events[..3]).unwrap();
        let e = acc.add(&[ev(0, 1, 1, 1), ev(0, w, 0, 1)]).unwrap_err();
        assert!(
            matches!(e, EventError::OutOfBounds { index: 4, .. }),
            "{e:?}"
        );
        // With a warp the bound is the sensor, whatever the frame size.
        let warp = Affine2::new([2.0, 0.0, 0.0, 0.0, 2.0, 0.0]).unwrap();
        let sensor = crate::event::SensorSize::new(10, 8);
        let mut acc =
            Accumulator::new(w, h, FrameMode::Count { wide: false }, Some(warp), sensor).unwrap();
        acc.add(&[ev(0, 9, 7, 1)]).unwrap();
        let e = acc.add(&[ev(0, 3, 3, 1), ev(0, 3, 8, 1)]).unwrap_err();
        assert!(
            matches!(
                e,
                EventError::OutOfBounds {
                    index: 2,
                    x: 3,
                    y: 8,
                    width: 10,
                    height: 8,
                    ..
                }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn warp_moves_events_and_counts_drops() {
        let mut s = spec(
            FrameMode::Count { wide: false },
            Windows::Regular {
                t0_us: 0,
                window_us: 10,
                count: Some(1),
            },
        );
        s.warp = Some(Affine2::new([1.0, 0.0, 1.0, 0.0, 1.0, 1.0]).unwrap());
        let f = build(&[ev(0, 0, 0, 1), ev(1, 3, 2, 1)], &s).unwrap();
        let FrameData::U16(d) = f.data else { panic!() };
        assert_eq!(d[4 + 1], 1);
        assert_eq!(f.dropped_outside, 1);
    }

    #[test]
    fn normalized_percentile_clips() {
        let mut events = vec![];
        for _ in 0..10 {
            events.push(ev(0, 0, 0, 1));
        }
        events.push(ev(0, 1, 0, 1));
        let f = build(
            &events,
            &spec(
                FrameMode::Normalized(Normalization::Max),
                Windows::Regular {
                    t0_us: 0,
                    window_us: 10,
                    count: Some(1),
                },
            ),
        )
        .unwrap();
        let FrameData::F32(d) = f.data else { panic!() };
        assert_eq!(d[0], 1.0);
        assert!((d[1] - 0.1).abs() < 1e-6);
    }
}
