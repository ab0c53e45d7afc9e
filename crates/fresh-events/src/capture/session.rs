//! [`Session`]: the threads of one capture, and the pairs they deliver.

use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::error::{CaptureError, CaptureResult};
use super::record::Recorder;
use super::ring::{self, Consumer, Producer, PushOutcome, RingCounters};
use super::slot::{self, Reader, Writer};
use super::source::{self, SyntheticSensor};
use super::sync::Backoff;
use super::window::{Closed, Windower};
use super::{CaptureConfig, RgbFrame};
use crate::event::{Event, SensorSize};
use crate::frames::Frames;

/// Events popped from the ring per step of the worker (256 KiB, stays in L2).
const STAGE_EVENTS: usize = 16 * 1024;

/// RGB frames a replay or synthetic source may be ahead of the worker (its queue).
const RGB_QUEUE: usize = 16;

/// RGB frames the worker holds that the event stream has not reached yet.
const RGB_PENDING: usize = 8;

/// An RGB frame with its place in the event stream: the number of events the ring had
/// accepted when the frame was published. The worker shows the frame to the windower
/// exactly between event `seq − 1` and event `seq`, whatever the threads' timing, so the
/// pairing depends only on the order of pushes, never on how far the worker lags.
type Tagged = (u64, Arc<RgbFrame>);

/// How RGB frames travel from the producer to the worker.
#[derive(Debug)]
enum RgbTx {
    /// A live source (camera callback): the latest-value slot, the producer never waits
    /// and a frame the worker has not taken yet is replaced by a newer one (the paper's
    /// global RGB slot).
    Slot(Writer<Tagged>),
    /// A replay or synthetic source: every frame is delivered; the source waits while
    /// [`RGB_QUEUE`] frames are ahead of the worker.
    Queue(SyncSender<Tagged>),
}

#[derive(Debug)]
enum RgbRx {
    Slot(Reader<Tagged>),
    Queue(Receiver<Tagged>),
}

impl RgbRx {
    /// The next frame, if one is there.
    fn try_next(&mut self) -> Option<Tagged> {
        match self {
            RgbRx::Slot(r) => r.take_new(),
            // Empty, or the source is gone (its frames were all received).
            RgbRx::Queue(q) => q.try_recv().ok(),
        }
    }

    /// Whether frames may be lost when the worker falls behind.
    fn is_lossy(&self) -> bool {
        matches!(self, RgbRx::Slot(_))
    }
}

/// How a replay or synthetic source paces its events.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Push as fast as the ring takes them (benchmarks, offline conversion).
    AsFastAsPossible,
    /// Push each batch when the wall clock reaches its last event's time, scaled by
    /// `speed` (1.0 = real time, 2.0 = twice as fast).
    RealTime {
        /// Sensor seconds per wall-clock second (> 0).
        speed: f64,
    },
}

/// Statistics of one delivered window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowStats {
    /// Window number `n`.
    pub index: u64,
    /// Events binned into the frame (including folded late events).
    pub events: u64,
    /// Events the ring dropped since the previous window was built.
    pub dropped: u64,
    /// Late events met while this window was current (folded or dropped).
    pub late: u64,
    /// Of those, dropped by the late policy.
    pub late_dropped: u64,
    /// Microseconds from the window's end to the pair's delivery by `next_pair`: from the
    /// window end on the wall clock when the source is paced in real time (or is a live
    /// push source), otherwise from the moment the worker found the window complete.
    pub latency_us: f64,
    /// Whether `latency_us` is measured from the wall-clock window end.
    pub latency_from_window_end: bool,
}

