//! `ChunkIter` cuts streams by count and by windows of an external clock.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use fresh_events::io::{self, ChunkBy, ChunkIter, Format, ReadOptions, WriteOptions};
use fresh_events::{Event, SensorSize, Trigger};
use proptest::prelude::*;

fn iter(events: &[Event], triggers: &[Trigger], by: ChunkBy) -> ChunkIter {
    let bytes = io::encode_to_vec(
        Format::Evt3,
        events,
        triggers,
        &WriteOptions::with_sensor(Some(SensorSize::new(64, 64))),
    )
    .unwrap();
    ChunkIter::new(
        io::open_bytes(bytes, Format::Evt3, &ReadOptions::default()).unwrap(),
        by,
    )
    .unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn time_windows_partition_the_stream(
        dts in prop::collection::vec(prop_oneof![0i64..3, 0i64..50_000], 0..400),
        tdts in prop::collection::vec(0i64..80_000, 0..6),
        t0 in 0i64..30_000,
        window in 1i64..20_000,
    ) {
        let mut t = 0;
        let events: Vec<Event> = dts.iter().enumerate().map(|(k, dt)| { t += dt; Event::new(t, (k % 64) as u16, 3, 1) }).collect();
        let mut tt = 0;
        let triggers: Vec<Trigger> = tdts.iter().map(|dt| { tt += dt; Trigger::new(tt, 1, 0) }).collect();
        let mut all_e = Vec::new();
        let mut all_t = Vec::new();
        let mut prev_end: Option<i64> = None;
        for c in iter(&events, &triggers, ChunkBy::Time { t0_us: t0, window_us: window }) {
            let c = c.unwrap();
            if let Some(p) = prev_end {
                prop_assert_eq!(c.t_start_us, p, "windows are contiguous");
                prop_assert_eq!(c.t_end_us - c.t_start_us, window);
                prop_assert_eq!((c.t_start_us - t0).rem_euclid(window), 0, "anchored to t0");
            } else {
                prop_assert!(c.t_end_us <= t0 || (c.t_start_us - t0).rem_euclid(window) == 0);
            }
            for e in &c.chunk.events { prop_assert!(e.t_us >= c.t_start_us && e.t_us < c.t_end_us); }
            for tr in &c.chunk.triggers { prop_assert!(tr.t_us < c.t_end_us); }
            prev_end = Some(c.t_end_us);
            all_e.extend(c.chunk.events);
            all_t.extend(c.chunk.triggers);
        }
        prop_assert_eq!(all_e, events);
        prop_assert_eq!(all_t, triggers);
    }
}

#[test]
fn empty_windows_and_counts() {
    let events = vec![Event::new(5, 0, 0, 1), Event::new(35, 1, 0, 1)];
    let windows: Vec<_> = iter(
        &events,
        &[],
        ChunkBy::Time {
            t0_us: 0,
            window_us: 10,
        },
    )
    .map(|c| c.unwrap())
    .map(|c| (c.t_start_us, c.chunk.events.len()))
    .collect();
    assert_eq!(windows, vec![(0, 1), (10, 0), (20, 0), (30, 1)]);
    let counts: Vec<usize> = iter(&events, &[], ChunkBy::Count(1))
        .map(|c| c.unwrap().chunk.events.len())
        .collect();
    assert_eq!(counts, vec![1, 1]);
    assert!(
        ChunkIter::new(
            io::open_bytes(
                b"% evt 3.0\n".to_vec(),
                Format::Evt3,
                &ReadOptions::default()
            )
            .unwrap(),
            ChunkBy::Count(0)
        )
        .is_err()
    );
}
