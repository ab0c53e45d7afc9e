//! Frames from typed strided columns are bit-identical to frames from the event slice:
//! every mode, with and without a warp, regular windows and frame end times, packed,
//! padded and reordered records, separate columns of other integer widths.

#![allow(clippy::unwrap_used)]

use fresh_events::frames::{self, Affine2, FrameMode, FrameSpec, Frames, Normalization, Windows};
use fresh_events::source::{BLOCK, Column, ColumnType, Columns};
use fresh_events::{Event, EventError};
use proptest::prelude::*;

const W: u16 = 37;
const H: u16 = 23;

const MODES: [FrameMode; 7] = [
    FrameMode::Count { wide: false },
    FrameMode::Count { wide: true },
    FrameMode::Polarity,
    FrameMode::Fresh { contrast: 40 },
    FrameMode::Folded { contrast: 40 },
    FrameMode::Normalized(Normalization::Max),
    FrameMode::Normalized(Normalization::Percentile(90.0)),
];

/// A record layout: its size and the offset and type of t, x, y and p.
#[derive(Clone, Copy, Debug)]
struct Layout {
    size: usize,
    fields: [(usize, ColumnType); 4],
}

const LAYOUTS: [Layout; 4] = [
    // numpy's packed [('t','<i8'),('x','<u2'),('y','<u2'),('p','u1')], itemsize 13.
    Layout {
        size: 13,
        fields: [
            (0, ColumnType::I64),
            (8, ColumnType::U16),
            (10, ColumnType::U16),
            (12, ColumnType::U8),
        ],
    },
    // faery's t u8, x u2, y u2, on ? (packed, 13 bytes).
    Layout {
        size: 13,
        fields: [
            (0, ColumnType::U64),
            (8, ColumnType::U16),
            (10, ColumnType::U16),
            (12, ColumnType::Bool),
        ],
    },
    // A padded 24-byte record in another order with other widths: p i8 (-1/1) @1,
    // x i32 @4, y i16 @10, t i64 @16.
    Layout {
        size: 24,
        fields: [
            (16, ColumnType::I64),
            (4, ColumnType::I32),
            (10, ColumnType::I16),
            (1, ColumnType::I8),
        ],
    },
    // Odd: 15-byte records, t u32 @0, x u8 @4 (W < 256), p u16 @5, y u64 @7.
    Layout {
        size: 15,
        fields: [
            (0, ColumnType::U32),
            (4, ColumnType::U8),
            (7, ColumnType::U64),
            (5, ColumnType::U16),
        ],
    },
];

/// `v` in the little-endian bytes of `ty` (two's complement).
fn put(out: &mut [u8], ty: ColumnType, v: i64) {
    let b = v.to_le_bytes();
    out[..ty.size()].copy_from_slice(&b[..ty.size()]);
}

/// The events as records of `layout`; a signed polarity is written as -1/1.
fn pack(events: &[Event], layout: Layout) -> Vec<u8> {
    let mut bytes = vec![0xA5u8; events.len() * layout.size];
    for (e, r) in events.iter().zip(bytes.chunks_mut(layout.size)) {
        let [t, x, y, p] = layout.fields;
        put(&mut r[t.0..], t.1, e.t_us);
        put(&mut r[x.0..], x.1, e.x as i64);
        put(&mut r[y.0..], y.1, e.y as i64);
        let signed = matches!(p.1, ColumnType::I8 | ColumnType::I16 | ColumnType::I32);
        let pv = match (e.p, signed) {
            (0, true) => -1,
            (v, _) => v as i64,
        };
        put(&mut r[p.0..], p.1, pv);
    }
    bytes
}

fn columns(bytes: &[u8], n: usize, layout: Layout) -> Columns<'_> {
    let col = |(off, ty): (usize, ColumnType)| {
        Column::new(bytes, off, layout.size as isize, n, ty).unwrap()
    };
    let [t, x, y, p] = layout.fields;
    Columns::new(col(t), col(x), col(y), col(p)).unwrap()
}

fn spec(mode: FrameMode, windows: Windows, warp: Option<Affine2>) -> FrameSpec {
    FrameSpec {
        width: W,
        height: H,
        windows,
        mode,
        warp,
    }
}

fn same(a: &Frames, b: &Frames) -> Result<(), TestCaseError> {
    prop_assert_eq!(a, b);
    Ok(())
}

