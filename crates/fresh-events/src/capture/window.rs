//! The windowing state machine of the consumer: events in arrival order in, one closed
//! window at a time out. Single-threaded and deterministic; the worker thread of
//! [`super::Session`] drives it.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use super::error::{CaptureError, CaptureResult};
use super::{CaptureConfig, LatePolicy, RgbFrame};
use crate::event::Event;
use crate::frames::{Accumulator, Frames};

/// RGB frames kept to choose the one nearest to a window's end.
const RGB_HISTORY: usize = 8;

/// A window that is complete, with its event frame built.
#[derive(Debug)]
pub(crate) struct Closed {
    /// Window number `n`.
    pub index: u64,
    /// `t0_us + n·window_us`.
    pub start_us: i64,
    /// `t0_us + (n+1)·window_us` = τ_n.
    pub end_us: i64,
    /// The frame (one).
    pub frames: Frames,
    /// Events binned (including folded late events).
    pub event_count: u64,
    /// Late events met while this window was current (folded or dropped).
    pub late: u64,
    /// Of those, dropped by [`LatePolicy::Drop`].
    pub late_dropped: u64,
    /// The RGB frame nearest to τ_n among the newest ones seen.
    pub rgb: Option<Arc<RgbFrame>>,
    /// When the window was found complete.
    pub closed_at: Instant,
    /// Events the ring dropped since the previous window (set by the worker).
    pub ring_dropped: u64,
}

/// What `emit` says back: keep going, or the receiver is gone.
pub(crate) type Emit<'a> = dyn FnMut(Closed) -> bool + 'a;

#[derive(Debug)]
pub(crate) struct Windower {
    /// The current window's frame, binned as its events arrive (never buffered).
    acc: Accumulator,
    window_us: i64,
    late_policy: LatePolicy,
    max_gap_windows: u64,
    index: u64,
    start_us: i64,
    end_us: i64,
    late: u64,
    late_dropped: u64,
    started: bool,
    rgb: VecDeque<Arc<RgbFrame>>,
}

impl Windower {
    pub(crate) fn new(config: &CaptureConfig) -> CaptureResult<Self> {
        config.validate()?;
        let size = config.frame_size();
        let end_us = config.t0_us.checked_add(config.window_us).ok_or_else(|| {
            CaptureError::config("t0_us", format!("{} + window_us overflows", config.t0_us))
        })?;
        Ok(Self {
            acc: Accumulator::new(
                size.width,
                size.height,
                config.mode,
                config.warp,
                config.sensor,
            )?,
            window_us: config.window_us,
            late_policy: config.late_policy,
            max_gap_windows: config.max_gap_windows,
            index: 0,
            start_us: config.t0_us,
            end_us,
            late: 0,
            late_dropped: 0,
            started: false,
            rgb: VecDeque::with_capacity(RGB_HISTORY + 1),
        })
    }

    /// Remembers an RGB frame seen in the slot.
    pub(crate) fn note_rgb(&mut self, frame: Arc<RgbFrame>) {
        if self.rgb.back().is_some_and(|f| Arc::ptr_eq(f, &frame)) {
            return;
        }
        self.rgb.push_back(frame);
        if self.rgb.len() > RGB_HISTORY {
            self.rgb.pop_front();
        }
    }

