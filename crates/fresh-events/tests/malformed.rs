//! Malformed input gives typed errors, never panics, hangs or huge allocations; and the
//! NPZ layouts NumPy writes are read.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write;

use fresh_events::io::{self, Chunk, Format, ReadOptions, WriteOptions};
use fresh_events::{Event, EventError, SensorSize, Trigger};

fn drain(bytes: Vec<u8>, format: Format, sensor: Option<SensorSize>) -> Result<Chunk, EventError> {
    let mut d = io::open_bytes(bytes, format, &ReadOptions::with_sensor(sensor))?;
    let mut c = Chunk::default();
    while d.decode(1000, &mut c)? {
        assert!(c.events.len() < 10_000_000, "runaway decoding");
    }
    Ok(c)
}

fn sample(format: Format) -> Vec<u8> {
    let ev: Vec<Event> = (0..200)
        .map(|k| Event::new(k * 3, (k % 30) as u16, (k % 20) as u16, (k % 2) as u8))
        .collect();
    let tr = [Trigger::new(10, 1, 1)];
    io::encode_to_vec(
        format,
        &ev,
        &tr,
        &WriteOptions::with_sensor(Some(SensorSize::new(32, 24))),
    )
    .unwrap()
}

/// A tiny DAT file: header, type/size bytes, records.
fn dat(records: &[(u32, u32, u32, u32)]) -> Vec<u8> {
    let mut v =
        b"% Data file containing Event2d events.\n% Version 2\n% Height 24\n% Width 32\n".to_vec();
    v.extend_from_slice(&[0x0C, 8]);
    for &(t, x, y, p) in records {
        v.extend_from_slice(&t.to_le_bytes());
        v.extend_from_slice(&(x | (y << 14) | (p << 28)).to_le_bytes());
    }
    v
}

/// A minimal AEDAT4 file with one uncompressed events packet.
fn aedat4(events: &[(i64, i16, i16, bool)], size_x: u16) -> Vec<u8> {
    let xml = format!(
        "<dv><node name=\"outInfo\" path=\"/outInfo/\"><node name=\"0\" path=\"/outInfo/0/\">\
         <attr key=\"typeIdentifier\" type=\"string\">EVTS</attr><node name=\"info\" path=\"/outInfo/0/info/\">\
         <attr key=\"sizeX\" type=\"int\">{size_x}</attr><attr key=\"sizeY\" type=\"int\">24</attr></node></node></node></dv>"
    );
    // IOHeader: root offset, vtable (6 u16: len 10, table 16, f0 4, f1 8? no: f0 only + f2), table.
    let mut fb = Vec::new();
    fb.extend_from_slice(&12u32.to_le_bytes()); // root table at 12
    // vtable at 4: vt_len 10, tbl_len 12, field0 at 4, field1 absent, field2 at 8
    for v in [10u16, 12, 4, 0, 8] {
        fb.extend_from_slice(&v.to_le_bytes());
    }
    fb.extend_from_slice(&[0, 0]); // pad to 16
    // table at 16? keep root at 12: rewrite: table starts at 12 would overlap; use 16.
    fb[0..4].copy_from_slice(&16u32.to_le_bytes());
    fb.extend_from_slice(&(16i32 - 4).to_le_bytes()); // soffset: vtable at 16-12 = 4
    fb.extend_from_slice(&0u32.to_le_bytes()); // compression NONE
    fb.extend_from_slice(&4u32.to_le_bytes()); // string at 24 + 4 = 28
    fb.extend_from_slice(&(xml.len() as u32).to_le_bytes());
    fb.extend_from_slice(xml.as_bytes());
    fb.push(0);
    let mut out = b"#!AER-DAT4.0\r\n".to_vec();
    out.extend_from_slice(&(fb.len() as u32).to_le_bytes());
    out.extend_from_slice(&fb);
    // Events packet: size prefix, root offset, vtable, table, vector.
    let mut p = Vec::new();
    p.extend_from_slice(&12u32.to_le_bytes()); // root table at 12
    for v in [6u16, 8, 4] {
        p.extend_from_slice(&v.to_le_bytes());
    }
    p.extend_from_slice(&[0, 0]);
    p.extend_from_slice(&(12i32 - 4).to_le_bytes()); // vtable at 4
    p.extend_from_slice(&8u32.to_le_bytes()); // vector at 16 + 8 = 24
    p.extend_from_slice(&[0; 4]);
    p.extend_from_slice(&(events.len() as u32).to_le_bytes());
    for &(t, x, y, on) in events {
        p.extend_from_slice(&t.to_le_bytes());
        p.extend_from_slice(&x.to_le_bytes());
        p.extend_from_slice(&y.to_le_bytes());
        p.extend_from_slice(&[on as u8, 0, 0, 0]);
    }
    let mut payload = (p.len() as u32).to_le_bytes().to_vec();
    payload.extend_from_slice(&p);
    out.extend_from_slice(&0i32.to_le_bytes());
    out.extend_from_slice(&(payload.len() as i32).to_le_bytes());
    out.extend_from_slice(&payload);
    out
}