/// One synchronised output of the capture: the event frame of `W_n = [τ_n − Δτ, τ_n)` and
/// the RGB frame of τ_n.
#[derive(Clone, Debug)]
pub struct Pair {
    /// τ_n: the window's end in microseconds.
    pub t_us: i64,
    /// `(start_us, end_us)` of the window.
    pub window: (i64, i64),
    /// The RGB frame nearest to τ_n (its own `t_us` says how near) among the last eight
    /// published before the event that completed the window; `None` if none was. Frames
    /// are placed in the event stream where they were pushed, so the pairing does not
    /// depend on how far the worker lags (a live source's slot can replace a frame the
    /// worker has not taken yet; replay and synthetic sources deliver every frame).
    pub rgb: Option<Arc<RgbFrame>>,
    /// The event frame (a stack of one), built by [`crate::frames::build`].
    pub event_frame: Frames,
    /// Events binned.
    pub event_count: u64,
    /// Events the ring dropped since the previous pair.
    pub dropped: u64,
    /// Late events of this window.
    pub late: u64,
    /// All statistics of the window.
    pub stats: WindowStats,
}

/// Totals of a session.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CaptureStats {
    /// Events handed to the ring (accepted or dropped).
    pub produced: u64,
    /// Events the worker popped from the ring.
    pub consumed: u64,
    /// Events the ring dropped (drop policy, or consumer gone).
    pub dropped: u64,
    /// Events in the ring now.
    pub queued: u64,
    /// Late events in delivered windows.
    pub late: u64,
    /// Late events dropped by the late policy, in delivered windows.
    pub late_dropped: u64,
    /// Pairs built by the worker.
    pub windows: u64,
    /// Ring capacity in events.
    pub ring_capacity: u64,
}

/// Wall-clock anchor of the sensor clock: `(instant, t_us, speed)`.
type Anchor = (Instant, i64, f64);

#[derive(Debug, Default)]
pub(crate) struct Shared {
    cancel: AtomicBool,
    stop_source: AtomicBool,
    anchor: OnceLock<Anchor>,
    late: AtomicU64,
    late_dropped: AtomicU64,
    windows: AtomicU64,
    /// The worker is blocked handing a pair over (the pair queue is full).
    pairs_blocked: AtomicBool,
    source_error: Mutex<Option<CaptureError>>,
    recorder: Mutex<Option<Recorder>>,
}

impl Shared {
    /// Whether a source thread should stop producing.
    pub(crate) fn should_stop(&self) -> bool {
        self.cancel.load(Ordering::Relaxed) || self.stop_source.load(Ordering::Relaxed)
    }

