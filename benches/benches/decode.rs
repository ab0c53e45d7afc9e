//! Decoding throughput of the event file decoders on a synthetic stream.
//!
//! The stream: `uniform_events` on 800×720 at 5 M events/s (the density of the PEERS.md
//! test stream: 50 M events over 10 s), encoded in memory by fresh's own encoders (DAT,
//! which fresh does not write, by hand in its `Event2d` layout), then decoded through
//! `open_bytes` in chunks of 2^20 events. Criterion reports events/s.
//! The copy of the input handed to `open_bytes` is made in the untimed setup: its page
//! faults cost more than the decoding on this VM and are not the decoder's work.

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use fresh_benches::uniform_events;
use fresh_events::SensorSize;
use fresh_events::io::{self, Chunk, Format, ReadOptions, WriteOptions};

const N: usize = 5_000_000;

fn decode_all(bytes: Vec<u8>, format: Format) -> usize {
    let mut d = io::open_bytes(bytes, format, &ReadOptions::default()).expect("open");
    let mut chunk = Chunk::default();
    let mut n = 0;
    while d.decode(1 << 20, &mut chunk).expect("decode") {
        n += chunk.events.len();
        chunk.clear();
    }
    n
}

/// A DAT file of `events` (fresh writes no DAT: the `Event2d` layout by hand).
fn dat_bytes(events: &[fresh_events::Event]) -> Vec<u8> {
    let mut v =
        b"% Data file containing Event2d events\n% Version 2\n% Height 720\n% Width 800\n".to_vec();
    v.extend_from_slice(&[0, 8]);
    for e in events {
        v.extend_from_slice(&(e.t_us as u32).to_le_bytes());
        let d = e.x as u32 | ((e.y as u32) << 14) | ((e.p as u32) << 28);
        v.extend_from_slice(&d.to_le_bytes());
    }
    v
}

fn bench_decode(c: &mut Criterion) {
    let events = uniform_events(N, 800, 720, 1_000_000, 42);
    let opts = WriteOptions::with_sensor(Some(SensorSize::new(800, 720)));
    let mut group = c.benchmark_group("decode");
    group.sample_size(10);
    group.throughput(Throughput::Elements(N as u64));
    for format in [
        Format::Evt3,
        Format::Evt2,
        Format::Dat,
        Format::Npy,
        Format::Csv,
    ] {
        let bytes = if format == Format::Dat {
            dat_bytes(&events)
        } else {
            io::encode_to_vec(format, &events, &[], &opts).expect("encode")
        };
        assert_eq!(decode_all(bytes.clone(), format), N);
        eprintln!("{format}: {:.2} bytes/event", bytes.len() as f64 / N as f64);
        group.bench_function(format.name(), |b| {
            b.iter_batched(
                || bytes.clone(),
                |v| decode_all(v, format),
                BatchSize::PerIteration,
            )
        });
    }
    group.finish();
}

fn bench_encode(c: &mut Criterion) {
    let events = uniform_events(N, 800, 720, 1_000_000, 42);
    let opts = WriteOptions::with_sensor(Some(SensorSize::new(800, 720)));
    let mut group = c.benchmark_group("encode");
    group.sample_size(10);
    group.throughput(Throughput::Elements(N as u64));
    for format in [Format::Evt3, Format::Evt2] {
        group.bench_function(format.name(), |b| {
            b.iter(|| io::encode_to_vec(format, &events, &[], &opts).expect("encode"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_decode, bench_encode);
criterion_main!(benches);
