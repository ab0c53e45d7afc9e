"""fresh against the event-camera peers of ../shared/reference/PEERS.md, same data, same run.

Frames: N uniform random events on an 800×720 sensor over 10 s (made by dv-processing's
own generator, so every library reads the same stream) turned into 300 count frames of
1/30 s, by
  - fresh (all cores, and one core in a child process with RAYON_NUM_THREADS=1),
  - NumPy ``np.bincount`` per window,
  - dv-processing ``Accumulator`` and ``EdgeMapAccumulator`` (``sliceTime`` per window).
Decoding: EVT3 and EVT2 files written by faery (an independent encoder) from the same
stream, decoded by fresh, faery and expelliarmus; a DAT file written by expelliarmus,
decoded by fresh and expelliarmus.

Each decoder is timed twice: warm (best of ``--repeat`` reads in this process, where the
allocator reuses the memory of the previous read) and cold (one read in a new process,
median of three processes: what a script that reads one recording pays; on these VMs
freshly reported memory is slow to map the first time).

Prints events/s and the ratio fresh / peer. Run: ``python benches/compare_events.py
[--events 50000000] [--repeat 3]``. Peers that are not installed are reported as skipped.
"""

from __future__ import annotations

import os

# NumPy's OpenBLAS threads spin after a call and took 4-10 % of a core from the code
# under test on these 2-core machines; nothing timed here uses BLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import importlib
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

WIDTH, HEIGHT = 800, 720
DURATION_US = 10_000_000
WINDOW_US = 33_333
LIBS = ("fresh", "faery", "expelliarmus")