    pub(crate) fn set_anchor(&self, at: Instant, t_us: i64, speed: f64) {
        let _ = self.anchor.set((at, t_us, speed));
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The producer end of a session: the event ring and the RGB slot.
#[derive(Debug)]
pub(crate) struct ProducerSide {
    events: Producer,
    rgb: RgbTx,
    /// Events the ring accepted so far: the tag of the next RGB frame.
    accepted: u64,
    sensor: SensorSize,
    shared: Arc<Shared>,
}

impl ProducerSide {
    /// Validates and pushes a batch (all or nothing on invalid events).
    pub(crate) fn push_events(&mut self, events: &[Event]) -> CaptureResult<PushOutcome> {
        self.push_events_or_give_up(events, &mut || false)
    }

    /// [`ProducerSide::push_events`] whose wait for room (blocking policy) ends when
    /// `give_up()` says so ([`CaptureError::WouldDeadlock`], the accepted prefix kept).
    pub(crate) fn push_events_or_give_up(
        &mut self,
        events: &[Event],
        give_up: &mut dyn FnMut() -> bool,
    ) -> CaptureResult<PushOutcome> {
        let (w, h) = (self.sensor.width, self.sensor.height);
        if let Some(index) = events.iter().position(|e| e.x >= w || e.y >= h) {
            let e = events[index];
            return Err(CaptureError::OutOfBounds {
                index,
                x: e.x,
                y: e.y,
                width: w,
                height: h,
            });
        }
        let out = match self.events.push_or_give_up(events, give_up) {
            Err(CaptureError::WouldDeadlock { accepted, len }) => {
                self.accepted += accepted as u64;
                if let Some(r) = lock(&self.shared.recorder).as_mut() {
                    r.record_events(&events[..accepted])?;
                }
                return Err(CaptureError::WouldDeadlock { accepted, len });
            }
            other => other?,
        };
        self.accepted += out.accepted as u64;
        if let Some(r) = lock(&self.shared.recorder).as_mut() {
            // Drop-newest keeps a prefix of the batch.
            r.record_events(&events[..out.accepted])?;
        }
        Ok(out)
    }

    /// Publishes a frame after the events pushed so far. A live source never waits; a
    /// replay or synthetic source waits while its queue is full (the worker is
    /// [`RGB_QUEUE`] frames behind), returning `Ok` without publishing if it is asked to
    /// stop meanwhile.
    pub(crate) fn push_rgb(&mut self, frame: RgbFrame) -> CaptureResult<()> {
        frame.validate()?;
        let mut item = (self.accepted, Arc::new(frame));
        match &mut self.rgb {
            RgbTx::Slot(w) => w.publish(item),
            RgbTx::Queue(q) => {
                let mut backoff = Backoff::default();
                loop {
                    match q.try_send(item) {
                        Ok(()) => break,
                        Err(TrySendError::Full(back)) => {
                            if self.shared.should_stop() {
                                return Ok(());
                            }
                            item = back;
                            backoff.wait();
                        }
                        Err(TrySendError::Disconnected(_)) => {
                            return Err(CaptureError::Disconnected { lost: 0 });
                        }
                    }
                }
            }
        }
        Ok(())
    }

    pub(crate) fn shared(&self) -> &Shared {
        &self.shared
    }
}

enum PushSide {
    Open(Box<ProducerSide>),
    Closed,
    Source(&'static str),
}

type Built = CaptureResult<Closed>;

struct RxSide {
    rx: Option<Receiver<Built>>,
    done: bool,
    error: Option<String>,
}

/// One capture: a producer side (push API or a source thread), a worker thread that
/// windows and histograms, and `next_pair` to collect the pairs.
///
/// Every method takes `&self` (the session is `Send + Sync`), so a camera callback can
/// push from its own thread while another thread waits in [`Session::next_pair`].
/// Dropping the session stops and joins its threads.
pub struct Session {
    config: CaptureConfig,
    push: Mutex<PushSide>,
    rx: Mutex<RxSide>,
    threads: Mutex<Vec<(&'static str, JoinHandle<()>)>>,
    shared: Arc<Shared>,
    counters: ring::Monitor,
    /// The thread that last called `next_pair`: a blocking push from it while the worker
    /// waits for it to collect would never end.
    collector: Mutex<Option<std::thread::ThreadId>>,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session")
            .field("config", &self.config)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl Session {
    /// A session fed through [`Session::push_events`] and [`Session::push_rgb`] (a camera
    /// SDK callback). The sensor clock is anchored to the wall clock at the first push.
    pub fn push(config: CaptureConfig) -> CaptureResult<Self> {
        let (session, side) = Self::start(config, None, true)?;
        *lock(&session.push) = PushSide::Open(Box::new(side));
        Ok(session)
    }

    /// A session replaying recorded events (sorted or nearly so) and RGB frames: each RGB
    /// frame is published when the replay reaches its time.
    pub fn replay(
        config: CaptureConfig,
        events: Vec<Event>,
        rgb: Vec<RgbFrame>,
        pace: Pace,
    ) -> CaptureResult<Self> {
        let mut pos = 0;
        let chunks = std::iter::from_fn(move || {
            if pos >= events.len() {
                return None;
            }
            let end = (pos + (1 << 16)).min(events.len());
            let chunk = events[pos..end].to_vec();
            pos = end;
            Some(Ok(chunk))
        });
        Self::replay_chunks(config, chunks, rgb, pace)
    }

    /// A session replaying chunks of events from an iterator (a file decoder); an `Err`
    /// item stops the replay and is reported by `next_pair` after the windows before it.
    pub fn replay_chunks<I>(
        config: CaptureConfig,
        chunks: I,
        rgb: Vec<RgbFrame>,
        pace: Pace,
    ) -> CaptureResult<Self>
    where
        I: Iterator<Item = CaptureResult<Vec<Event>>> + Send + 'static,
    {
        source::check_pace(pace)?;
        for f in &rgb {
            f.validate()?;
        }
        let (session, side) = Self::start(config, Some("replay"), false)?;
        session.spawn_source(side, move |side| {
            source::run_replay(side, chunks, rgb, pace)
        })?;
        Ok(session)
    }

    /// A session fed by a [`SyntheticSensor`].
    pub fn synthetic(
        config: CaptureConfig,
        sensor: SyntheticSensor,
        pace: Pace,
    ) -> CaptureResult<Self> {
        source::check_pace(pace)?;
        sensor.validate()?;
        if sensor.width > config.sensor.width || sensor.height > config.sensor.height {
            return Err(CaptureError::config(
                "sensor",
                format!(
                    "the synthetic sensor is {}x{}, larger than the configured {}x{}",
                    sensor.width, sensor.height, config.sensor.width, config.sensor.height
                ),
            ));
        }
        let (session, side) = Self::start(config, Some("synthetic"), false)?;
        session.spawn_source(side, move |side| source::run_synthetic(side, &sensor, pace))?;
        Ok(session)
    }

    /// Starts the worker. `live`: RGB frames go through the latest-value slot (a camera
    /// callback that must never wait); otherwise through a bounded queue that delivers
    /// every frame (replay, synthetic).
    fn start(
        config: CaptureConfig,
        source: Option<&'static str>,
        live: bool,
    ) -> CaptureResult<(Self, ProducerSide)> {
        config.validate()?;
        let windower = Windower::new(&config)?;
        let (producer, consumer) = ring::ring(config.ring_capacity, config.full_policy)?;
        let (writer, reader) = if live {
            let (w, r) = slot::slot::<Tagged>();
            (RgbTx::Slot(w), RgbRx::Slot(r))
        } else {
            let (w, r) = sync_channel::<Tagged>(RGB_QUEUE);
            (RgbTx::Queue(w), RgbRx::Queue(r))
        };
        let (tx, rx) = sync_channel::<Built>(config.pair_queue);
        let shared = Arc::new(Shared::default());
        if let Some(path) = &config.record {
            *lock(&shared.recorder) = Some(Recorder::create(path, &config)?);
        }
        let counters = consumer.monitor();
        let worker = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("fresh-capture-worker".into())
                .spawn(move || {
                    let result = catch_unwind(AssertUnwindSafe(|| {
                        worker_loop(consumer, reader, windower, &tx, &shared)
                    }));
                    let err = match result {
                        Ok(Ok(())) => None,
                        Ok(Err(e)) => Some(e),
                        Err(p) => Some(CaptureError::from_panic("worker", p)),
                    };
                    if let Some(e) = err {
                        let _ = tx.send(Err(e));
                    }
                })
                .map_err(|e| {
                    CaptureError::config("threads", format!("cannot start the worker thread: {e}"))
                })?
        };
        let side = ProducerSide {
            events: producer,
            rgb: writer,
            accepted: 0,
            sensor: config.sensor,
            shared: shared.clone(),
        };
        let session = Session {
            config,
            push: Mutex::new(match source {
                Some(kind) => PushSide::Source(kind),
                None => PushSide::Closed,
            }),
            rx: Mutex::new(RxSide {
                rx: Some(rx),
                done: false,
                error: None,
            }),
            threads: Mutex::new(vec![("worker", worker)]),
            shared,
            counters,
            collector: Mutex::new(None),
        };
        Ok((session, side))
    }

    fn spawn_source(
        &self,
        side: ProducerSide,
        body: impl FnOnce(&mut ProducerSide) -> CaptureResult<()> + Send + 'static,
    ) -> CaptureResult<()> {
        let handle = std::thread::Builder::new()
            .name("fresh-capture-source".into())
            .spawn(move || {
                let mut side = side;
                let result = catch_unwind(AssertUnwindSafe(|| body(&mut side)));
                let err = match result {
                    Ok(Ok(())) => None,
                    // The consumer went away: nothing to report to.
                    Ok(Err(CaptureError::Disconnected { .. })) => None,
                    Ok(Err(e)) => Some(e),
                    Err(p) => Some(CaptureError::from_panic("source", p)),
                };
                if let Some(e) = err {
                    *lock(&side.shared.source_error) = Some(e);
                }
                // Dropping `side` closes the ring after the error is stored.
                drop(side);
            })
            .map_err(|e| {
                CaptureError::config("threads", format!("cannot start the source thread: {e}"))
            })?;
        lock(&self.threads).push(("source", handle));
        Ok(())
    }

    /// The settings.
    pub fn config(&self) -> &CaptureConfig {
        &self.config
    }

    fn with_push<T>(
        &self,
        f: impl FnOnce(&mut ProducerSide) -> CaptureResult<T>,
    ) -> CaptureResult<T> {
        let mut push = lock(&self.push);
        match &mut *push {
            PushSide::Open(side) => {
                let r = f(side);
                if let Err(CaptureError::Disconnected { .. }) = &r {
                    *push = PushSide::Closed;
                }
                r
            }
            PushSide::Closed => Err(CaptureError::Closed),
            PushSide::Source(kind) => Err(CaptureError::NotPushSource { source_kind: kind }),
        }
    }

    /// Hands a batch of events (in arrival order) to the capture. Events outside the
    /// sensor reject the whole batch. With [`super::FullPolicy::Block`] this waits while
    /// the ring is full; with `DropNewest` it returns at once, saying how many were dropped.
    ///
    /// A blocking push from the thread that also collects the pairs cannot wait for the
    /// worker while the worker waits for it: it returns [`CaptureError::WouldDeadlock`]
    /// (with how many events were accepted) instead of hanging.
    pub fn push_events(&self, events: &[Event]) -> CaptureResult<PushOutcome> {
        let me = std::thread::current().id();
        let shared = self.shared.clone();
        self.with_push(|side| {
            if let Some(first) = events.first() {
                side.shared.set_anchor(Instant::now(), first.t_us, 1.0);
            }
            side.push_events_or_give_up(events, &mut || {
                shared.pairs_blocked.load(Ordering::Acquire) && *lock(&self.collector) == Some(me)
            })
        })
    }

    /// Publishes an RGB frame as the newest one (never waits).
    pub fn push_rgb(&self, frame: RgbFrame) -> CaptureResult<()> {
        self.with_push(|side| side.push_rgb(frame))
    }

    /// Says the source is finished: a push session accepts nothing more, a replay or
    /// synthetic source stops producing. The remaining windows are still delivered, then
    /// `next_pair` returns `Ok(None)`. Idempotent.
    pub fn close(&self) {
        let mut push = lock(&self.push);
        match &*push {
            PushSide::Open(_) => *push = PushSide::Closed,
            PushSide::Closed => {}
            PushSide::Source(_) => self.shared.stop_source.store(true, Ordering::Relaxed),
        }
    }

    /// Waits up to `timeout` for the next pair.
    ///
    /// `Ok(Some(pair))`: the next window, in order. `Err(CaptureError::Timeout)`: none yet,
    /// call again (the Python layer checks for Ctrl-C between calls). `Ok(None)`: the
    /// source is finished and every window was delivered; the threads are joined. Any
    /// other error (a failed worker or source, a panic) is returned once, after the pairs
    /// before it; later calls return [`CaptureError::Stopped`].
    pub fn next_pair(&self, timeout: Duration) -> CaptureResult<Option<Pair>> {
        *lock(&self.collector) = Some(std::thread::current().id());
        let mut rx = lock(&self.rx);
        if rx.done {
            return match &rx.error {
                Some(reason) => Err(CaptureError::Stopped {
                    reason: reason.clone(),
                }),
                None => Ok(None),
            };
        }
        let Some(chan) = rx.rx.as_ref() else {
            return Ok(None);
        };
        match chan.recv_timeout(timeout) {
            Ok(Ok(closed)) => {
                let pair = self.make_pair(closed);
                if let Some(r) = lock(&self.shared.recorder).as_mut() {
                    r.record_pair(&pair)?;
                }
                Ok(Some(pair))
            }
            Ok(Err(e)) => {
                rx.done = true;
                rx.error = Some(e.to_string());
                rx.rx = None;
                drop(rx);
                self.shutdown();
                Err(e)
            }
            Err(RecvTimeoutError::Timeout) => Err(CaptureError::Timeout { waited: timeout }),
            Err(RecvTimeoutError::Disconnected) => {
                rx.done = true;
                rx.rx = None;
                drop(rx);
                self.join_threads();
                self.finish_recording()?;
                Ok(None)
            }
        }
    }

    /// Iterates over the pairs, waiting as long as needed for each.
    pub fn pairs(&self) -> Pairs<'_> {
        Pairs { session: self }
    }

    fn make_pair(&self, c: Closed) -> Pair {
        let now = Instant::now();
        let (latency_us, from_end) = match self.shared.anchor.get() {
            Some(&(at, t_us, speed)) => {
                let wall_end_s = (c.end_us - t_us) as f64 / speed / 1e6;
                let since_anchor_s = now.saturating_duration_since(at).as_secs_f64()
                    - at.saturating_duration_since(now).as_secs_f64();
                ((since_anchor_s - wall_end_s) * 1e6, true)
            }
            None => (
                now.saturating_duration_since(c.closed_at).as_secs_f64() * 1e6,
                false,
            ),
        };
        let dropped = c.ring_dropped;
        let stats = WindowStats {
            index: c.index,
            events: c.event_count,
            dropped,
            late: c.late,
            late_dropped: c.late_dropped,
            latency_us,
            latency_from_window_end: from_end,
        };
        Pair {
            t_us: c.end_us,
            window: (c.start_us, c.end_us),
            rgb: c.rgb,
            event_frame: c.frames,
            event_count: c.event_count,
            dropped,
            late: c.late,
            stats,
        }
    }

    /// Totals so far; exact (`produced == consumed + dropped`) once `next_pair` returned
    /// `Ok(None)`.
    pub fn stats(&self) -> CaptureStats {
        let RingCounters {
            produced,
            consumed,
            dropped,
            queued,
        } = self.counters.counters();
        CaptureStats {
            produced,
            consumed,
            dropped,
            queued,
            late: self.shared.late.load(Ordering::Acquire),
            late_dropped: self.shared.late_dropped.load(Ordering::Acquire),
            windows: self.shared.windows.load(Ordering::Acquire),
            ring_capacity: self.counters.capacity() as u64,
        }
    }

    fn join_threads(&self) {
        let threads: Vec<_> = lock(&self.threads).drain(..).collect();
        for (_, h) in threads {
            // Bodies catch their panics; a join error cannot carry more than that.
            let _ = h.join();
        }
    }

    /// Writes the summary of the recording, if any, and closes it.
    fn finish_recording(&self) -> CaptureResult<()> {
        match lock(&self.shared.recorder).take() {
            Some(mut r) => r.finish(),
            None => Ok(()),
        }
    }

    fn shutdown(&self) {
        self.shared.cancel.store(true, Ordering::Relaxed);
        *lock(&self.push) = PushSide::Closed;
        lock(&self.rx).rx = None;
        self.join_threads();
        let _ = self.finish_recording();
    }

    /// Stops at once (Ctrl-C): the source and the worker stop, undelivered windows are
    /// discarded, the threads are joined and a recording is closed. Later `next_pair`
    /// calls return `Ok(None)`.
    pub fn stop(&self) {
        {
            let mut rx = lock(&self.rx);
            rx.done = true;
        }
        self.shutdown();
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Iterator over a session's pairs ([`Session::pairs`]).
#[derive(Debug)]
pub struct Pairs<'a> {
    session: &'a Session,
}

impl Iterator for Pairs<'_> {
    type Item = CaptureResult<Pair>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            match self.session.next_pair(Duration::from_millis(100)) {
                Ok(Some(p)) => return Some(Ok(p)),
                Ok(None) => return None,
                Err(e) if e.is_timeout() => continue,
                Err(CaptureError::Stopped { .. }) => return None,
                Err(e) => return Some(Err(e)),
            }
        }
    }
}

/// RGB frames the worker has taken from the producer but not yet shown to the windower.
struct RgbPending {
    rx: RgbRx,
    pending: VecDeque<Tagged>,
}

impl RgbPending {
    /// Takes what the producer published, up to [`RGB_PENDING`] held frames (`all`: no
    /// limit, the stream is finished). A lossy (live) feed keeps the newest frames; a
    /// queue is left to fill, which holds its source back.
    fn pull(&mut self, all: bool) {
        loop {
            if !all && !self.rx.is_lossy() && self.pending.len() >= RGB_PENDING {
                return;
            }
            let Some(f) = self.rx.try_next() else {
                return;
            };
            self.pending.push_back(f);
            if self.rx.is_lossy() {
                // The slot holds one value: the newest. Looking again could spin for as
                // long as a fast writer keeps publishing.
                if self.pending.len() > RGB_PENDING {
                    self.pending.pop_front();
                }
                return;
            }
        }
    }

