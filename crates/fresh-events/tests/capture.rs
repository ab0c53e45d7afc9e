//! End-to-end checks of the capture path: stress, overload, torn frames, replay, errors.
//!
//! The stress test feeds a synthetic sensor of 100 M events/s (sensor time) and checks
//! exact accounting; it prints the achieved rate but asserts none (speed is measured by
//! `cargo bench -p fresh-benches --bench capture`, never by a timed test).

#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use fresh_events::capture::{
    CaptureConfig, CaptureError, FullPolicy, Pace, Pair, RgbFrame, Session, SyntheticSensor,
};
use fresh_events::frames::{self, FrameData, FrameSpec, Windows};
use fresh_events::{Event, SensorSize};

const OPTIMISED: bool = !cfg!(debug_assertions);

/// CPU seconds (user + system) of this process so far, from `/proc/self/stat` (Linux;
/// `None` elsewhere). Clock ticks are assumed to be 100 Hz, the Linux default.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn collect(session: &Session) -> Vec<Pair> {
    let mut out = vec![];
    loop {
        match session.next_pair(Duration::from_millis(50)) {
            Ok(Some(p)) => out.push(p),
            Ok(None) => return out,
            Err(e) if e.is_timeout() => continue,
            Err(e) => panic!("capture failed: {e}"),
        }
    }
}

fn u16_data(p: &Pair) -> &[u16] {
    match &p.event_frame.data {
        FrameData::U16(d) => d,
        other => panic!("expected u16 frames, got {other:?}"),
    }
}

/// A synthetic producer as fast as it goes, blocking policy, histogramming consumer:
/// nothing dropped, produced = consumed, and every window equals a direct frames::build
/// of the same events.
#[test]
fn stress_blocking_every_event_in_its_window() {
    let (w, h) = (320u16, 240u16);
    let duration_us = if OPTIMISED { 1_000_000 } else { 20_000 };
    let sensor = SyntheticSensor::new(w, h, 100_000_000, duration_us, 7);
    let total = sensor.event_count();
    let mut cfg = CaptureConfig::new(SensorSize::new(w, h));
    cfg.ring_capacity = 1 << 20;
    cfg.full_policy = FullPolicy::Block;
    let t = Instant::now();
    let cpu0 = cpu_seconds();
    let session = Session::synthetic(cfg.clone(), sensor.clone(), Pace::AsFastAsPossible).unwrap();
    let pairs = collect(&session);
    let secs = t.elapsed().as_secs_f64();
    let cpu = cpu0.zip(cpu_seconds()).map(|(a, b)| b - a);
    let stats = session.stats();
    let mevs = total as f64 / secs / 1e6;
    // On a shared machine the wall rate depends on other jobs; the rate per two
    // core-seconds actually used is what the pipeline achieves on 2 free cores.
    let mevs_cpu = cpu.map(|c| total as f64 / (c / 2.0) / 1e6);
    eprintln!(
        "stress: {total} events in {secs:.3} s = {mevs:.1} M events/s wall, {cpu:?} CPU s = {:.1} M events/s per 2 core-s, {} windows",
        mevs_cpu.unwrap_or(f64::NAN),
        pairs.len()
    );

    assert_eq!(stats.produced, total);
    assert_eq!(stats.dropped, 0);
    assert_eq!(stats.produced, stats.consumed + stats.dropped);
    assert_eq!(stats.late, 0);
    assert_eq!(pairs.iter().map(|p| p.event_count).sum::<u64>(), total);
    assert_eq!(pairs.len() as i64, (duration_us - 1) / cfg.window_us + 1);
    for (n, p) in pairs.iter().enumerate() {
        let (s, e) = p.window;
        assert_eq!(
            (s, e),
            (n as i64 * cfg.window_us, (n as i64 + 1) * cfg.window_us)
        );
        assert_eq!(p.t_us, e);
        let events = sensor.events(sensor.index_at(s)..sensor.index_at(e).min(total));
        let direct = frames::build(
            &events,
            &FrameSpec {
                width: w,
                height: h,
                windows: Windows::Regular {
                    t0_us: s,
                    window_us: cfg.window_us,
                    count: Some(1),
                },
                mode: cfg.mode,
                warp: None,
            },
        )
        .unwrap();
        assert_eq!(p.event_count, events.len() as u64, "window {n}");
        let FrameData::U16(d) = &direct.data else {
            unreachable!()
        };
        assert!(
            u16_data(p) == &d[..],
            "window {n} differs from frames::build"
        );
    }
}

