"""``fresh bench``: time per stage and per method, and frames per second, on the demo data."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

NAME = "bench"
HELP = "time each pipeline stage and method on the demo data (frames per second)"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=48, help="frames of the demo sequence")
    parser.add_argument("--preset", default="fast", choices=["fast", "paper", "fixed-10k"])
    parser.add_argument("--models", type=Path, help="models folder instead of the shipped ones")
    parser.add_argument("--max-frames", type=int, default=24, help="frames to time")
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="frames in parallel after detection (default 1: per-frame latency; the "
        "demo and fresh run use all cores)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fresh.demo import DEMO_TARGET, cache_dir, make_demo_data
    from fresh.evaluation import load_run
    from fresh.pipeline import ALL_METHODS, TRACKED, PipelineModels, PipelineOptions
    from fresh.runner import model_threads, run_sequence

    root = cache_dir() / "demo" / f"{DEMO_TARGET}-{args.frames}"
    seq = make_demo_data(root, frames=args.frames)[0]
    threads = model_threads(args.workers, None)
    models = (
        PipelineModels.from_dir(args.models, DEMO_TARGET, threads=threads)
        if args.models
        else PipelineModels.default(DEMO_TARGET, threads=threads)
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sequence(
            seq,
            Path(tmp),
            models=models,
            target=DEMO_TARGET,
            options=PipelineOptions(preset=args.preset),
            progress=False,
            max_frames=args.max_frames,
            workers=args.workers,
        )
        wall = time.perf_counter() - t0
        _, records = load_run(Path(tmp))
    n = len({r["frame"] for r in records})
    shared: dict[str, list[float]] = {k: [] for k in ("detection", "landmarks", "mc_sampling")}
    fusion: dict[str, list[float]] = {m: [] for m in ALL_METHODS}
    tracking: dict[str, list[float]] = {m: [] for m in TRACKED}
    for r in records:
        if r["method"] == ALL_METHODS[0]:
            for k in shared:
                shared[k].append(r["times_s"].get(k, 0.0))
        fusion[r["method"]].append(r["times_s"].get("fusion", 0.0))
        if r["method"] in TRACKED:
            tracking[r["method"]].append(r["times_s"].get("tracking", 0.0))
    print(f"fresh bench: {n} frames of {seq.name}, preset {args.preset}, workers {args.workers}")
    print(f"{'stage':28s} {'median ms':>10s} {'mean ms':>10s}")
    for k, v in shared.items():
        print(f"{k:28s} {1e3 * np.median(v):10.2f} {1e3 * np.mean(v):10.2f}")
    for m, v in fusion.items():
        if m not in TRACKED:
            print(f"{'fusion ' + m:28s} {1e3 * np.median(v):10.2f} {1e3 * np.mean(v):10.2f}")
    for m, v in tracking.items():  # prior, prior-filtered RANSAC, covariance, filter step
        if v:
            print(f"{'tracking ' + m:28s} {1e3 * np.median(v):10.2f} {1e3 * np.mean(v):10.2f}")
    base = sum(float(np.mean(v)) for v in shared.values())
    print(f"\n{'method':28s} {'ms/frame':>10s} {'frames/s':>10s}")
    for m in fusion:
        if not fusion[m]:
            continue
        base_m = TRACKED.get(m, m)  # a tracked method costs its per-frame method + tracking
        single = base_m in ("rgb-only", "event-only")
        per = (
            float(np.mean(shared["detection"]))
            + float(np.mean(shared["landmarks"])) / (2 if single else 1)
            + (float(np.mean(shared["mc_sampling"])) if base_m == "ransac-fusion" else 0.0)
            + float(np.mean(fusion[base_m]))
            + (float(np.mean(tracking[m])) if tracking.get(m) else 0.0)
        )
        print(f"{m:28s} {1e3 * per:10.2f} {1.0 / per:10.2f}")
    print(
        f"\nall methods from one inference pass: {1e3 * wall / n:.1f} ms/frame "
        f"({n / wall:.2f} frames/s, shared stages {1e3 * base:.1f} ms)"
    )
    return 0