fn stream() -> impl Strategy<Value = Vec<Event>> {
    // Up to 3 blocks, so that windows and gaps straddle block boundaries.
    prop::collection::vec((0i64..20_000, 0u16..W, 0u16..H, 0u8..2), 0..3 * BLOCK).prop_map(
        |mut v| {
            v.sort_by_key(|e| e.0);
            v.into_iter()
                .map(|(t, x, y, p)| Event::new(t, x, y, p))
                .collect()
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, rng_seed: proptest::test_runner::RngSeed::Fixed(22), ..ProptestConfig::default() })]

    #[test]
    fn columns_of_every_layout_give_the_frames_of_the_slice(
        events in stream(),
        t0 in -500i64..500,
        window in 500i64..8_000,
        ends in prop::collection::vec(0i64..25_000, 0..6),
    ) {
        let mut ends = ends;
        ends.sort_unstable();
        let warp = Affine2::new([1.1, 0.05, -2.0, -0.03, 0.9, 1.5]).unwrap();
        let window_sets = [
            Windows::Regular { t0_us: t0, window_us: window, count: None },
            Windows::EndTimes { ends_us: ends, window_us: window },
        ];
        let packed: Vec<Vec<u8>> = LAYOUTS.iter().map(|&l| pack(&events, l)).collect();
        // Separate contiguous columns: t i64, x u16, y i32, p bool.
        let t: Vec<i64> = events.iter().map(|e| e.t_us).collect();
        let x: Vec<u16> = events.iter().map(|e| e.x).collect();
        let y: Vec<i32> = events.iter().map(|e| e.y as i32).collect();
        let p: Vec<u8> = events.iter().map(|e| e.p).collect();
        let p_bool = Column::new(&p, 0, 1, p.len(), ColumnType::Bool).unwrap();
        let separate = Columns::new(
            Column::from_slice(&t),
            Column::from_slice(&x),
            Column::from_slice(&y),
            p_bool,
        ).unwrap();
        for windows in &window_sets {
            for warp in [None, Some(warp)] {
                for mode in MODES {
                    let s = spec(mode, windows.clone(), warp);
                    let native = frames::build(&events, &s).unwrap();
                    for (bytes, &layout) in packed.iter().zip(&LAYOUTS) {
                        let got = frames::build_from(&columns(bytes, events.len(), layout), &s).unwrap();
                        same(&got, &native)?;
                    }
                    same(&frames::build_from(&separate, &s).unwrap(), &native)?;
                }
            }
        }
    }
}

/// Sorted random-ish events over several blocks.
fn many(n: usize) -> Vec<Event> {
    (0..n as i64)
        .map(|i| {
            let h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 20;
            Event::new(
                i * 3,
                (h % W as u64) as u16,
                (h / 64 % H as u64) as u16,
                (h & 1) as u8,
            )
        })
        .collect()
}

fn regular() -> Windows {
    Windows::Regular {
        t0_us: 0,
        window_us: 1000,
        count: None,
    }
}

#[test]
fn strided_views_read_the_same_events() {
    let events = many(5 * BLOCK + 3);
    let layout = LAYOUTS[0];
    let bytes = pack(&events, layout);
    // Every other record, as `arr[::2]` of a packed array (stride 26).
    let half: Vec<Event> = events.iter().step_by(2).copied().collect();
    let n = half.len();
    let col = |(off, ty): (usize, ColumnType)| Column::new(&bytes, off, 26, n, ty).unwrap();
    let [t, x, y, p] = layout.fields;
    let cols = Columns::new(col(t), col(x), col(y), col(p)).unwrap();
    let s = spec(FrameMode::Polarity, regular(), None);
    assert_eq!(
        frames::build_from(&cols, &s).unwrap(),
        frames::build(&half, &s).unwrap()
    );
    // A broadcast polarity column (stride 0) is all ON.
    let on = [1u8];
    let p_all = Column::new(&on, 0, 0, n, ColumnType::U8).unwrap();
    let cols = Columns::new(col(t), col(x), col(y), p_all).unwrap();
    let all_on: Vec<Event> = half
        .iter()
        .map(|e| Event::new(e.t_us, e.x, e.y, 1))
        .collect();
    assert_eq!(
        frames::build_from(&cols, &s).unwrap(),
        frames::build(&all_on, &s).unwrap()
    );
}

