//! Property tests of event frames against a naive per-event reference.

use fresh_events::Event;
use fresh_events::frames::{
    self, Affine2, FrameData, FrameMode, FrameSpec, Normalization, Windows,
};
use proptest::prelude::*;

const W: u16 = 13;
const H: u16 = 7;

fn stream() -> impl Strategy<Value = Vec<Event>> {
    prop::collection::vec((0i64..5_000, 0u16..W, 0u16..H, 0u8..2), 0..400).prop_map(|mut v| {
        v.sort_by_key(|e| e.0);
        v.into_iter()
            .map(|(t, x, y, p)| Event::new(t, x, y, p))
            .collect()
    })
}

/// Naive reference: (on, off) counts per pixel of one window.
fn reference(events: &[Event], start: i64, end: i64) -> Vec<(i32, i32)> {
    let mut px = vec![(0, 0); W as usize * H as usize];
    for e in events.iter().filter(|e| e.t_us >= start && e.t_us < end) {
        let c = &mut px[e.y as usize * W as usize + e.x as usize];
        if e.p == 1 {
            c.0 += 1;
        } else {
            c.1 += 1;
        }
    }
    px
}

fn spec(mode: FrameMode, windows: Windows) -> FrameSpec {
    FrameSpec {
        width: W,
        height: H,
        windows,
        mode,
        warp: None,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, rng_seed: proptest::test_runner::RngSeed::Fixed(7), ..ProptestConfig::default() })]

    #[test]
    fn every_mode_matches_the_reference(events in stream(), t0 in -300i64..300, window in 1i64..2_000, contrast in 0u8..=255) {
        let windows = Windows::Regular { t0_us: t0, window_us: window, count: None };
        let bounds = windows.bounds(&events).unwrap();
        // Events before t0 are outside every window; the others land in exactly one.
        let inside = events.iter().filter(|e| e.t_us >= t0).count() as u64;
        for mode in [
            FrameMode::Count { wide: false },
            FrameMode::Count { wide: true },
            FrameMode::Fresh { contrast },
            FrameMode::Folded { contrast },
            FrameMode::Polarity,
            FrameMode::Normalized(Normalization::Max),
        ] {
            let f = frames::build(&events, &spec(mode, windows.clone())).unwrap();
            prop_assert_eq!(f.count, bounds.len());
            prop_assert_eq!(f.events_per_frame.iter().sum::<u64>(), inside);
            let plane = W as usize * H as usize * mode.channels();
            for (n, &(s, e)) in bounds.iter().enumerate() {
                let r = reference(&events, s, e);
                for (i, &(on, off)) in r.iter().enumerate() {
                    let net = on - off;
                    match &f.data {
                        FrameData::U16(d) if mode == FrameMode::Polarity => {
                            prop_assert_eq!(d[n * plane + i] as i32, off);
                            prop_assert_eq!(d[n * plane + plane / 2 + i] as i32, on);
                        }
                        FrameData::U16(d) => prop_assert_eq!(d[n * plane + i] as i32, on + off),
                        FrameData::U32(d) => prop_assert_eq!(d[n * plane + i] as i32, on + off),
                        FrameData::U8(d) => {
                            let expect = match mode {
                                FrameMode::Folded { .. } => (127 + contrast as i32 * net.abs()).clamp(127, 255),
                                _ => (127 + contrast as i32 * net).clamp(0, 255),
                            };
                            prop_assert_eq!(d[n * plane + i] as i32, expect);
                        }
                        FrameData::F32(d) => {
                            let max = r.iter().map(|&(a, b)| a + b).max().unwrap_or(0);
                            let expect = if max > 0 { (on + off) as f32 / max as f32 } else { 0.0 };
                            prop_assert!((d[n * plane + i] - expect).abs() < 1e-6);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn identity_warp_changes_nothing(events in stream()) {
        let windows = Windows::Regular { t0_us: 0, window_us: 1_000, count: None };
        let plain = frames::build(&events, &spec(FrameMode::Count { wide: true }, windows.clone())).unwrap();
        let mut warped = spec(FrameMode::Count { wide: true }, windows);
        warped.warp = Some(Affine2::IDENTITY);
        let warped = frames::build(&events, &warped).unwrap();
        prop_assert_eq!(plain.data, warped.data);
        prop_assert_eq!(warped.dropped_outside, 0);
    }
}