fn npz(members: &[(&str, Vec<u8>)], deflate: bool) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let method = if deflate {
        zip::CompressionMethod::Deflated
    } else {
        zip::CompressionMethod::Stored
    };
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    for (name, bytes) in members {
        w.start_file(*name, opts).unwrap();
        w.write_all(bytes).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn npy_column(descr: &str, values: &[u8], shape: &str) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend_from_slice(&(dict.len() as u16 + 1).to_le_bytes());
    v.extend_from_slice(dict.as_bytes());
    v.push(b'\n');
    v.extend_from_slice(values);
    v
}

const ALL: [Format; 7] = [
    Format::Evt3,
    Format::Evt2,
    Format::Dat,
    Format::Aedat4,
    Format::Csv,
    Format::Npy,
    Format::Npz,
];

fn valid(format: Format) -> Vec<u8> {
    match format {
        Format::Dat => dat(&[(1, 2, 3, 1), (5, 31, 23, 0)]),
        Format::Aedat4 => aedat4(&[(100, 1, 2, true), (101, 31, 23, false)], 32),
        Format::Npz => npz(&[("events.npy", sample(Format::Npy))], true),
        f => sample(f),
    }
}

#[test]
fn valid_samples_decode() {
    for f in ALL {
        let c = drain(valid(f), f, None).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(!c.events.is_empty(), "{f}");
    }
    let c = drain(valid(Format::Aedat4), Format::Aedat4, None).unwrap();
    assert_eq!(
        c.events,
        vec![Event::new(100, 1, 2, 1), Event::new(101, 31, 23, 0)]
    );
}

#[test]
fn empty_files() {
    for f in ALL {
        let e = drain(Vec::new(), f, None).unwrap_err();
        assert!(matches!(e, EventError::Empty { .. }), "{f}: {e}");
    }
}

#[test]
fn truncated_files_are_malformed_with_offset() {
    for f in [
        Format::Evt3,
        Format::Evt2,
        Format::Dat,
        Format::Aedat4,
        Format::Npy,
    ] {
        let mut b = valid(f);
        b.truncate(b.len() - 1);
        let e = drain(b.clone(), f, None).unwrap_err();
        match e {
            EventError::Malformed { offset, .. } => assert!(offset <= b.len() as u64, "{f}"),
            other => panic!("{f}: {other}"),
        }
    }
    let mut z = valid(Format::Npz);
    z.truncate(z.len() / 2);
    assert!(drain(z, Format::Npz, None).is_err());
    let e = drain(b"t,x,y,p\n1,2,3,1\n2,3".to_vec(), Format::Csv, None).unwrap_err();
    assert!(matches!(e, EventError::BadLine { line: 3, .. }), "{e}");
}

#[test]
fn unknown_headers() {
    let cases: [(Format, &[u8]); 7] = [
        (Format::Evt3, b"% evt 2.0\n\x00\x80"),
        (Format::Evt2, b"% format EVT3;width=1;height=1\n"),
        (Format::Dat, b"\x00\x01\x02\x03"),
        (Format::Aedat4, b"#!AER-DAT3.1\r\n....."),
        (Format::Csv, b"a,b\n"),
        (Format::Npy, b"NUMPY\x01\x00"),
        (Format::Npz, b"PK\x03\x04garbage"),
    ];
    for (f, b) in cases {
        let e = drain(b.to_vec(), f, None).unwrap_err();
        assert!(
            matches!(
                e,
                EventError::UnknownFormat { .. }
                    | EventError::Malformed { .. }
                    | EventError::BadLine { .. }
            ),
            "{f}: {e}"
        );
    }
    let e = io::detect_format_from_bytes(b"\x01\x02garbage\xff", std::path::Path::new("x.bin"))
        .unwrap_err();
    assert!(matches!(e, EventError::UnknownFormat { .. }));
}

