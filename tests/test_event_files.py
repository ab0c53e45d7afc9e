"""Event files end to end through Python: the real recordings, round trips, bad input,
``info``, chunked reading and the ``fresh-events`` command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fresh.events as fe
from conftest import random_events
from fresh.exceptions import EventFileError, FreshError

# (file, format, width, height, count, first t, last t, positive fraction or None)
REAL = [
    ("evt3_1280x720_a.raw", "evt3", 1280, 720, 219_596, 11_718_656, 11_727_457, 0.5261),
    ("evt3_1280x720_b.raw", "evt3", 1280, 720, 5_000, 5_840_504, 5_885_714, None),
    ("evt2_640x480_a.raw", "evt2", 640, 480, 539_481, 1_317_888, 1_367_888, 0.6819),
    ("evt2_640x480_b.raw", "evt2", 640, 480, 521_252, 913_716_224, 913_812_095, 0.3566),
    ("dat_cd_a.dat", "dat", None, None, 4_407, 0, 99_937, None),
    ("dat_cd_b.dat", "dat", None, None, 2_009, 0, 99_952, None),
    (
        "dvxplorer_320x240.aedat4",
        "aedat4",
        320,
        240,
        111_954,
        1_605_537_493_718_345,
        1_605_537_494_308_262,
        None,
    ),
]


@pytest.mark.parametrize(("name", "fmt", "w", "h", "n", "t_first", "t_last", "pos"), REAL)
def test_real_recordings_decode_to_the_published_values(
    shared_data: Path,
    name: str,
    fmt: str,
    w: int | None,
    h: int | None,
    n: int,
    t_first: int,
    t_last: int,
    pos: float | None,
) -> None:
    path = shared_data / "events" / name
    rec = fe.read(path)
    assert rec.format == fmt == fe.detect_format(path)
    if w is not None:
        assert rec.sensor_size == (w, h)
    assert len(rec.events) == n
    assert rec.events.dtype == fe.EVENT_DTYPE
    assert int(rec.events["t"][0]) == t_first
    assert int(rec.events["t"][-1]) == t_last
    if pos is not None:
        assert round(float(rec.events["p"].mean()), 4) == pos
    if fmt == "evt3":
        assert (np.diff(rec.events["t"]) >= 0).all()
    if rec.sensor_size is not None:
        assert rec.events["x"].max() < rec.width and rec.events["y"].max() < rec.height
    info = fe.info(path)
    assert (info.event_count, info.t_first_us, info.t_last_us) == (n, t_first, t_last)
    assert info.format == fmt and info.duration_us == t_last - t_first
    # Chunked reading yields the same stream in bounded pieces.
    chunks = list(fe.iter_chunks(path, chunk_size=10_000))
    assert all(len(c.events) <= 10_000 for c in chunks)
    np.testing.assert_array_equal(np.concatenate([c.events for c in chunks]), rec.events)


def test_time_chunks_are_anchored_to_t0(shared_data: Path) -> None:
    path = shared_data / "events" / "evt2_640x480_a.raw"
    rec = fe.read(path)
    chunks = list(fe.iter_chunks(path, window_us=10_000, t0_us=0))
    # Windows are multiples of 10 ms on the sensor clock, not offsets from the first event.
    timed = [c for c in chunks if c.t_start_us >= 0 and len(c.events)]
    assert all(c.t_start_us % 10_000 == 0 for c in timed)
    assert all(
        ((c.events["t"] >= c.t_start_us) & (c.events["t"] < c.t_end_us)).all() for c in timed
    )
    assert sum(len(c.events) for c in chunks) == len(rec.events)


@pytest.mark.parametrize("fmt", ["evt3", "evt2", "csv", "npy"])
def test_every_writer_round_trips_exactly(
    tmp_path: Path, rng: np.random.Generator, fmt: str
) -> None:
    ev = random_events(rng, 50_000, 1280, 720, 2**24 - 5_000, 2**24 + 3_000_000)
    path = tmp_path / f"stream.{'raw' if fmt.startswith('evt') else fmt}"
    fe.write(path, ev, format=fmt, width=1280, height=720)
    back = fe.read(path, width=1280, height=720)
    assert back.format == fmt
    np.testing.assert_array_equal(back.events, ev)


def test_headerless_text_is_the_fresh_events_txt_layout(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    """header=False writes exactly what the FRESH dataset's events.txt holds: "t,x,y,p"
    lines of integers, polarity 0/1, nothing else (the savetxt reference), and reads
    back."""
    ev = random_events(rng, 20_000, 800, 720, 0, 5_000_000)
    path = tmp_path / "events.txt"
    fe.write(path, ev, format="csv", header=False)
    table = np.stack([ev[c].astype(np.int64) for c in ("t", "x", "y", "p")], axis=1)
    ref = tmp_path / "ref.txt"
    np.savetxt(ref, table, fmt="%d", delimiter=",")
    assert path.read_bytes() == ref.read_bytes()
    np.testing.assert_array_equal(fe.read(path).events, ev)
    fe.write(tmp_path / "with.csv", ev, format="csv")
    assert (tmp_path / "with.csv").read_text().split("\n", 1)[0] == "t,x,y,p"


def test_real_evt3_round_trips_through_every_writer(shared_data: Path, tmp_path: Path) -> None:
    rec = fe.read(shared_data / "events" / "evt3_1280x720_a.raw")
    for fmt, ext in (("evt3", "raw"), ("evt2", "raw"), ("csv", "csv"), ("npy", "npy")):
        out = tmp_path / f"{fmt}.{ext}"
        fe.write(out, rec.events, format=fmt, triggers=rec.triggers, width=1280, height=720)
        np.testing.assert_array_equal(fe.read(out, width=1280, height=720).events, rec.events)


def test_bad_files_raise_event_file_errors_that_name_the_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.raw"
    empty.write_bytes(b"")
    with pytest.raises(EventFileError, match=r"empty.*empty\.raw"):
        fe.read(empty)
    unknown = tmp_path / "unknown.bin"
    unknown.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(EventFileError, match="unknown event file format"):
        fe.read(unknown)
    backwards = tmp_path / "events.txt"
    backwards.write_text("0,1,1,1\n10,2,2,0\n5,3,3,1\n")
    with pytest.raises(EventFileError, match="line 3"):
        fe.read(backwards, width=10, height=10)
    outside = tmp_path / "outside.csv"
    outside.write_text("0,1,1,1\n10,20,2,0\n")
    with pytest.raises(EventFileError, match="outside the 10x10 sensor"):
        fe.read(outside, width=10, height=10)
    assert issubclass(EventFileError, FreshError)


def test_truncated_and_garbage_raw_files_fail_cleanly(shared_data: Path, tmp_path: Path) -> None:
    data = (shared_data / "events" / "evt3_1280x720_b.raw").read_bytes()
    truncated = tmp_path / "truncated.raw"
    truncated.write_bytes(data[: len(data) - 1])
    with pytest.raises(EventFileError, match=r"byte \d+"):
        fe.read(truncated)
    header_end = data.index(b"% end\n") + len(b"% end\n") if b"% end\n" in data else 0
    garbage = tmp_path / "garbage.raw"
    rng = np.random.default_rng(1)
    garbage.write_bytes(data[:header_end] + rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes())
    try:
        rec = fe.read(garbage)
    except EventFileError:
        pass
    else:  # decoded per the format's rules: then everything is inside the sensor
        assert (rec.events["x"] < 1280).all() and (rec.events["y"] < 720).all()


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    code = "import sys; from fresh import _fresh; sys.exit(_fresh.fresh_events_cli(sys.argv))"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, check=False
    )


def test_cli_info_convert_transcode(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "events" / "evt2_640x480_a.raw"
    out = run_cli("info", str(src), "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["event_count"] == 539_481 and info["format"] == "evt2"

    rec = fe.read(src)
    conv = run_cli(
        "convert", str(src), "--out", str(tmp_path / "seq"), "--mode", "fresh", "--quiet"
    )
    assert conv.returncode == 0, conv.stderr
    pngs = sorted((tmp_path / "seq" / "frames").glob("*_event.png"))
    ref = fe.frames(rec.events, width=640, height=480, mode="fresh")
    # Windows from t0 = 0: frames before the first event are written too.
    assert len(pngs) == len(ref)
    import cv2

    k = len(ref) - 1
    np.testing.assert_array_equal(cv2.imread(str(pngs[k]), cv2.IMREAD_UNCHANGED), ref.frames[k])

    npy = tmp_path / "frames.npy"
    assert (
        run_cli("convert", str(src), "--out", str(npy), "--mode", "count", "--quiet").returncode
        == 0
    )
    np.testing.assert_array_equal(
        np.load(npy), fe.frames(rec.events, width=640, height=480, mode="count").frames
    )

    mcap_path = tmp_path / "frames.mcap"
    assert run_cli("convert", str(src), "--out", str(mcap_path), "--quiet").returncode == 0
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as f:
        n_msgs = sum(1 for _ in make_reader(f).iter_messages())
    assert n_msgs == len(ref)

    csv = tmp_path / "events.csv"
    assert run_cli("transcode", str(src), "--out", str(csv), "--quiet").returncode == 0
    raw = tmp_path / "back.raw"
    t = run_cli(
        "transcode", str(csv), "--out", str(raw), "--evt", "3", "--size", "640x480", "--quiet"
    )
    assert t.returncode == 0, t.stderr
    np.testing.assert_array_equal(fe.read(raw).events, rec.events)

    bad = run_cli("convert", str(tmp_path / "missing.raw"), "--out", str(tmp_path / "x"))
    assert bad.returncode == 1 and "missing.raw" in bad.stderr
    assert run_cli("convert").returncode == 2


def test_iter_chunks_start_at_the_first_events_window(tmp_path):
    t0 = 1_605_537_493_718_345
    n = 50
    ev = fe.make_events(
        t0 + np.arange(n) * 1000, np.arange(n) % 64, np.arange(n) % 48, np.arange(n) % 2
    )
    path = tmp_path / "epoch.csv"
    fe.write(path, ev, width=64, height=48)
    chunks = list(fe.iter_chunks(path, window_us=10_000, width=64, height=48))
    assert chunks[0].t_start_us == t0 // 10_000 * 10_000
    assert len(chunks) <= 6 and sum(len(c.events) for c in chunks) == n
