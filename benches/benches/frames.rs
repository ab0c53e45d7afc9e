//! Event frames from a synthetic stream: the FRESH-size sensor (800×720), uniform random
//! events, 1/30 s windows, in each mode; one thread and all threads.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use fresh_benches::uniform_events;
use fresh_events::frames::{self, FrameMode, FrameSpec, Normalization, Windows};

fn bench_frames(c: &mut Criterion) {
    let n = 5_000_000;
    let duration_us = 1_000_000;
    let events = uniform_events(n, 800, 720, duration_us, 7);
    let mut group = c.benchmark_group("frames_800x720_30fps");
    group.throughput(Throughput::Elements(n as u64));
    group.sample_size(10);
    let modes = [
        ("count", FrameMode::Count { wide: false }),
        ("fresh", FrameMode::Fresh { contrast: 127 }),
        ("folded", FrameMode::Folded { contrast: 127 }),
        ("normalized", FrameMode::Normalized(Normalization::Max)),
        ("polarity", FrameMode::Polarity),
    ];
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    for (name, mode) in modes {
        let spec = FrameSpec {
            width: 800,
            height: 720,
            windows: Windows::Regular {
                t0_us: 0,
                window_us: frames::DEFAULT_WINDOW_US,
                count: None,
            },
            mode,
            warp: None,
        };
        group.bench_with_input(BenchmarkId::new("all_threads", name), &spec, |b, spec| {
            b.iter(|| frames::build(&events, spec).expect("frames"))
        });
        group.bench_with_input(BenchmarkId::new("one_thread", name), &spec, |b, spec| {
            b.iter(|| one.install(|| frames::build(&events, spec).expect("frames")))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_frames);
criterion_main!(benches);