def best_time(fn: Callable[[], Any], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def make_stream(n: int) -> tuple[Any, np.ndarray]:
    import dv_processing as dv

    store = dv.data.generate.uniformEventsWithinTimeRange(
        0, datetime.timedelta(microseconds=DURATION_US), (WIDTH, HEIGHT), n, 7
    )
    arr = store.numpy()
    import fresh.events as fe

    ev = fe.make_events(arr["timestamp"], arr["x"], arr["y"], arr["polarity"])
    return store, ev


def bench_frames_fresh(ev: np.ndarray, repeat: int) -> float:
    import fresh.events as fe

    count = DURATION_US // WINDOW_US
    return best_time(
        lambda: fe.frames(
            ev, width=WIDTH, height=HEIGHT, mode="count", window_us=WINDOW_US, count=count
        ),
        repeat,
    )


def bench_frames_numpy(ev: np.ndarray, repeat: int) -> float:
    t, x, y = ev["t"], ev["x"].astype(np.int64), ev["y"].astype(np.int64)
    count = DURATION_US // WINDOW_US
    edges = np.searchsorted(t, np.arange(count + 1) * WINDOW_US)

    def run() -> None:
        for i in range(count):
            a, b = edges[i], edges[i + 1]
            np.bincount(y[a:b] * WIDTH + x[a:b], minlength=WIDTH * HEIGHT).astype(np.uint16)

    return best_time(run, repeat)


def bench_frames_dv(store: Any, repeat: int, edge_map: bool) -> float:
    import dv_processing as dv

    count = DURATION_US // WINDOW_US

    def run() -> None:
        acc = (
            dv.EdgeMapAccumulator((WIDTH, HEIGHT)) if edge_map else dv.Accumulator((WIDTH, HEIGHT))
        )
        for i in range(count):
            acc.accept(store.sliceTime(i * WINDOW_US, (i + 1) * WINDOW_US))
            acc.generateFrame()

    return best_time(run, repeat)


def one_core_child(n: int, repeat: int) -> float:
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, __file__, "--child-one-core", "--events", str(n), "--repeat", str(repeat)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return float(json.loads(out.stdout.strip().splitlines()[-1])["seconds"])


def read_with(lib: str, version: str, path: Path) -> None:
    """One read of `path` by `lib` (fresh, faery or expelliarmus) into memory."""
    if lib == "fresh":
        import fresh.events as fe

        fe.read(path)
    elif lib == "faery":
        import faery

        faery.events_stream_from_file(path).to_array()
    else:
        import expelliarmus

        expelliarmus.Wizard(encoding=version, fpath=str(path)).read()


def cold_read(lib: str, version: str, path: Path, runs: int = 3) -> float:
    """Median seconds of one read in a new process (imports not counted)."""
    times = []
    for _ in range(runs):
        out = subprocess.run(
            [sys.executable, __file__, "--child-read", lib, version, str(path)],
            check=True,
            capture_output=True,
            text=True,
        )
        times.append(float(json.loads(out.stdout.strip().splitlines()[-1])["seconds"]))
    return float(np.median(times))


def decode_benches(ev: np.ndarray, repeat: int) -> list[tuple[str, str, float, float]]:
    import fresh.events as fe

    rows: list[tuple[str, str, float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        files: dict[str, Path] = {}
        try:
            import faery

            arr = np.zeros(len(ev), dtype=faery.EVENTS_DTYPE)
            arr["t"], arr["x"], arr["y"], arr["on"] = ev["t"], ev["x"], ev["y"], ev["p"] == 1
            for version in ("evt3", "evt2"):
                path = Path(tmp) / f"{version}.raw"
                faery.events_stream_from_array(arr, dimensions=(WIDTH, HEIGHT)).to_file(
                    path, version=version
                )
                files[version] = path
        except Exception as e:
            print(f"  faery could not write EVT files ({e}); writing them with fresh")
            for version in ("evt3", "evt2"):
                path = Path(tmp) / f"{version}.raw"
                fe.write(path, ev, format=version, width=WIDTH, height=HEIGHT)
                files[version] = path
        try:
            import expelliarmus

            arr = np.zeros(len(ev), dtype=[("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "u1")])
            arr["t"], arr["x"], arr["y"], arr["p"] = ev["t"], ev["x"], ev["y"], ev["p"]
            path = Path(tmp) / "cd.dat"
            expelliarmus.Wizard(encoding="dat").save(fpath=str(path), arr=arr)
            files["dat"] = path
            del arr
        except Exception as e:
            print(f"  expelliarmus could not write a DAT file ({e}); DAT skipped")
        for version, path in files.items():
            got = fe.read(path)
            if len(got.events) != len(ev) or not np.array_equal(got.events["t"], ev["t"]):
                print(f"  warning: fresh decoded {len(got.events)} events from {path.name}")
            del got
            # faery refuses the DAT event type byte expelliarmus writes.
            libs = ("fresh", "expelliarmus") if version == "dat" else LIBS
            for lib in libs:
                try:
                    warm = best_time(lambda p=path, v=version, lb=lib: read_with(lb, v, p), repeat)
                    rows.append((version, lib, warm, cold_read(lib, version, path)))
                except Exception as e:
                    print(f"  {lib} {version}: skipped ({e})")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=50_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--child-one-core", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--child-read", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--skip-decode", action="store_true")
    args = parser.parse_args()
    n = args.events
    if args.child_read:
        lib, version, path = args.child_read
        importlib.import_module({"fresh": "fresh.events"}.get(lib, lib))
        t0 = time.perf_counter()
        read_with(lib, version, Path(path))
        print(json.dumps({"seconds": time.perf_counter() - t0}))
        return
    if args.child_one_core:
        _, ev = make_stream(n)
        print(json.dumps({"seconds": bench_frames_fresh(ev, args.repeat)}))
        return
    print(
        f"stream: {n:,} uniform events, {WIDTH}x{HEIGHT}, {DURATION_US / 1e6:.0f} s, "
        f"{DURATION_US // WINDOW_US} windows of {WINDOW_US} us"
    )
    store, ev = make_stream(n)
    rates: dict[str, float] = {}
    rates["fresh (all cores)"] = n / bench_frames_fresh(ev, args.repeat)
    rates["fresh (one core)"] = n / one_core_child(n, args.repeat)
    rates["numpy bincount"] = n / bench_frames_numpy(ev, args.repeat)
    try:
        rates["dv-processing Accumulator"] = n / bench_frames_dv(store, args.repeat, False)
        rates["dv-processing EdgeMapAccumulator"] = n / bench_frames_dv(store, args.repeat, True)
    except Exception as e:
        print(f"dv-processing: skipped ({e})")
    print("\nevents -> count frames")
    print(f"{'method':36s} {'M events/s':>12s} {'fresh all / it':>16s} {'fresh one / it':>16s}")
    for name, r in rates.items():
        print(
            f"{name:36s} {r / 1e6:12.1f} {rates['fresh (all cores)'] / r:16.2f}"
            f" {rates['fresh (one core)'] / r:16.2f}"
        )
    if args.skip_decode:
        return
    print("\ndecoding (EVT files written by faery, DAT by expelliarmus, from the same stream)")
    del store
    rows = decode_benches(ev, args.repeat)
    warm_s = {fmt: w for fmt, lib, w, _ in rows if lib == "fresh"}
    cold_s = {fmt: c for fmt, lib, _, c in rows if lib == "fresh"}
    print(
        f"{'format':8s} {'library':14s} {'warm M ev/s':>12s} {'fresh / it':>11s}"
        f" {'cold M ev/s':>12s} {'fresh / it':>11s}"
    )
    for fmt, lib, w, c in rows:
        print(
            f"{fmt:8s} {lib:14s} {n / w / 1e6:12.1f} {w / warm_s[fmt]:11.2f}"
            f" {n / c / 1e6:12.1f} {c / cold_s[fmt]:11.2f}"
        )


if __name__ == "__main__":
    main()
