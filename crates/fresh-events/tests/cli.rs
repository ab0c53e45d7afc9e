//! The `fresh-events` binary as a user runs it: the guards of `convert` (a file with
//! Unix-epoch times, an oversized request, an unknown output extension) and a closed
//! pipe on `info`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// First event time of the AEDAT4 sample in `shared/data/events` (Unix epoch, µs).
const EPOCH_US: i64 = 1_605_537_493_718_345;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fresh-events"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

/// `convert CSV --size 64x48 --out OUT --quiet` with `extra` arguments.
fn convert(csv: &Path, out: &Path, extra: &[&str]) -> Output {
    let (csv, out) = (csv.to_str().unwrap(), out.to_str().unwrap());
    let mut args = vec!["convert", csv, "--size", "64x48", "--out", out, "--quiet"];
    args.extend_from_slice(extra);
    run(&args)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// 100 ms of events at Unix-epoch times on a 64 × 48 sensor (CSV, `t,x,y,p`).
fn epoch_csv(dir: &Path) -> PathBuf {
    let mut text = String::from("t,x,y,p\n");
    for k in 0..100i64 {
        text += &format!("{},{},{},{}\n", EPOCH_US + k * 1000, k % 64, k % 48, k % 2);
    }
    let p = dir.join("events.csv");
    std::fs::write(&p, text).unwrap();
    p
}

/// The frame count of an `.npy` stack (its header's first shape entry).
fn npy_frames(path: &Path) -> usize {
    let mut head = [0u8; 256];
    std::fs::File::open(path)
        .unwrap()
        .read_exact(&mut head)
        .unwrap();
    let text = String::from_utf8_lossy(&head);
    let shape = text.split("'shape': (").nth(1).unwrap();
    shape.split(',').next().unwrap().trim().parse().unwrap()
}

#[test]
fn epoch_times_convert_to_the_windows_that_hold_events() {
    let dir = tempfile::tempdir().unwrap();
    let csv = epoch_csv(dir.path());
    let out = dir.path().join("frames.npy");
    let o = convert(&csv, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    // 100 ms from inside a 33,333 µs clock window: 4 windows, not 48 million.
    assert_eq!(npy_frames(&out), 4);
    let t0 = EPOCH_US.div_euclid(33_333) * 33_333;
    assert!(
        stderr(&o).contains(&format!("windows start at t0 = {t0} us")),
        "{}",
        stderr(&o)
    );
}

#[test]
fn an_oversized_output_is_refused_before_it_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let csv = epoch_csv(dir.path());
    for out in ["frames.npy", "pngs"] {
        let out = dir.path().join(out);
        let o = convert(&csv, &out, &["--t0-us", "0"]);
        assert_eq!(o.status.code(), Some(1));
        let e = stderr(&o);
        assert!(e.contains("more than --max-output-gb 4.00"), "{e}");
        assert!(e.contains("48166"), "the frame count is named: {e}");
        assert!(!out.exists() || std::fs::read_dir(&out).unwrap().next().is_none());
    }
    // Raising the limit is the user's call; a small one refuses even a short file.
    let out = dir.path().join("small.npy");
    let o = convert(&csv, &out, &["--max-output-gb", "0.00001"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
}

#[test]
fn an_unknown_output_extension_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let csv = epoch_csv(dir.path());
    for ext in ["x.mp4", "x.npz"] {
        let out = dir.path().join(ext);
        let o = convert(&csv, &out, &[]);
        assert_eq!(o.status.code(), Some(1));
        let e = stderr(&o);
        assert!(e.contains("unsupported output extension"), "{e}");
        assert!(e.contains("FILE.npy") && e.contains("FILE.mcap"), "{e}");
        assert!(!out.exists());
    }
}

#[test]
fn a_closed_pipe_ends_info_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let csv = epoch_csv(dir.path());
    for _ in 0..5 {
        let mut child = bin()
            .args(["info", csv.to_str().unwrap(), "--size", "64x48"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take()); // the reader goes away, as `| head -0` would
        let o = child.wait_with_output().unwrap();
        let e = stderr(&o);
        assert!(!e.contains("panicked"), "{e}");
        assert!(o.status.success(), "{e}");
    }
}
