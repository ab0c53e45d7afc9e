//! Decoding the real recordings of `shared/data/events` to the values of its README.
//!
//! The data lives beside the repository (`<repo>/../shared/data/events` in CI); it is
//! found by walking up from this crate's directory.
//!
//! Golden digests: `tests/golden/decoded.txt` holds, per file, the FNV-1a 64-bit hash of
//! the decoded stream, hashing for each event in order the 13 bytes `t` (i64 LE), `x`
//! (u16 LE), `y` (u16 LE), `p` (u8). Set `FRESH_PRINT_DIGESTS=1` to print them.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use fresh_events::io::{self, Chunk, Format, ReadOptions};

/// The real event files: `$FRESH_SHARED_DATA/events`, else `shared/data/events` in an
/// ancestor of the crate. Without them the tests are skipped with a message, unless
/// `FRESH_REQUIRE_SHARED_DATA=1` (CI) makes that a failure.
fn data_dir() -> Option<PathBuf> {
    let start = Path::new(env!("CARGO_MANIFEST_DIR"));
    let from_env = std::env::var_os("FRESH_SHARED_DATA").map(|d| PathBuf::from(d).join("events"));
    let found = from_env
        .into_iter()
        .chain(start.ancestors().map(|dir| dir.join("shared/data/events")))
        .find(|c| c.is_dir());
    if found.is_none() {
        let msg = format!(
            "no real event files: neither $FRESH_SHARED_DATA/events nor shared/data/events in \
             an ancestor of {} (the shared data lies beside the checkout, <repo>/../shared/data)",
            start.display()
        );
        assert!(
            std::env::var_os("FRESH_REQUIRE_SHARED_DATA").is_none(),
            "{msg}; FRESH_REQUIRE_SHARED_DATA is set"
        );
        eprintln!("skipped: {msg}");
    }
    found
}

/// FNV-1a 64 over (t i64 LE, x u16 LE, y u16 LE, p u8) of each event.
fn digest(chunk: &Chunk) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for e in &chunk.events {
        let mut rec = [0u8; 13];
        rec[..8].copy_from_slice(&e.t_us.to_le_bytes());
        rec[8..10].copy_from_slice(&e.x.to_le_bytes());
        rec[10..12].copy_from_slice(&e.y.to_le_bytes());
        rec[12] = e.p;
        for b in rec {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

fn golden(name: &str) -> u64 {
    let text = include_str!("golden/decoded.txt");
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        if it.next() == Some(name) {
            let hex = it.next().expect("digest after the name");
            return u64::from_str_radix(hex.trim_start_matches("0x"), 16).expect("hex digest");
        }
    }
    panic!("no golden digest for {name} in tests/golden/decoded.txt");
}

struct Expect {
    name: &'static str,
    format: Format,
    count: usize,
    first: i64,
    last: i64,
    /// Positive share in percent with two decimals, if the README gives it.
    positive_pct: Option<f64>,
    monotonic: bool,
}

fn check(x: Expect) {
    let Some(dir) = data_dir() else { return };
    let path = dir.join(x.name);
    assert_eq!(io::detect_format(&path).unwrap(), x.format, "{}", x.name);
    // Small chunks exercise the resumable decoding.
    let mut d = io::open(&path, &ReadOptions::default()).unwrap();
    let mut chunk = Chunk::default();
    while d.decode(997, &mut chunk).unwrap() {}
    let (_, _, whole) = io::read(&path, &ReadOptions::default()).unwrap();
    assert_eq!(
        whole.events, chunk.events,
        "{}: chunked and whole decoding differ",
        x.name
    );
    let ev = &chunk.events;
    assert_eq!(ev.len(), x.count, "{}: event count", x.name);
    assert_eq!(ev.first().unwrap().t_us, x.first, "{}: first t", x.name);
    assert_eq!(ev.last().unwrap().t_us, x.last, "{}: last t", x.name);
    if let Some(p) = x.positive_pct {
        let pos = ev.iter().filter(|e| e.p == 1).count() as f64 / ev.len() as f64 * 100.0;
        assert!(
            (pos - p).abs() < 0.005,
            "{}: positive share {pos:.4} % vs {p} %",
            x.name
        );
    }
    if x.monotonic {
        assert!(
            ev.windows(2).all(|w| w[0].t_us <= w[1].t_us),
            "{}: timestamps decrease",
            x.name
        );
    }
    let h = digest(&chunk);
    if std::env::var_os("FRESH_PRINT_DIGESTS").is_some() {
        println!("{} {h:016x}", x.name);
    }
    assert_eq!(
        h,
        golden(x.name),
        "{}: decoded stream differs from the golden digest",
        x.name
    );
}

#[test]
fn evt3_a_matches_openeb() {
    check(Expect {
        name: "evt3_1280x720_a.raw",
        format: Format::Evt3,
        count: 219_596,
        first: 11_718_656,
        last: 11_727_457,
        positive_pct: Some(52.61),
        monotonic: true,
    });
}

#[test]
fn evt3_b() {
    check(Expect {
        name: "evt3_1280x720_b.raw",
        format: Format::Evt3,
        count: 5_000,
        first: 5_840_504,
        last: 5_885_714,
        positive_pct: None,
        monotonic: true,
    });
}

#[test]
fn evt2_a() {
    check(Expect {
        name: "evt2_640x480_a.raw",
        format: Format::Evt2,
        count: 539_481,
        first: 1_317_888,
        last: 1_367_888,
        positive_pct: Some(68.19),
        monotonic: false,
    });
}

#[test]
fn evt2_b() {
    check(Expect {
        name: "evt2_640x480_b.raw",
        format: Format::Evt2,
        count: 521_252,
        first: 913_716_224,
        last: 913_812_095,
        positive_pct: Some(35.66),
        monotonic: false,
    });
}

#[test]
fn dat_a() {
    check(Expect {
        name: "dat_cd_a.dat",
        format: Format::Dat,
        count: 4_407,
        first: 0,
        last: 99_937,
        positive_pct: None,
        monotonic: false,
    });
}

#[test]
fn dat_b() {
    check(Expect {
        name: "dat_cd_b.dat",
        format: Format::Dat,
        count: 2_009,
        first: 0,
        last: 99_952,
        positive_pct: None,
        monotonic: false,
    });
}

#[test]
fn aedat4_dvxplorer() {
    check(Expect {
        name: "dvxplorer_320x240.aedat4",
        format: Format::Aedat4,
        count: 111_954,
        first: 1_605_537_493_718_345,
        last: 1_605_537_494_308_262,
        positive_pct: None,
        monotonic: false,
    });
    let Some(dir) = data_dir() else { return };
    let path = dir.join("dvxplorer_320x240.aedat4");
    let d = io::open(&path, &ReadOptions::default()).unwrap();
    assert_eq!(d.sensor(), Some(fresh_events::SensorSize::new(320, 240)));
}

#[test]
fn sensors_from_headers() {
    let Some(dir) = data_dir() else { return };
    let s = |n: &str| {
        io::open(&dir.join(n), &ReadOptions::default())
            .unwrap()
            .sensor()
    };
    assert_eq!(
        s("evt3_1280x720_a.raw"),
        Some(fresh_events::SensorSize::new(1280, 720))
    );
    assert_eq!(
        s("evt2_640x480_a.raw"),
        Some(fresh_events::SensorSize::new(640, 480))
    );
}
