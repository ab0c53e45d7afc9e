//! `write → read` is exact for every writer (EVT3, EVT2, CSV, NPY), triggers included
//! where the format has them, for random streams with huge timestamps.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use fresh_events::io::{self, Chunk, Format, ReadOptions, WriteOptions};
use fresh_events::{Event, SensorSize, Trigger};
use proptest::prelude::*;

/// Sorted random events on a sensor: runs of equal time and row (so that the EVT3 vector
/// words are exercised), gaps of any size from `t0`.
fn stream(max_t0: i64) -> impl Strategy<Value = (SensorSize, Vec<Event>, Vec<Trigger>)> {
    (1u16..=1280, 1u16..=720, 0..max_t0).prop_flat_map(move |(w, h, t0)| {
        let ev = prop::collection::vec(
            (
                prop_oneof![Just(0i64), 0i64..5, 0i64..100_000, 0i64..(1 << 26)],
                0..w,
                0..h,
                0u8..2,
                1usize..6,
                0u16..3,
            ),
            0..120,
        );
        let tr = prop::collection::vec(
            (prop_oneof![0i64..1000, 0i64..(1 << 30)], 0u8..16, 0u8..2),
            0..8,
        );
        (Just(SensorSize::new(w, h)), Just(t0), ev, tr).prop_map(|(s, t0, ev, tr)| {
            let mut t = t0;
            let mut events = Vec::new();
            for (dt, x, y, p, run, stride) in ev {
                t += dt;
                // A run on one row with increasing x (a vector), clipped to the sensor.
                let mut xx = x;
                for _ in 0..run {
                    if xx >= s.width {
                        break;
                    }
                    events.push(Event::new(t, xx, y, p));
                    xx += 1 + stride * 5;
                }
            }
            let mut tt = t0;
            let triggers = tr
                .into_iter()
                .map(|(dt, id, v)| {
                    tt += dt;
                    Trigger::new(tt, id, v)
                })
                .collect();
            (s, events, triggers)
        })
    })
}

fn read_back(bytes: Vec<u8>, format: Format) -> Chunk {
    let mut d = io::open_bytes(bytes, format, &ReadOptions::default()).unwrap();
    let mut c = Chunk::default();
    // Odd chunk sizes exercise the resumable decoding.
    while d.decode(7, &mut c).unwrap() {}
    c
}

fn roundtrip(format: Format, sensor: SensorSize, events: &[Event], triggers: &[Trigger]) {
    let opts = WriteOptions::with_sensor(Some(sensor));
    let bytes = io::encode_to_vec(format, events, triggers, &opts).unwrap();
    let c = read_back(bytes.clone(), format);
    assert_eq!(c.events, events, "{format}: events differ");
    if matches!(format, Format::Evt3 | Format::Evt2) {
        assert_eq!(c.triggers, triggers, "{format}: triggers differ");
    }
    // Through a file, with format detection, gives the same.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(format!(
        "s.{}",
        if matches!(format, Format::Evt2 | Format::Evt3) {
            "raw"
        } else {
            format.name()
        }
    ));
    io::write(&path, format, events, triggers, &opts).unwrap();
    assert_eq!(
        std::fs::read(&path).unwrap(),
        bytes,
        "{format}: file and memory encodings differ"
    );
    if !events.is_empty() {
        let (s, f, whole) = io::read(&path, &ReadOptions::default()).unwrap();
        assert_eq!(f, format);
        assert_eq!(whole.events, events);
        if matches!(format, Format::Evt3 | Format::Evt2) {
            assert_eq!(s, Some(sensor));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn evt3_roundtrip((s, ev, tr) in stream(1 << 36)) {
        roundtrip(Format::Evt3, s, &ev, &tr);
    }

    #[test]
    fn evt2_roundtrip((s, ev, tr) in stream(1 << 50)) {
        roundtrip(Format::Evt2, s, &ev, &tr);
    }

    #[test]
    fn csv_roundtrip((s, ev, _tr) in stream(i64::MAX / 4)) {
        roundtrip(Format::Csv, s, &ev, &[]);
    }

    #[test]
    fn npy_roundtrip((s, ev, _tr) in stream(i64::MAX / 4)) {
        roundtrip(Format::Npy, s, &ev, &[]);
    }
}

#[test]
fn evt3_wraps_many_times() {
    let s = SensorSize::new(640, 480);
    let ev: Vec<Event> = (0..50)
        .map(|k| Event::new(k * (3 << 24) + 17, 5, 6, (k % 2) as u8))
        .collect();
    let tr = vec![Trigger::new(1 << 25, 3, 1), Trigger::new(200 << 24, 0, 0)];
    roundtrip(Format::Evt3, s, &ev, &tr);
    // Beyond the limit the writer refuses instead of writing megabytes of wraps.
    let err = io::encode_to_vec(
        Format::Evt3,
        &[Event::new(1 << 41, 0, 0, 1)],
        &[],
        &WriteOptions::with_sensor(Some(s)),
    );
    assert!(err.is_err());
}

#[test]
fn evt2_unix_epoch_timestamps() {
    let s = SensorSize::new(640, 480);
    let t0 = 1_605_537_493_718_345;
    let ev: Vec<Event> = (0..100)
        .map(|k| Event::new(t0 + k * 997, (k % 640) as u16, 1, 1))
        .collect();
    roundtrip(Format::Evt2, s, &ev, &[Trigger::new(t0 + 5, 31, 1)]);
}

#[test]
fn encoders_reject_bad_input() {
    let s = Some(SensorSize::new(10, 10));
    let o = WriteOptions::with_sensor(s);
    for f in [Format::Evt3, Format::Evt2] {
        assert!(
            io::encode_to_vec(
                f,
                &[Event::new(5, 0, 0, 1), Event::new(4, 0, 0, 1)],
                &[],
                &o
            )
            .is_err()
        );
        assert!(io::encode_to_vec(f, &[Event::new(5, 10, 0, 1)], &[], &o).is_err());
        assert!(io::encode_to_vec(f, &[], &[], &WriteOptions::with_sensor(None)).is_err());
    }
}

#[test]
fn npy_is_what_numpy_writes() {
    let bytes = io::encode_to_vec(
        Format::Npy,
        &[Event::new(1, 2, 3, 1)],
        &[],
        &WriteOptions::with_sensor(None),
    )
    .unwrap();
    let text = String::from_utf8_lossy(&bytes[10..bytes.len() - 16]).into_owned();
    assert!(
        text.contains(
            "'descr': [('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|u1'), ('', '|V3')]"
        ),
        "{text}"
    );
    assert_eq!(bytes.len() % 16, 0);
    assert_eq!((bytes.len() - 16) % 64, 0);
}
