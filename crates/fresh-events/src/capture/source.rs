//! Sources that run on their own thread: replay of recorded events and the seeded
//! synthetic sensor.

use std::time::{Duration, Instant};

use super::RgbFrame;
use super::error::{CaptureError, CaptureResult};
use super::session::{Pace, ProducerSide};
use crate::event::Event;

/// Events per push of a source thread: the packet size of camera SDKs.
pub(crate) const SOURCE_BATCH: usize = 4096;

pub(crate) fn check_pace(pace: Pace) -> CaptureResult<()> {
    if let Pace::RealTime { speed } = pace
        && !(speed.is_finite() && speed > 0.0)
    {
        return Err(CaptureError::config(
            "speed",
            format!("must be a positive finite number, got {speed}"),
        ));
    }
    Ok(())
}

/// Paces a source on the wall clock.
struct Pacer {
    speed: Option<f64>,
    anchor: Option<(Instant, i64)>,
}

impl Pacer {
    fn new(pace: Pace) -> Self {
        Self {
            speed: match pace {
                Pace::AsFastAsPossible => None,
                Pace::RealTime { speed } => Some(speed),
            },
            anchor: None,
        }
    }

    /// Waits until the wall clock reaches sensor time `t_us`; returns `false` if the
    /// source was asked to stop meanwhile.
    fn wait_until(&mut self, side: &ProducerSide, t_us: i64) -> bool {
        let Some(speed) = self.speed else {
            return !side.shared().should_stop();
        };
        let (at, t0) = *self.anchor.get_or_insert_with(|| {
            let now = Instant::now();
            side.shared().set_anchor(now, t_us, speed);
            (now, t_us)
        });
        let offset_s = ((t_us - t0).max(0) as f64 / speed) / 1e6;
        let target = at + Duration::from_secs_f64(offset_s);
        loop {
            if side.shared().should_stop() {
                return false;
            }
            let now = Instant::now();
            if now >= target {
                return true;
            }
            let rem = target - now;
            if rem > Duration::from_micros(200) {
                std::thread::sleep(
                    (rem - Duration::from_micros(100)).min(Duration::from_millis(5)),
                );
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Pushes `batch` (in arrival order) and publishes, at their place in it, the RGB frames
/// that `due(t)` yields with time ≤ `t`: each frame goes after the events before its
/// time and before the first event at or after it, so the windower sees the frame of
/// τ_n before the event that completes window n. Paced per piece. Returns `false` if the
/// source was asked to stop.
fn push_with_frames(
    side: &mut ProducerSide,
    pacer: &mut Pacer,
    mut batch: &[Event],
    due: &mut dyn FnMut(i64) -> Option<RgbFrame>,
) -> CaptureResult<bool> {
    while let Some(last) = batch.last() {
        match due(last.t_us) {
            Some(frame) => {
                let k = batch
                    .iter()
                    .position(|e| e.t_us >= frame.t_us)
                    .unwrap_or(batch.len());
                if let Some(before) = batch[..k].last() {
                    if !pacer.wait_until(side, before.t_us) {
                        return Ok(false);
                    }
                    side.push_events(&batch[..k])?;
                }
                if !pacer.wait_until(side, frame.t_us) {
                    return Ok(false);
                }
                side.push_rgb(frame)?;
                batch = &batch[k..];
            }
            None => {
                if !pacer.wait_until(side, last.t_us) {
                    return Ok(false);
                }
                side.push_events(batch)?;
                batch = &[];
            }
        }
    }
    Ok(true)
}

pub(crate) fn run_replay<I>(
    side: &mut ProducerSide,
    chunks: I,
    mut rgb: Vec<RgbFrame>,
    pace: Pace,
) -> CaptureResult<()>
where
    I: Iterator<Item = CaptureResult<Vec<Event>>>,
{
    rgb.sort_by_key(|f| f.t_us);
    let mut rgb = rgb.into_iter().peekable();
    let mut due = |t_us: i64| rgb.next_if(|f| f.t_us <= t_us);
    let mut pacer = Pacer::new(pace);
    for chunk in chunks {
        let chunk = chunk?;
        for batch in chunk.chunks(SOURCE_BATCH) {
            if !push_with_frames(side, &mut pacer, batch, &mut due)? {
                return Ok(());
            }
        }
    }
    // Frames after the last event.
    while let Some(f) = due(i64::MAX) {
        if !pacer.wait_until(side, f.t_us) {
            return Ok(());
        }
        side.push_rgb(f)?;
    }
    Ok(())
}

/// A seeded synthetic event camera with scripted motion, for tests and benchmarks.
///
/// Event `i` has time `t_start_us + ⌊i·10⁶ / rate_hz⌋` and a pixel drawn from a hash of
/// `(seed, i)`: 15/16 of the events lie on a vertical bar `bar_width_px` wide sweeping
/// right at `bar_speed_px_per_s` (its position is updated every 4096 events), 1/16 are
/// uniform noise. Any range of events can be regenerated on its own
/// ([`SyntheticSensor::events`]), so tests can rebuild a window's frame directly.
/// With `rgb_period_us`, grey RGB frames at `t_start_us + k·rgb_period_us` whose every
/// pixel is `k mod 256` are published as the stream reaches them.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticSensor {
    /// Width in pixels.
    pub width: u16,
    /// Height in pixels.
    pub height: u16,
    /// Events per second of sensor time.
    pub rate_hz: u64,
    /// Time of event 0 in microseconds.
    pub t_start_us: i64,
    /// Length of the stream in microseconds of sensor time.
    pub duration_us: i64,
    /// Seed of the pixel hash.
    pub seed: u64,
    /// Bar speed in pixels per second of sensor time.
    pub bar_speed_px_per_s: f64,
    /// Bar width in pixels (1 ..= width).
    pub bar_width_px: u16,
    /// Period of the synthetic RGB frames in microseconds; `None` for no RGB.
    pub rgb_period_us: Option<i64>,
    /// Channels of the synthetic RGB frames.
    pub rgb_channels: u32,
}

/// Events per block sharing one bar position.
const BLOCK: u64 = 4096;

#[inline]
fn mix(mut z: u64) -> u64 {
    // splitmix64 finaliser.
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl SyntheticSensor {
    /// A sensor with a 16-pixel bar crossing the width once per second, no RGB.
    pub fn new(width: u16, height: u16, rate_hz: u64, duration_us: i64, seed: u64) -> Self {
        Self {
            width,
            height,
            rate_hz,
            t_start_us: 0,
            duration_us,
            seed,
            bar_speed_px_per_s: width as f64,
            bar_width_px: 16.min(width.max(1)),
            rgb_period_us: None,
            rgb_channels: 1,
        }
    }

    pub(crate) fn validate(&self) -> CaptureResult<()> {
        if self.width == 0 || self.height == 0 {
            return Err(CaptureError::config("synthetic size", "must be positive"));
        }
        if self.rate_hz == 0 || self.rate_hz > 10_000_000_000 {
            return Err(CaptureError::config(
                "rate_hz",
                format!("must be between 1 and 10^10 events/s, got {}", self.rate_hz),
            ));
        }
        if self.duration_us < 0 || self.t_start_us.checked_add(self.duration_us).is_none() {
            return Err(CaptureError::config(
                "duration_us",
                format!("unusable: {}", self.duration_us),
            ));
        }
        if self.bar_width_px == 0
            || self.bar_width_px > self.width
            || !self.bar_speed_px_per_s.is_finite()
        {
            return Err(CaptureError::config(
                "bar",
                "bar width must be in 1..=width and speed finite",
            ));
        }
        if self.rgb_period_us.is_some_and(|p| p <= 0) || self.rgb_channels == 0 {
            return Err(CaptureError::config(
                "rgb_period_us",
                "must be positive, with channels ≥ 1",
            ));
        }
        Ok(())
    }

    /// First event index with time ≥ `t_us`.
    pub fn index_at(&self, t_us: i64) -> u64 {
        let rel = (t_us as i128 - self.t_start_us as i128).max(0) as u128;
        (rel * self.rate_hz as u128).div_ceil(1_000_000) as u64
    }

    /// Number of events of the stream.
    pub fn event_count(&self) -> u64 {
        self.index_at(self.t_start_us + self.duration_us)
    }

    /// Time of event `i`.
    pub fn time_of(&self, i: u64) -> i64 {
        self.t_start_us + (i as u128 * 1_000_000 / self.rate_hz as u128) as i64
    }

    /// The events `range`.
    pub fn events(&self, range: std::ops::Range<u64>) -> Vec<Event> {
        let mut out = Vec::with_capacity((range.end.saturating_sub(range.start)) as usize);
        self.fill(
            range.start,
            range.end.saturating_sub(range.start) as usize,
            &mut out,
        );
        out
    }

    /// Appends events `start .. start + n` to `out`.
    pub fn fill(&self, start: u64, n: usize, out: &mut Vec<Event>) {
        out.reserve(n);
        let rate = self.rate_hz;
        let (q, r) = (1_000_000 / rate, 1_000_000 % rate);
        let num = start as u128 * 1_000_000;
        let mut t_rel = (num / rate as u128) as i64;
        let mut acc = (num % rate as u128) as u64;
        let (w, h) = (self.width as u64, self.height as u64);
        let bw = self.bar_width_px as u64;
        let seed = mix(self.seed);
        let end = start + n as u64;
        let mut i = start;
        while i < end {
            let block_end = ((i / BLOCK + 1) * BLOCK).min(end);
            let t_block = self.t_start_us + t_rel;
            let cx = ((t_block as f64 / 1e6 * self.bar_speed_px_per_s).rem_euclid(w as f64)) as u64;
            let left = (cx + w - bw / 2) % w;
            for k in i..block_end {
                let hsh = mix(seed ^ k.wrapping_mul(0x9e37_79b9_7f4a_7c15));
                let x = if hsh >> 60 == 0 {
                    (((hsh >> 16) & 0xffff_ffff) * w) >> 32
                } else {
                    let xx = left + ((((hsh >> 40) & 0xffff) * bw) >> 16);
                    if xx >= w { xx - w } else { xx }
                };
                let y = ((hsh & 0xffff_ffff) * h) >> 32;
                out.push(Event::new(
                    self.t_start_us + t_rel,
                    x as u16,
                    y as u16,
                    (hsh >> 59) as u8 & 1,
                ));
                t_rel += q as i64;
                acc += r;
                if acc >= rate {
                    acc -= rate;
                    t_rel += 1;
                }
            }
            i = block_end;
        }
    }

    /// Synthetic RGB frame `k` (every pixel `k mod 256`).
    pub fn rgb_frame(&self, k: u64) -> Option<RgbFrame> {
        let period = self.rgb_period_us?;
        let bytes = self.width as usize * self.height as usize * self.rgb_channels as usize;
        Some(RgbFrame {
            t_us: self.t_start_us + k as i64 * period,
            width: self.width as u32,
            height: self.height as u32,
            channels: self.rgb_channels,
            data: vec![(k % 256) as u8; bytes],
        })
    }
}

pub(crate) fn run_synthetic(
    side: &mut ProducerSide,
    sensor: &SyntheticSensor,
    pace: Pace,
) -> CaptureResult<()> {
    let total = sensor.event_count();
    let mut pacer = Pacer::new(pace);
    let mut buf = Vec::with_capacity(SOURCE_BATCH);
    let mut next_rgb = 0u64;
    let mut due = |t_us: i64| {
        let f = sensor.rgb_frame(next_rgb).filter(|f| f.t_us <= t_us)?;
        next_rgb += 1;
        Some(f)
    };
    let mut i = 0u64;
    while i < total {
        let n = (total - i).min(SOURCE_BATCH as u64) as usize;
        buf.clear();
        sensor.fill(i, n, &mut buf);
        if !push_with_frames(side, &mut pacer, &buf, &mut due)? {
            return Ok(());
        }
        i += n as u64;
    }
    Ok(())
}