    /// Feeds `events` (the stream's events `consumed ..`) to the windower, showing each
    /// held frame at its place among them. Returns `Ok(false)` when the receiver is gone.
    fn feed(
        &mut self,
        windower: &mut Windower,
        events: &[Event],
        consumed: u64,
        emit: &mut super::window::Emit<'_>,
    ) -> CaptureResult<bool> {
        let mut done = 0usize;
        while let Some(&(seq, _)) = self.pending.front() {
            let at = seq.saturating_sub(consumed);
            if at > events.len() as u64 {
                break;
            }
            let at = at as usize;
            if at > done {
                if !windower.feed(&events[done..at], emit)? {
                    return Ok(false);
                }
                done = at;
            }
            if let Some((_, f)) = self.pending.pop_front() {
                windower.note_rgb(f);
            }
            // Room again: a queued source may have the next frames of these events.
            self.pull(false);
        }
        if done < events.len() {
            return windower.feed(&events[done..], emit);
        }
        Ok(true)
    }
}

/// The worker: drains the ring, windows, histograms, sends pairs.
fn worker_loop(
    mut events: Consumer,
    rgb: RgbRx,
    mut windower: Windower,
    tx: &SyncSender<Built>,
    shared: &Shared,
) -> CaptureResult<()> {
    let monitor = events.monitor();
    let mut last_dropped = 0u64;
    let mut emit = |mut c: Closed| -> bool {
        let dropped_now = monitor.counters().dropped;
        c.ring_dropped = dropped_now - last_dropped;
        last_dropped = dropped_now;
        shared.late.fetch_add(c.late, Ordering::AcqRel);
        shared
            .late_dropped
            .fetch_add(c.late_dropped, Ordering::AcqRel);
        shared.windows.fetch_add(1, Ordering::AcqRel);
        match tx.try_send(Ok(c)) {
            Ok(()) => true,
            Err(TrySendError::Full(c)) => {
                shared.pairs_blocked.store(true, Ordering::Release);
                let sent = tx.send(c).is_ok();
                shared.pairs_blocked.store(false, Ordering::Release);
                sent
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    };
    let mut rgb = RgbPending {
        rx: rgb,
        pending: VecDeque::with_capacity(RGB_PENDING + 1),
    };
    let mut consumed = 0u64;
    let mut staging = Vec::with_capacity(STAGE_EVENTS);
    let mut backoff = Backoff::default();
    loop {
        if shared.cancel.load(Ordering::Relaxed) {
            return Ok(());
        }
        staging.clear();
        let popped = events.pop_into(&mut staging, STAGE_EVENTS);
        // After the pop: a frame published before these events were pushed is visible
        // now (the pop acquired the ring's tail); its tag places it among them.
        rgb.pull(false);
        if !rgb.feed(&mut windower, &staging, consumed, &mut emit)? {
            return Ok(());
        }
        consumed += popped as u64;
        if popped > 0 {
            backoff.reset();
            continue;
        }
        if events.is_finished() {
            // Nothing more comes: every frame published is shown, then the last windows.
            rgb.pull(true);
            if !rgb.feed(&mut windower, &[], consumed, &mut emit)? {
                return Ok(());
            }
            windower.flush(&mut emit)?;
            if let Some(e) = lock(&shared.source_error).take() {
                return Err(e);
            }
            return Ok(());
        }
        backoff.wait();
    }
}