#[test]
fn errors_are_those_of_the_slice_and_name_unfit_values() {
    let mut events = many(4 * BLOCK);
    events[BLOCK + 5].t_us = events[BLOCK + 4].t_us - 1;
    let t: Vec<i64> = events.iter().map(|e| e.t_us).collect();
    let mut x: Vec<i32> = events.iter().map(|e| e.x as i32).collect();
    let y: Vec<u16> = events.iter().map(|e| e.y).collect();
    let p: Vec<u8> = events.iter().map(|e| e.p).collect();
    for warp in [None, Some(Affine2::IDENTITY)] {
        let s = spec(FrameMode::Fresh { contrast: 1 }, regular(), warp);
        let bytes = x_bytes(&x);
        let (xc, tc, yc, pc) = cols_of(&bytes, &t, &y, &p);
        let e = frames::build_from(&Columns::new(tc, xc, yc, pc).unwrap(), &s).unwrap_err();
        assert!(
            matches!(e, EventError::Unsorted { index, .. } if index == (BLOCK + 5) as u64),
            "{e:?}"
        );
        // A negative x before the unsorted event is named first, never wrapped around.
        x[BLOCK] = -1;
        let bytes = x_bytes(&x);
        let (xc, tc, yc, pc) = cols_of(&bytes, &t, &y, &p);
        let e = frames::build_from(&Columns::new(tc, xc, yc, pc).unwrap(), &s).unwrap_err();
        assert!(
            e.to_string().contains(&format!("event {BLOCK} has x = -1")),
            "{e}"
        );
        x[BLOCK] = 70_000;
        let bytes = x_bytes(&x);
        let (xc, tc, yc, pc) = cols_of(&bytes, &t, &y, &p);
        let e = frames::build_from(&Columns::new(tc, xc, yc, pc).unwrap(), &s).unwrap_err();
        assert!(
            e.to_string()
                .contains(&format!("event {BLOCK} has x = 70000")),
            "{e}"
        );
        x[BLOCK] = events[BLOCK].x as i32;
    }
    // Outside the frame (no warp): the slice's error, with the event's index.
    x[7] = W as i32;
    let bytes = x_bytes(&x);
    let (xc, tc, yc, pc) = cols_of(&bytes, &t, &y, &p);
    let s = spec(FrameMode::Count { wide: false }, regular(), None);
    let e = frames::build_from(&Columns::new(tc, xc, yc, pc).unwrap(), &s).unwrap_err();
    assert!(
        matches!(e, EventError::OutOfBounds { index: 7, .. }),
        "{e:?}"
    );
    // An unfit value outside every window is found too.
    let mut x: Vec<i32> = events.iter().map(|e| e.x as i32).collect();
    x[0] = -3;
    let bytes = x_bytes(&x);
    let (xc, tc, yc, pc) = cols_of(&bytes, &t, &y, &p);
    let s = spec(
        FrameMode::Count { wide: false },
        Windows::EndTimes {
            ends_us: vec![5_000],
            window_us: 100,
        },
        None,
    );
    let e = frames::build_from(&Columns::new(tc, xc, yc, pc).unwrap(), &s).unwrap_err();
    assert!(e.to_string().contains("event 0 has x = -3"), "{e}");
}

fn x_bytes(x: &[i32]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn cols_of<'a>(
    xb: &'a [u8],
    t: &'a [i64],
    y: &'a [u16],
    p: &'a [u8],
) -> (Column<'a>, Column<'a>, Column<'a>, Column<'a>) {
    (
        Column::new(xb, 0, 4, t.len(), ColumnType::I32).unwrap(),
        Column::from_slice(t),
        Column::from_slice(y),
        Column::from_slice(p),
    )
}

#[test]
fn the_fused_indexing_of_one_type_coordinates_checks_like_the_slice() {
    let mut events = many(3 * BLOCK);
    events[2 * BLOCK + 1].t_us = events[2 * BLOCK].t_us - 1;
    let t: Vec<i64> = events.iter().map(|e| e.t_us).collect();
    let mut x: Vec<i32> = events.iter().map(|e| e.x as i32).collect();
    let mut y: Vec<i32> = events.iter().map(|e| e.y as i32).collect();
    let p: Vec<i8> = events.iter().map(|e| 2 * e.p as i8 - 1).collect();
    let build = |x: &[i32], y: &[i32], mode| {
        let cols = Columns::new(
            Column::from_slice(&t),
            Column::from_slice(x),
            Column::from_slice(y),
            Column::from_slice(&p),
        )
        .unwrap();
        frames::build_from(&cols, &spec(mode, regular(), None))
    };
    let e = build(&x, &y, FrameMode::Polarity).unwrap_err();
    assert!(
        matches!(e, EventError::Unsorted { index, .. } if index == (2 * BLOCK + 1) as u64),
        "{e:?}"
    );
    y[BLOCK + 3] = -2;
    let e = build(&x, &y, FrameMode::Polarity).unwrap_err();
    assert!(e.to_string().contains("has y = -2"), "{e}");
    y[BLOCK + 3] = events[BLOCK + 3].y as i32;
    x[5] = W as i32;
    let e = build(&x, &y, FrameMode::Count { wide: true }).unwrap_err();
    assert!(
        matches!(e, EventError::OutOfBounds { index: 5, .. }),
        "{e:?}"
    );
    // Sorted and inside: the slice's frames, polarity from -1/1.
    let sorted = many(3 * BLOCK);
    let t: Vec<i64> = sorted.iter().map(|e| e.t_us).collect();
    let x: Vec<i32> = sorted.iter().map(|e| e.x as i32).collect();
    let cols = Columns::new(
        Column::from_slice(&t),
        Column::from_slice(&x),
        Column::from_slice(&y),
        Column::from_slice(&p),
    )
    .unwrap();
    for mode in MODES {
        let s = spec(mode, regular(), None);
        assert_eq!(
            frames::build_from(&cols, &s).unwrap(),
            frames::build(&sorted, &s).unwrap(),
            "{mode:?}"
        );
    }
}
