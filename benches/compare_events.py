"""fresh against the event-camera peers of ../shared/reference/PEERS.md, same data, same run.

Frames: N uniform random events on an 800×720 sensor over 10 s (made by dv-processing's
own generator, so every library reads the same stream) turned into 300 count frames of
1/30 s, by
  - fresh (all cores, and one core in a child process with RAYON_NUM_THREADS=1),
  - NumPy ``np.bincount`` per window,
  - dv-processing ``Accumulator`` and ``EdgeMapAccumulator`` (``sliceTime`` per window).
Input layouts: the same count frames by fresh from the same events in the layouts other
libraries hand over (fresh's 16-byte ``EVENT_DTYPE``, a packed 13-byte structured array, a
padded 24-byte one with other field widths and an extra field, faery's ``EVENTS_DTYPE``,
dv-processing's ``EventStore.numpy()``, separate columns, a strided view), against
``np.bincount``; the target is every layout within 20 % of ``EVENT_DTYPE``.
Decoding: EVT3 and EVT2 files written by faery (an independent encoder) from the same
stream, decoded by fresh, faery and expelliarmus; a DAT file written by expelliarmus,
decoded by fresh and expelliarmus.

Each decoder is timed twice: warm (best of ``--repeat`` reads in this process, where the
allocator reuses the memory of the previous read) and cold (one read in a new process,
median of three processes: what a script that reads one recording pays; on these VMs
freshly reported memory is slow to map the first time).

Prints events/s and the ratio fresh / peer, with the CPU model (``/proc/cpuinfo``) and
the load average; ``--json FILE`` also writes every result with the CPU model. Run:
``python benches/compare_events.py [--events 50000000] [--repeat 3] [--only-layouts]``.
Peers that are not installed are reported as skipped (without dv-processing the stream
comes from NumPy's generator).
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

from fresh.runner import cpu_model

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


def load_average() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def make_stream(n: int) -> tuple[Any, np.ndarray]:
    import fresh.events as fe

    try:
        import dv_processing as dv
    except ImportError:
        print("dv-processing not installed: the stream comes from NumPy's generator")
        rng = np.random.default_rng(7)
        t = np.sort(rng.integers(0, DURATION_US, n))
        xs, ys = rng.integers(0, WIDTH, n), rng.integers(0, HEIGHT, n)
        return None, fe.make_events(t, xs, ys, rng.integers(0, 2, n))
    store = dv.data.generate.uniformEventsWithinTimeRange(
        0, datetime.timedelta(microseconds=DURATION_US), (WIDTH, HEIGHT), n, 7
    )
    arr = store.numpy()
    ev = fe.make_events(arr["timestamp"], arr["x"], arr["y"], arr["polarity"])
    return store, ev


def layouts(ev: np.ndarray, store: Any) -> dict[str, Any]:
    """The events of `ev` in other libraries' layouts: name -> events or column dict."""
    out: dict[str, Any] = {"EVENT_DTYPE (16 B, native)": ev}
    packed = np.empty(len(ev), dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
    padded = np.empty(
        len(ev),
        dtype=np.dtype(
            {
                "names": ["x", "y", "p", "extra", "t"],
                "formats": ["<i4", "<i4", "i1", "<f4", "<i8"],
                "offsets": [0, 4, 8, 12, 16],
                "itemsize": 24,
            }
        ),
    )
    for arr in (packed, padded):
        for k in "txyp":
            arr[k] = ev[k]
    out["packed 13 B (i8 u2 u2 u1)"] = packed
    out["padded 24 B (i4 i4 i1 f4 i8)"] = padded
    faery_dtype: Any
    try:
        import faery

        faery_dtype = faery.EVENTS_DTYPE
        name = "faery EVENTS_DTYPE (13 B)"
    except ImportError:
        faery_dtype = [("t", "<u8"), ("x", "<u2"), ("y", "<u2"), (("p", "on"), "?")]
        name = "faery's dtype, made here (13 B)"
    fa = np.empty(len(ev), dtype=faery_dtype)
    fa["t"], fa["x"], fa["y"], fa["on"] = ev["t"], ev["x"], ev["y"], ev["p"] == 1
    out[name] = fa
    if store is not None:
        out["dv-processing numpy() (16 B)"] = store.numpy()
    out["columns i8 u2 u2 u1"] = {k: np.ascontiguousarray(ev[k]) for k in "txyp"}
    out["columns i8 i4 i4 ?"] = {
        "t": np.ascontiguousarray(ev["t"]),
        "x": ev["x"].astype(np.int32),
        "y": ev["y"].astype(np.int32),
        "p": ev["p"] > 0,
    }
    out["field views of EVENT_DTYPE"] = {k: ev[k] for k in "txyp"}
    return out


COUNT_FRAMES: dict[str, Any] = {
    "width": WIDTH,
    "height": HEIGHT,
    "mode": "count",
    "window_us": WINDOW_US,
    "count": DURATION_US // WINDOW_US,
    "t0_us": 0,
}


def frames_of_layout(events: Any) -> Callable[[], Any]:
    import fresh.events as fe

    if isinstance(events, dict):
        return lambda: fe.frames(**events, **COUNT_FRAMES)
    return lambda: fe.frames(events, **COUNT_FRAMES)


def layout_benches(ev: np.ndarray, store: Any, repeat: int) -> dict[str, float]:
    """Events/s of fresh's count frames per input layout, and of NumPy bincount; the
    layouts take turns in each of the ``repeat`` rounds (best round kept), so that a
    change of the machine's load does not favour one of them."""
    import fresh.events as fe

    lay = layouts(ev, store)
    runs = {name: frames_of_layout(arr) for name, arr in lay.items()}
    packed = lay["packed 13 B (i8 u2 u2 u1)"]

    def via_make_events() -> Any:
        # The conversion in NumPy that frames() made for any other layout before.
        ev13 = fe.make_events(packed["t"], packed["x"], packed["y"], packed["p"])
        return fe.frames(ev13, **COUNT_FRAMES)

    runs["packed 13 B via make_events (before)"] = via_make_events
    runs["numpy bincount (EVENT_DTYPE)"] = lambda: bench_frames_numpy(ev, 1)
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):
        for name, run in runs.items():
            best[name] = min(best[name], best_time(run, 1))
    return {name: len(ev) / s for name, s in best.items()}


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
        # the files' dirty pages written back now, not during the first timed reads (a
        # read of EVT3, the first file, measured at half its speed while the kernel
        # wrote the others back)
        os.sync()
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
    parser.add_argument(
        "--only-layouts", action="store_true", help="only the input-layout table of frames"
    )
    parser.add_argument("--json", type=Path, help="also write every result here")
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
    cpu = cpu_model()
    print(f"cpu: {cpu}, {os.cpu_count()} logical CPUs; load average before: {load_average()}")
    print(
        f"stream: {n:,} uniform events, {WIDTH}x{HEIGHT}, {DURATION_US / 1e6:.0f} s, "
        f"{DURATION_US // WINDOW_US} windows of {WINDOW_US} us"
    )
    store, ev = make_stream(n)
    results: list[dict[str, Any]] = []

    def record(task: str, method: str, rate: float) -> None:
        results.append(
            {"cpu": cpu, "events": n, "task": task, "method": method, "M_ev_per_s": rate / 1e6}
        )
        if args.json:
            args.json.write_text(json.dumps(results, indent=1) + "\n")

    lay = layout_benches(ev, store, args.repeat)
    native = lay["EVENT_DTYPE (16 B, native)"]
    print(f"\nevents -> count frames by input layout (fresh, all cores), cpu: {cpu}")
    print(f"{'layout':36s} {'M events/s':>12s} {'/ native':>9s} {'/ bincount':>11s}")
    for name, r in lay.items():
        print(
            f"{name:36s} {r / 1e6:12.1f} {r / native:9.2f}"
            f" {r / lay['numpy bincount (EVENT_DTYPE)']:11.2f}"
        )
        record("count frames by layout", name, r)
    print(f"load average after: {load_average()}")
    if args.only_layouts:
        return
    rates: dict[str, float] = {}
    rates["fresh (all cores)"] = n / bench_frames_fresh(ev, args.repeat)
    rates["fresh (one core)"] = n / one_core_child(n, args.repeat)
    rates["numpy bincount"] = n / bench_frames_numpy(ev, args.repeat)
    try:
        rates["dv-processing Accumulator"] = n / bench_frames_dv(store, args.repeat, False)
        rates["dv-processing EdgeMapAccumulator"] = n / bench_frames_dv(store, args.repeat, True)
    except Exception as e:
        print(f"dv-processing: skipped ({e})")
    print(f"\nevents -> count frames, cpu: {cpu}")
    print(f"{'method':36s} {'M events/s':>12s} {'fresh all / it':>16s} {'fresh one / it':>16s}")
    for name, r in rates.items():
        record("count frames", name, r)
        print(
            f"{name:36s} {r / 1e6:12.1f} {rates['fresh (all cores)'] / r:16.2f}"
            f" {rates['fresh (one core)'] / r:16.2f}"
        )
    if args.skip_decode:
        return
    print(
        "\ndecoding (EVT files written by faery, DAT by expelliarmus, from the same stream),"
        f" cpu: {cpu}"
    )
    del store
    rows = decode_benches(ev, args.repeat)
    warm_s = {fmt: w for fmt, lib, w, _ in rows if lib == "fresh"}
    cold_s = {fmt: c for fmt, lib, _, c in rows if lib == "fresh"}
    print(
        f"{'format':8s} {'library':14s} {'warm M ev/s':>12s} {'fresh / it':>11s}"
        f" {'cold M ev/s':>12s} {'fresh / it':>11s}"
    )
    for fmt, lib, w, c in rows:
        record(f"{fmt} read warm", lib, n / w)
        record(f"{fmt} read cold", lib, n / c)
        print(
            f"{fmt:8s} {lib:14s} {n / w / 1e6:12.1f} {w / warm_s[fmt]:11.2f}"
            f" {n / c / 1e6:12.1f} {c / cold_s[fmt]:11.2f}"
        )


if __name__ == "__main__":
    main()