/// Producer paced in real time, consumer 10× slower, drop policy: the process keeps
/// going, the ring never holds more than its capacity, and every lost event is counted.
#[test]
fn overload_drops_are_counted_exactly() {
    let (w, h) = (128u16, 96u16);
    let rate = if OPTIMISED { 20_000_000 } else { 2_000_000 };
    let mut sensor = SyntheticSensor::new(w, h, rate, 600_000, 3);
    sensor.bar_width_px = 8;
    let total = sensor.event_count();
    let mut cfg = CaptureConfig::new(SensorSize::new(w, h));
    cfg.window_us = 10_000;
    cfg.ring_capacity = 1 << 16;
    cfg.full_policy = FullPolicy::DropNewest;
    cfg.pair_queue = 2;
    let session = Session::synthetic(cfg.clone(), sensor, Pace::RealTime { speed: 1.0 }).unwrap();
    let t = Instant::now();
    let mut pairs = vec![];
    let mut max_queued = 0;
    loop {
        let st = session.stats();
        max_queued = max_queued.max(st.queued);
        assert_eq!(st.ring_capacity, 1 << 16);
        match session.next_pair(Duration::from_millis(50)) {
            Ok(Some(p)) => pairs.push(p),
            Ok(None) => break,
            Err(e) if e.is_timeout() => continue,
            Err(e) => panic!("{e}"),
        }
        // 10× slower than the stream while the producer runs: one 10 ms window per 100 ms.
        if t.elapsed() < Duration::from_millis(600) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let st = session.stats();
    eprintln!("overload: {st:?}, {} pairs", pairs.len());
    assert_eq!(st.produced, total);
    assert!(
        st.dropped > 0,
        "the consumer was slow enough to force drops"
    );
    assert_eq!(st.produced, st.consumed + st.dropped);
    assert!(max_queued <= 1 << 16);
    assert_eq!(pairs.iter().map(|p| p.dropped).sum::<u64>(), st.dropped);
    assert_eq!(
        pairs.iter().map(|p| p.event_count).sum::<u64>(),
        st.consumed
    );
    let mut next = 0;
    for p in &pairs {
        assert_eq!(p.window.0, next, "windows are contiguous even with drops");
        next = p.window.1;
    }
}

/// An RGB producer writing frames whose every byte is its sequence number, as fast as it
/// can, while events flow: every paired frame is uniform.
#[test]
fn paired_rgb_frames_are_never_torn() {
    let cfg = {
        let mut c = CaptureConfig::new(SensorSize::new(64, 48));
        c.window_us = 1_000;
        c
    };
    let session = std::sync::Arc::new(Session::push(cfg).unwrap());
    let s2 = session.clone();
    let writer = std::thread::spawn(move || {
        let mut seq = 0u64;
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(250) {
            seq += 1;
            let f = RgbFrame {
                t_us: seq as i64,
                width: 64,
                height: 48,
                channels: 3,
                data: vec![(seq % 251) as u8; 64 * 48 * 3],
            };
            if s2.push_rgb(f).is_err() {
                break;
            }
        }
        seq
    });
    let mut t_us = 0i64;
    let mut seen = 0;
    while !writer.is_finished() {
        let batch: Vec<Event> = (0..64)
            .map(|i| Event::new(t_us + i, (i % 64) as u16, 0, 1))
            .collect();
        t_us += 64;
        let mut rest = &batch[..];
        loop {
            match session.push_events(rest) {
                Ok(_) => break,
                // This thread also collects: push the rest after collecting.
                Err(CaptureError::WouldDeadlock { accepted, .. }) => {
                    rest = &rest[accepted..];
                    while let Ok(Some(p)) = session.next_pair(Duration::ZERO) {
                        if let Some(f) = &p.rgb {
                            assert!(f.data.iter().all(|&b| b == f.data[0]), "torn RGB frame");
                            seen += 1;
                        }
                    }
                }
                Err(e) => panic!("{e}"),
            }
        }
        while let Ok(Some(p)) = session.next_pair(Duration::ZERO) {
            if let Some(f) = &p.rgb {
                assert!(f.data.iter().all(|&b| b == f.data[0]), "torn RGB frame");
                seen += 1;
            }
        }
    }
    assert!(writer.join().unwrap() > 0);
    session.close();
    for p in collect(&session) {
        if let Some(f) = &p.rgb {
            assert!(f.data.iter().all(|&b| b == f.data[0]), "torn RGB frame");
            seen += 1;
        }
    }
    assert!(seen > 0);
}

/// Real-time replay with RGB at 30 fps: pairs in order, each with the RGB frame of τ_n,
/// latency measured from the wall-clock window end.
#[test]
fn realtime_replay_pairs_rgb_of_tau() {
    let window_us = 33_333;
    let events: Vec<Event> = (0..200_000)
        .map(|i| Event::new(i, (i % 32) as u16, (i % 7) as u16, 1))
        .collect();
    let rgb: Vec<RgbFrame> = (1..=6)
        .map(|k| RgbFrame {
            t_us: k * window_us,
            width: 2,
            height: 1,
            channels: 1,
            data: vec![k as u8; 2],
        })
        .collect();
    let mut cfg = CaptureConfig::new(SensorSize::new(32, 8));
    cfg.window_us = window_us;
    let session = Session::replay(cfg, events, rgb, Pace::RealTime { speed: 1.0 }).unwrap();
    let pairs = collect(&session);
    // Events reach t = 199 999, inside window 6 = [199 998, 233 331).
    assert_eq!(pairs.len(), 7);
    for (n, p) in pairs.iter().enumerate() {
        assert_eq!(p.window, (n as i64 * window_us, (n as i64 + 1) * window_us));
        assert!(p.stats.latency_from_window_end);
        assert!(
            p.stats.latency_us.is_finite() && p.stats.latency_us < 500_000.0,
            "{:?}",
            p.stats
        );
        // The frame of τ_n is published before the events at τ_n that close window n.
        if n < 6 {
            assert_eq!(p.rgb.as_ref().map(|f| f.t_us), Some(p.t_us), "window {n}");
        }
    }
    let st = session.stats();
    assert_eq!(
        (st.produced, st.consumed, st.dropped),
        (200_000, 200_000, 0)
    );
}

/// As fast as possible, with a ring that holds hundreds of windows and a consumer that
/// is slow to collect: the source runs far ahead of the worker, yet every window is
/// paired with the frame of its τ_n (frames travel tagged with their place in the
/// event stream, not through the newest-frame slot). Sparse events (4096-event source
/// batches span 41 frames) check that frames are placed inside a batch, not after it.
#[test]
fn fast_replay_pairs_rgb_of_tau_however_far_ahead_the_source_runs() {
    let window_us = 10_000;
    let n_windows = 300i64;
    // One event every 100 µs: 100 events per window.
    let events: Vec<Event> = (0..n_windows * 100)
        .map(|i| Event::new(i * 100, (i % 32) as u16, (i % 7) as u16, (i % 2) as u8))
        .collect();
    let rgb: Vec<RgbFrame> = (1..n_windows)
        .map(|k| RgbFrame {
            t_us: k * window_us,
            width: 2,
            height: 1,
            channels: 1,
            data: vec![(k % 251) as u8; 2],
        })
        .collect();
    let mut cfg = CaptureConfig::new(SensorSize::new(32, 8));
    cfg.window_us = window_us;
    cfg.ring_capacity = 1 << 20;
    let session = Session::replay(cfg, events, rgb, Pace::AsFastAsPossible).unwrap();
    std::thread::sleep(Duration::from_millis(100)); // the source is done before we start
    let pairs = collect(&session);
    assert_eq!(pairs.len(), n_windows as usize);
    for (n, p) in pairs
        .iter()
        .enumerate()
        .skip(1)
        .take(n_windows as usize - 2)
    {
        let f = p.rgb.as_ref().expect("an RGB frame");
        assert_eq!(f.t_us, p.t_us, "window {n}");
        assert_eq!(f.data[0], ((n + 1) % 251) as u8);
    }
    // Window 0 ends at 10 000: frame 1 is its frame too.
    assert_eq!(pairs[0].rgb.as_ref().map(|f| f.t_us), Some(window_us));
}

/// The synthetic sensor as fast as possible, sparse (10 k events/s, 4096-event batches
/// spanning 12 frames of 30 Hz): each window gets the frame of its τ_n.
#[test]
fn fast_synthetic_pairs_rgb_of_tau() {
    let period = 33_333;
    let mut sensor = SyntheticSensor::new(64, 16, 10_000, 3_000_000, 5);
    sensor.rgb_period_us = Some(period);
    let mut cfg = CaptureConfig::new(SensorSize::new(64, 16));
    cfg.window_us = period;
    cfg.ring_capacity = 1 << 16;
    let session = Session::synthetic(cfg, sensor.clone(), Pace::AsFastAsPossible).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let pairs = collect(&session);
    assert!(pairs.len() >= 89, "{}", pairs.len());
    for p in &pairs[..89] {
        let f = p.rgb.as_ref().expect("an RGB frame");
        assert_eq!(f.t_us, p.t_us);
    }
}

/// One thread pushes (blocking policy) and collects: when the ring is full and the
/// worker waits for that thread to collect, the push says so instead of hanging, and
/// after collecting, the rest goes through. Nothing is lost.
#[test]
fn blocking_push_from_the_collecting_thread_never_hangs() {
    let mut cfg = CaptureConfig::new(SensorSize::new(16, 16));
    cfg.window_us = 10;
    cfg.ring_capacity = 1 << 12;
    cfg.pair_queue = 1;
    let session = Session::push(cfg).unwrap();
    assert!(session.next_pair(Duration::ZERO).unwrap_err().is_timeout());
    let total = 200_000i64;
    let events: Vec<Event> = (0..total)
        .map(|i| Event::new(i, (i % 16) as u16, (i / 16 % 16) as u16, 1))
        .collect();
    let (mut pos, mut refusals, mut pairs) = (0usize, 0u32, 0usize);
    while pos < events.len() {
        let end = (pos + 8192).min(events.len());
        match session.push_events(&events[pos..end]) {
            Ok(out) => {
                assert_eq!(out.dropped, 0);
                pos = end;
            }
            Err(CaptureError::WouldDeadlock { accepted, len }) => {
                assert!(accepted < len);
                pos += accepted;
                refusals += 1;
                while let Ok(Some(_)) = session.next_pair(Duration::from_millis(1)) {
                    pairs += 1;
                }
            }
            Err(e) => panic!("{e}"),
        }
    }
    session.close();
    pairs += collect(&session).len();
    assert!(
        refusals > 0,
        "the ring never filled: the test checks nothing"
    );
    assert_eq!(pairs, (total / 10) as usize);
    let st = session.stats();
    assert_eq!(
        (st.produced, st.consumed, st.dropped),
        (total as u64, total as u64, 0)
    );
}

#[test]
fn push_errors_are_reported_not_swallowed() {
    let session = Session::push(CaptureConfig::new(SensorSize::new(4, 4))).unwrap();
    let e = session
        .push_events(&[Event::new(0, 0, 0, 1), Event::new(1, 9, 0, 1)])
        .unwrap_err();
    assert!(
        matches!(e, CaptureError::OutOfBounds { index: 1, x: 9, .. }),
        "{e}"
    );
    assert_eq!(
        session.stats().produced,
        0,
        "a rejected batch is not pushed"
    );
    let e = session
        .push_rgb(RgbFrame {
            t_us: 0,
            width: 2,
            height: 2,
            channels: 3,
            data: vec![0; 5],
        })
        .unwrap_err();
    assert!(matches!(e, CaptureError::InvalidRgb { .. }), "{e}");
    assert!(
        session
            .next_pair(Duration::from_millis(1))
            .unwrap_err()
            .is_timeout()
    );
    session.push_events(&[Event::new(10, 1, 1, 1)]).unwrap();
    session.close();
    assert!(matches!(
        session.push_events(&[]),
        Err(CaptureError::Closed)
    ));
    let pairs = collect(&session);
    assert_eq!(pairs.len(), 1);
    assert!(session.next_pair(Duration::ZERO).unwrap().is_none());
}

#[test]
fn source_errors_and_panics_surface_on_the_consumer() {
    let cfg = CaptureConfig::new(SensorSize::new(4, 4));
    let chunks = vec![
        Ok(vec![Event::new(0, 0, 0, 1)]),
        Err(CaptureError::config("file", "broken on purpose")),
    ];
    let session = Session::replay_chunks(
        cfg.clone(),
        chunks.into_iter(),
        vec![],
        Pace::AsFastAsPossible,
    )
    .unwrap();
    let mut got = vec![];
    let err = loop {
        match session.next_pair(Duration::from_millis(50)) {
            Ok(Some(p)) => got.push(p),
            Ok(None) => panic!("the error was swallowed"),
            Err(e) if e.is_timeout() => continue,
            Err(e) => break e,
        }
    };
    assert_eq!(got.len(), 1, "the window before the error is delivered");
    assert!(err.to_string().contains("broken on purpose"), "{err}");
    assert!(matches!(
        session.next_pair(Duration::ZERO),
        Err(CaptureError::Stopped { .. })
    ));

    let panicking = std::iter::from_fn(|| -> Option<Result<Vec<Event>, CaptureError>> {
        panic!("decoder bug")
    });
    let session = Session::replay_chunks(cfg, panicking, vec![], Pace::AsFastAsPossible).unwrap();
    let err = loop {
        match session.next_pair(Duration::from_millis(50)) {
            Err(e) if e.is_timeout() => continue,
            other => break other,
        }
    };
    assert!(
        matches!(&err, Err(CaptureError::WorkerPanicked { thread: "source", message }) if message == "decoder bug"),
        "{err:?}"
    );
}

#[test]
fn dropping_a_running_session_joins_its_threads() {
    let sensor = SyntheticSensor::new(64, 64, 10_000_000, 10_000_000, 1);
    let session = Session::synthetic(
        CaptureConfig::new(SensorSize::new(64, 64)),
        sensor,
        Pace::RealTime { speed: 1.0 },
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let t = Instant::now();
    drop(session);
    // Dropping the session stops and joins its threads promptly (a hang guard, not a
    // speed check).
    assert!(t.elapsed() < Duration::from_secs(10));
}
