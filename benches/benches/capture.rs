//! Capture path benchmarks.
//!
//! - `ring/*`: push + pop of batches of 4096 events from a producer thread to a consumer
//!   thread, for the capture ring, `rtrb` and `crossbeam_queue::ArrayQueue`, same run;
//! - `pipeline/synthetic_*`: synthetic producer → ring → windowed `Count` frames at 30 Hz
//!   (33 333 µs windows of sensor time), as fast as possible, events per second; the
//!   synthetic sensor computes a hash per event, so its own generation rate (one core)
//!   bounds this one;
//! - `pipeline/replay_*`: the same stream generated beforehand and replayed from memory
//!   (the source only copies and pushes): the capture path's own throughput;
//! - `latency`: a real-time paced synthetic source; p50 / p99 / max of the delay from each
//!   window's end on the wall clock to the pair's delivery (printed, not a criterion
//!   measurement).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput};
use fresh_events::capture::ring::ring;
use fresh_events::capture::{CaptureConfig, FullPolicy, Pace, Session, SyntheticSensor};
use fresh_events::{Event, SensorSize};

const BATCH: usize = 4096;
const BATCHES: usize = 256;
const CAPACITY: usize = 1 << 16;

fn batch() -> Vec<Event> {
    fresh_benches::uniform_events(BATCH, 640, 480, 1_000, 1)
}

/// Sends `BATCHES` batches through the capture ring; returns the elapsed time.
fn run_fresh(b: &[Event]) -> Duration {
    let (mut p, mut c) = ring(CAPACITY, FullPolicy::Block).expect("ring");
    let t = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| {
            for _ in 0..BATCHES {
                p.push(b).expect("push");
            }
            drop(p);
        });
        let mut out = Vec::with_capacity(CAPACITY);
        let mut got = 0;
        while got < BATCH * BATCHES {
            out.clear();
            let n = c.pop_into(&mut out, CAPACITY);
            if n == 0 {
                std::thread::yield_now();
            }
            black_box(&out);
            got += n;
        }
    });
    t.elapsed()
}

fn run_rtrb(b: &[Event]) -> Duration {
    let (mut p, mut c) = rtrb::RingBuffer::<Event>::new(CAPACITY);
    let t = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| {
            for _ in 0..BATCHES {
                let mut rest = b;
                while !rest.is_empty() {
                    let n = p.slots().min(rest.len());
                    if n == 0 {
                        std::thread::yield_now();
                        continue;
                    }
                    let chunk = p.write_chunk_uninit(n).expect("slots");
                    chunk.fill_from_iter(rest[..n].iter().copied());
                    rest = &rest[n..];
                }
            }
        });
        let mut out = Vec::with_capacity(CAPACITY);
        let mut got = 0;
        while got < BATCH * BATCHES {
            let n = c.slots();
            if n == 0 {
                std::thread::yield_now();
                continue;
            }
            let chunk = c.read_chunk(n).expect("slots");
            let (a, bb) = chunk.as_slices();
            out.clear();
            out.extend_from_slice(a);
            out.extend_from_slice(bb);
            chunk.commit_all();
            black_box(&out);
            got += n;
        }
    });
    t.elapsed()
}

fn run_crossbeam(b: &[Event]) -> Duration {
    let q = crossbeam_queue::ArrayQueue::<Event>::new(CAPACITY);
    let t = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| {
            for _ in 0..BATCHES {
                for &e in b {
                    while q.push(e).is_err() {
                        std::hint::spin_loop();
                    }
                }
            }
        });
        let mut out = Vec::with_capacity(CAPACITY);
        let mut got = 0;
        while got < BATCH * BATCHES {
            out.clear();
            while let Some(e) = q.pop() {
                out.push(e);
                if out.len() == CAPACITY {
                    break;
                }
            }
            if out.is_empty() {
                std::thread::yield_now();
            }
            got += out.len();
            black_box(&out);
        }
    });
    t.elapsed()
}

fn ring_benches(c: &mut Criterion) {
    let b = batch();
    let mut g = c.benchmark_group("ring");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements((BATCH * BATCHES) as u64));
    type Run = fn(&[Event]) -> Duration;
    let runs: [(&str, Run); 3] = [
        ("fresh", run_fresh),
        ("rtrb", run_rtrb),
        ("crossbeam_array_queue", run_crossbeam),
    ];
    for (name, run) in runs {
        g.bench_function(BenchmarkId::new("push_pop_4096", name), |bench| {
            bench.iter_custom(|iters| (0..iters).map(|_| run(&b)).sum())
        });
    }
    g.finish();
}

/// Where a pipeline bench's events come from.
#[derive(Clone, Copy)]
enum Source {
    /// The synthetic sensor, generating (hashing) each event on the source thread.
    Synthetic,
    /// The same events generated beforehand, replayed from memory.
    Replay,
}

fn pipeline_benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(5));
    for (source, name) in [
        (Source::Synthetic, "synthetic_30hz_count"),
        (Source::Replay, "replay_30hz_count"),
    ] {
        for (w, h) in [(320u16, 240u16), (800, 720)] {
            let sensor = SyntheticSensor::new(w, h, 100_000_000, 300_000, 5);
            let total = sensor.event_count();
            let events = match source {
                Source::Replay => sensor.events(0..total),
                Source::Synthetic => Vec::new(),
            };
            g.throughput(Throughput::Elements(total));
            g.bench_function(BenchmarkId::new(name, format!("{w}x{h}")), |bench| {
                bench.iter_custom(|iters| {
                    let mut spent = Duration::ZERO;
                    for _ in 0..iters {
                        let mut cfg = CaptureConfig::new(SensorSize::new(w, h));
                        cfg.ring_capacity = 1 << 20;
                        // Outside the timing: the replay owns its events.
                        let copy = matches!(source, Source::Replay).then(|| events.clone());
                        let t = Instant::now();
                        let s = match copy {
                            Some(ev) => Session::replay(cfg, ev, vec![], Pace::AsFastAsPossible),
                            None => Session::synthetic(cfg, sensor.clone(), Pace::AsFastAsPossible),
                        }
                        .expect("session");
                        let n: u64 = s.pairs().map(|p| p.expect("pair").event_count).sum();
                        spent += t.elapsed();
                        assert_eq!(n, total);
                    }
                    spent
                })
            });
        }
    }
    g.finish();
}

/// Real-time paced synthetic source: window-end → delivery latency percentiles.
fn latency_report() {
    let rate = 20_000_000;
    for (w, h) in [(320u16, 240u16), (800, 720)] {
        let sensor = SyntheticSensor::new(w, h, rate, 2_000_000, 9);
        let cfg = CaptureConfig::new(SensorSize::new(w, h));
        let s = Session::synthetic(cfg, sensor, Pace::RealTime { speed: 1.0 }).expect("session");
        let mut lat: Vec<f64> = s
            .pairs()
            .map(|p| p.expect("pair").stats.latency_us)
            .collect();
        lat.sort_by(f64::total_cmp);
        let pct = |q: f64| lat[((q * (lat.len() - 1) as f64).round() as usize).min(lat.len() - 1)];
        println!(
            "latency {w}x{h} at {} M events/s real time, {} windows: p50 {:.0} us, p99 {:.0} us, max {:.0} us (window end on the wall clock -> next_pair)",
            rate / 1_000_000,
            lat.len(),
            pct(0.5),
            pct(0.99),
            pct(1.0)
        );
    }
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    ring_benches(&mut c);
    pipeline_benches(&mut c);
    latency_report();
    c.final_summary();
}