#[test]
fn random_bytes_after_a_valid_header_never_panic() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for f in ALL {
        let v = valid(f);
        let head = match f {
            Format::Evt3 | Format::Evt2 => v.iter().position(|&b| b != b'%').unwrap_or(0).max(90),
            Format::Dat => 80,
            _ => v.len().min(64),
        }
        .min(v.len());
        for _ in 0..50 {
            let mut b = v[..head].to_vec();
            let n = rng.random_range(0..5000);
            b.extend((0..n).map(|_| rng.random::<u8>()));
            let _ = drain(b, f, Some(SensorSize::new(32, 24)));
        }
    }
}

#[test]
fn out_of_sensor_coordinates() {
    let s = Some(SensorSize::new(8, 8));
    for f in [
        Format::Evt3,
        Format::Evt2,
        Format::Csv,
        Format::Npy,
        Format::Npz,
    ] {
        let e = drain(valid(f), f, s).unwrap_err();
        assert!(
            matches!(
                e,
                EventError::OutOfBounds {
                    location: Some(_),
                    ..
                }
            ),
            "{f}: {e}"
        );
    }
    let e = drain(dat(&[(1, 40, 3, 1)]), Format::Dat, None).unwrap_err();
    assert!(matches!(e, EventError::OutOfBounds { x: 40, .. }), "{e}");
    let e = drain(aedat4(&[(1, 40, 3, true)], 32), Format::Aedat4, None).unwrap_err();
    assert!(matches!(e, EventError::OutOfBounds { x: 40, .. }), "{e}");
    let e = drain(aedat4(&[(1, -1, 3, true)], 32), Format::Aedat4, None).unwrap_err();
    assert!(matches!(e, EventError::Malformed { .. }), "{e}");
}

#[test]
fn csv_backwards_time_names_the_line() {
    let e = drain(b"1 0 0 1\n2 0 0 1\n\n1 0 0 1\n".to_vec(), Format::Csv, None).unwrap_err();
    match e {
        EventError::BadLine { line, .. } => assert_eq!(line, 4),
        other => panic!("{other}"),
    }
}

#[test]
fn npz_columns_with_sensor() {
    let t: Vec<u8> = [5i64, 6, 7].iter().flat_map(|v| v.to_le_bytes()).collect();
    let x: Vec<u8> = [1u16, 2, 3].iter().flat_map(|v| v.to_le_bytes()).collect();
    let y: Vec<u8> = [4i32, 5, 6].iter().flat_map(|v| v.to_be_bytes()).collect();
    let p: Vec<u8> = [-1i8, 1, -1].iter().map(|v| *v as u8).collect();
    for deflate in [false, true] {
        let z = npz(
            &[
                ("t.npy", npy_column("<i8", &t, "(3,)")),
                ("x.npy", npy_column("<u2", &x, "(3,)")),
                ("y.npy", npy_column(">i4", &y, "(3,)")),
                ("p.npy", npy_column("|i1", &p, "(3,)")),
                ("width.npy", npy_column("<i8", &640i64.to_le_bytes(), "()")),
                ("height.npy", npy_column("<i8", &480i64.to_le_bytes(), "()")),
            ],
            deflate,
        );
        let mut d = io::open_bytes(z, Format::Npz, &ReadOptions::default()).unwrap();
        assert_eq!(d.sensor(), Some(SensorSize::new(640, 480)));
        let mut c = Chunk::default();
        while d.decode(2, &mut c).unwrap() {}
        assert_eq!(
            c.events,
            vec![
                Event::new(5, 1, 4, 0),
                Event::new(6, 2, 5, 1),
                Event::new(7, 3, 6, 0)
            ]
        );
    }
}

#[test]
fn npz_from_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("e.npz");
    let sensor = npy_column(
        "<i8",
        &[640i64, 480, 2]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<_>>(),
        "(3,)",
    );
    std::fs::write(
        &path,
        npz(
            &[
                ("events.npy", sample(Format::Npy)),
                ("sensor_size.npy", sensor),
            ],
            false,
        ),
    )
    .unwrap();
    let (s, f, c) = io::read(&path, &ReadOptions::default()).unwrap();
    assert_eq!(
        (s, f, c.events.len()),
        (Some(SensorSize::new(640, 480)), Format::Npz, 200)
    );
}