    /// Feeds events in arrival order, emitting every window they complete. Returns
    /// `Ok(false)` when `emit` reported the receiver gone.
    pub(crate) fn feed(&mut self, events: &[Event], emit: &mut Emit<'_>) -> CaptureResult<bool> {
        let mut i = 0;
        if !events.is_empty() {
            self.started = true;
        }
        while i < events.len() {
            // Fast path: the run of events inside the current window, binned at once.
            let run = i;
            let (start, end) = (self.start_us, self.end_us);
            i += events[i..]
                .iter()
                .position(|e| e.t_us < start || e.t_us >= end)
                .unwrap_or(events.len() - i);
            self.acc.add(&events[run..i])?;
            let Some(&e) = events.get(i) else { break };
            if e.t_us < start {
                self.late += 1;
                match self.late_policy {
                    // Binned into the open window (as if it happened at its start).
                    LatePolicy::FoldIntoNext => self.acc.add(&[Event { t_us: start, ..e }])?,
                    LatePolicy::Drop => self.late_dropped += 1,
                }
                i += 1;
            } else if !self.advance_to(e.t_us, emit)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Emits the current window and the empty ones up to the window holding `t_us`.
    fn advance_to(&mut self, t_us: i64, emit: &mut Emit<'_>) -> CaptureResult<bool> {
        let ahead = ((t_us as i128 - self.start_us as i128) / self.window_us as i128) as u64;
        if ahead.saturating_sub(1) > self.max_gap_windows {
            return Err(CaptureError::ClockJump {
                t_us,
                window_start_us: self.start_us,
                window_end_us: self.end_us,
                windows: ahead - 1,
                max: self.max_gap_windows,
            });
        }
        for _ in 0..ahead {
            let closed = self.close_current()?;
            if !emit(closed) {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Emits the last window if any event was fed; called once the source is finished.
    pub(crate) fn flush(&mut self, emit: &mut Emit<'_>) -> CaptureResult<bool> {
        if !self.started {
            return Ok(true);
        }
        self.started = false;
        let closed = self.close_current()?;
        Ok(emit(closed))
    }

    /// Finishes the current window's frame and moves to the next window.
    fn close_current(&mut self) -> CaptureResult<Closed> {
        let closed_at = Instant::now();
        let event_count = self.acc.events();
        let frames = self.acc.finish((self.start_us, self.end_us));
        let end_us = self.end_us;
        let rgb = self
            .rgb
            .iter()
            .min_by_key(|f| ((f.t_us as i128 - end_us as i128).unsigned_abs(), f.t_us))
            .cloned();
        let closed = Closed {
            index: self.index,
            start_us: self.start_us,
            end_us,
            frames,
            event_count,
            late: self.late,
            late_dropped: self.late_dropped,
            rgb,
            closed_at,
            ring_dropped: 0,
        };
        self.late = 0;
        self.late_dropped = 0;
        self.index += 1;
        self.start_us = end_us;
        self.end_us = end_us
            .checked_add(self.window_us)
            .ok_or(CaptureError::ClockJump {
                t_us: end_us,
                window_start_us: self.start_us,
                window_end_us: i64::MAX,
                windows: 0,
                max: self.max_gap_windows,
            })?;
        Ok(closed)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::event::SensorSize;
    use crate::frames::{self, FrameData, FrameSpec, Windows};

    fn cfg() -> CaptureConfig {
        let mut c = CaptureConfig::new(SensorSize::new(4, 2));
        c.window_us = 100;
        c
    }

    fn run(w: &mut Windower, batches: &[&[Event]]) -> Vec<Closed> {
        let mut out = vec![];
        let mut emit = |c: Closed| {
            out.push(c);
            true
        };
        for b in batches {
            assert!(w.feed(b, &mut emit).unwrap());
        }
        assert!(w.flush(&mut emit).unwrap());
        out
    }

    #[test]
    fn windows_follow_the_clock_and_match_frames_build() {
        let ev = |t| Event::new(t, (t % 4) as u16, 0, 1);
        let all: Vec<Event> = [5, 50, 99, 100, 250, 260, 420]
            .into_iter()
            .map(ev)
            .collect();
        let mut w = Windower::new(&cfg()).unwrap();
        let out = run(&mut w, &[&all[..2], &all[2..5], &all[5..]]);
        let bounds: Vec<_> = out.iter().map(|c| (c.start_us, c.end_us)).collect();
        assert_eq!(
            bounds,
            vec![(0, 100), (100, 200), (200, 300), (300, 400), (400, 500)]
        );
        let counts: Vec<_> = out.iter().map(|c| c.event_count).collect();
        assert_eq!(counts, vec![3, 1, 2, 0, 1]);
        let direct = frames::build(
            &all,
            &FrameSpec {
                width: 4,
                height: 2,
                windows: Windows::Regular {
                    t0_us: 0,
                    window_us: 100,
                    count: None,
                },
                mode: cfg().mode,
                warp: None,
            },
        )
        .unwrap();
        let FrameData::U16(d) = &direct.data else {
            panic!()
        };
        for (n, c) in out.iter().enumerate() {
            let FrameData::U16(f) = &c.frames.data else {
                panic!()
            };
            assert_eq!(f[..], d[n * 8..(n + 1) * 8], "window {n}");
        }
    }

    #[test]
    fn late_events_are_folded_or_dropped_and_counted() {
        let batch = [
            Event::new(150, 0, 0, 1),
            Event::new(30, 1, 0, 1),  // late for [100, 200)
            Event::new(120, 2, 0, 1), // in window, out of order
            Event::new(110, 3, 0, 1),
        ];
        let mut w = Windower::new(&cfg()).unwrap();
        let out = run(&mut w, &[&batch]);
        // Window 0 closes on the first event (t = 150), empty.
        assert_eq!(out.len(), 2);
        assert_eq!(
            (out[1].event_count, out[1].late, out[1].late_dropped),
            (4, 1, 0)
        );
        let mut c = cfg();
        c.late_policy = LatePolicy::Drop;
        let mut w = Windower::new(&c).unwrap();
        let out = run(&mut w, &[&batch]);
        assert_eq!(
            (out[1].event_count, out[1].late, out[1].late_dropped),
            (3, 1, 1)
        );
    }

    #[test]
    fn clock_jumps_are_errors() {
        let mut c = cfg();
        c.max_gap_windows = 10;
        let mut w = Windower::new(&c).unwrap();
        let mut emit = |_c: Closed| true;
        let e = w
            .feed(&[Event::new(5_000, 0, 0, 1)], &mut emit)
            .unwrap_err();
        assert!(
            matches!(e, CaptureError::ClockJump { windows: 49, .. }),
            "{e}"
        );
    }

    #[test]
    fn nearest_rgb_frame_is_paired() {
        let mut w = Windower::new(&cfg()).unwrap();
        for t in [40, 95, 130] {
            w.note_rgb(Arc::new(RgbFrame {
                t_us: t,
                width: 1,
                height: 1,
                channels: 1,
                data: vec![0],
            }));
        }
        let out = run(&mut w, &[&[Event::new(10, 0, 0, 1)]]);
        assert_eq!(out[0].rgb.as_ref().map(|f| f.t_us), Some(95));
    }
}
