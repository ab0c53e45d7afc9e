"""``fresh demo``: the whole method offline, on synthetic data made on the spot.

1. Makes (and caches) a small synthetic test set of the shipped target: trajectory 1
   (glare, then a deceleration and pause) and trajectory 2 (glare during the pause), at
   the close distance, with ``periods.json`` for the harsh-lighting and low-motion
   frames.
2. Runs the four synthetic-only methods and ransac-fusion-track with the shipped models.
3. Prints Table 2 and the PnP failure counts, and writes the tables, one error figure
   per sequence and RANSAC-fusion's overlays: PNG frames, a video (H.264 MP4, or VP9
   WebM where PyAV has no H.264 encoder) and an MCAP file for Foxglove with the
   images, boxes, keypoints, poses and per-frame status as topics
   (:mod:`fresh.overlays`).

The cache lives in ``$FRESH_CACHE`` (default ``~/.cache/fresh``); the data are seeded and
stamped with :func:`fresh.synth.spec_fingerprint`, so a cached set is used only while it
is the set that would be made again.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

__all__ = ["DEMO_SEQUENCES", "cache_dir", "make_demo_data", "run_demo"]

DEMO_TARGET = "proc-satty"
"""The target the shipped models are trained for: fresh-render's procedural Satty-like
fixture (the models for the real Satty, Cassini and SOHO are not shipped yet)."""
DEMO_SEQUENCES = ((1, "close"), (2, "close"))


def cache_dir() -> Path:
    """Where the demo keeps its synthetic data."""
    return Path(os.environ.get("FRESH_CACHE", Path.home() / ".cache" / "fresh"))


def make_demo_data(
    root: Path, *, frames: int = 48, seed: int = 0, progress: bool = True
) -> list[Path]:
    """The demo's sequences under ``root`` (made once, then reused)."""
    from fresh import synth

    out = []
    for trajectory, distance in DEMO_SEQUENCES:
        spec = synth.plan_test(DEMO_TARGET, trajectory, distance, frames=frames, seed=seed)
        # made anew when the plan, the target or the generator changed
        out.append(synth.ensure_made(root, spec, progress=progress))
    return out


def run_demo(
    out: Path,
    *,
    frames: int = 48,
    preset: str = "fast",
    progress: bool = True,
    video: bool = True,
    models_dir: Path | None = None,
    workers: int | None = None,
    mc_dropout: str = "head",
) -> dict[str, Any]:
    """Runs the demo; returns the report paths and timings. ``workers``: frames in
    parallel after detection (default: the usable cores; models get one thread each).
    ``video=False`` leaves out only the overlay video (the frames and the MCAP stay);
    with ``video`` and no encoder for it, the error comes before any work.
    ``mc_dropout``: the MC twins (:data:`fresh.models.MC_DROPOUT_CHOICES`)."""
    from fresh.evaluation import evaluate_run, load_run, write_report
    from fresh.overlays import video_encoder, write_overlays
    from fresh.pipeline import PipelineModels, PipelineOptions
    from fresh.runner import default_workers, model_threads, run_sequence

    if video:
        video_encoder()  # raises, naming the encoders looked for, when there is none
    t0 = time.perf_counter()
    data_root = cache_dir() / "demo" / f"{DEMO_TARGET}-{frames}"
    sequences = make_demo_data(data_root, frames=frames, progress=progress)
    t_data = time.perf_counter() - t0
    workers = workers or default_workers()
    threads = model_threads(workers, None)
    models = PipelineModels.load(models_dir, DEMO_TARGET, threads=threads, mc_dropout=mc_dropout)
    options = PipelineOptions(preset=preset)
    results = []
    runs = []
    for seq in sequences:
        run_dir = out / "runs" / seq.name
        run_sequence(
            seq,
            run_dir,
            models=models,
            target=DEMO_TARGET,
            options=options,
            progress=progress,
            workers=workers,
        )
        manifest, records = load_run(run_dir)
        results.append(evaluate_run(manifest, records))
        runs.append((seq, records))
    t_run = time.perf_counter() - t0 - t_data
    paths = write_report(results, out / "report")
    for seq, records in runs:  # frames and MCAP always; the video unless asked not to
        p = write_overlays(seq, records, out / "report" / "overlays" / seq.name, video=video)
        paths.update({f"overlay:{seq.name}:{k}": v for k, v in p.items()})
    return {
        "paths": paths,
        "results": results,
        "seconds": {"data": t_data, "pipeline": t_run, "total": time.perf_counter() - t0},
    }
