"""``fresh bench``: time per stage and per method, and frames per second, on the demo data.

Each ``--threads`` value (ONNX Runtime's intra-op threads per model) runs the pipeline
over the demo sequence and reports the median and mean of every stage (detection, both
landmark nets, MC sampling of both channels, each method's fusion, each tracker) and
each method's cost per frame. ``--anchor`` times the paper's landmark configuration
(HRNet-W32 on 512² crops, 128² heatmaps, Q MC samples; :mod:`fresh.anchor`, random
weights) through the same code path (:class:`fresh.models.LandmarkRegressor` on the
same frames and boxes, the same MC seeding) and gives fresh / anchor for the landmark and
MC stages and the whole method. ``--json FILE`` writes everything with the CPU model.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

NAME = "bench"
HELP = "time each pipeline stage and method on the demo data (frames per second)"


def _threads(text: str) -> list[int]:
    try:
        out = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected thread counts like 1,2, got {text!r}") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"thread counts must be >= 1, got {text!r}")
    return out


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
    parser.add_argument(
        "--threads",
        type=_threads,
        default=None,
        metavar="N[,N...]",
        help="ONNX Runtime threads per model, one timing run each (e.g. 1,2: the thread "
        "scaling; default: ONNX Runtime's own choice with --workers 1, else 1)",
    )
    parser.add_argument(
        "--anchor",
        action="store_true",
        help="also time the paper's configuration (HRNet-W32, 512² crops, 128² heatmaps, "
        "Q MC samples, random weights; needs onnx) on the same frames and boxes",
    )
    parser.add_argument(
        "--anchor-frames", type=int, default=2, help="frames the anchor is timed on (default 2)"
    )
    parser.add_argument(
        "--mc-dropout",
        choices=["head", "trained"],
        default="head",
        help="the MC twins timed (default head: dropout on the heatmap head's input; "
        "trained: the masks where the nets were trained with dropout, Q whole passes)",
    )
    parser.add_argument("--json", type=Path, help="write every result to this JSON file")
    parser.set_defaults(func=run)


def _stats(values: list[float]) -> dict[str, float]:
    import numpy as np

    if not values:
        return {"median_ms": float("nan"), "mean_ms": float("nan")}
    return {"median_ms": 1e3 * float(np.median(values)), "mean_ms": 1e3 * float(np.mean(values))}


def _pass(
    args: argparse.Namespace,
    seq: Path,
    models: Any,
    methods: list[str],
    max_frames: int | None = None,
) -> tuple[list[dict[str, Any]], float]:
    """One run of the pipeline over the demo sequence with ``methods`` (its first
    ``max_frames``, default ``--max-frames``): its records and wall time."""
    from fresh.demo import DEMO_TARGET
    from fresh.evaluation import load_run
    from fresh.pipeline import PipelineOptions
    from fresh.runner import run_sequence

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sequence(
            seq,
            Path(tmp),
            models=models,
            target=DEMO_TARGET,
            methods=methods,
            options=PipelineOptions(preset=args.preset),
            progress=False,
            max_frames=args.max_frames if max_frames is None else max_frames,
            workers=args.workers,
        )
        wall = time.perf_counter() - t0
        _, records = load_run(Path(tmp))
    return records, wall


def _time_run(args: argparse.Namespace, seq: Path, threads: int | None) -> dict[str, Any]:
    """One timing run: per-stage statistics and per-method cost.

    After a warm-up pass over the first frames, two passes over the frames: every method (MC on every frame: where a head twin is
    the deterministic net with a mask input, each channel's keypoints and MC samples
    come from one run of the twin), and the methods without MC (a run of each
    deterministic net). ``landmarks`` is the second pass's, ``mc_sampling`` what MC
    adds in the first, per frame (its landmark and MC stages less the deterministic
    nets' of the same frame)."""
    import numpy as np

    from fresh.demo import DEMO_TARGET
    from fresh.pipeline import DEFAULT_METHODS, TRACKED, PipelineModels

    models = PipelineModels.load(
        args.models, DEMO_TARGET, threads=threads, mc_dropout=args.mc_dropout
    )
    with_mc = list(DEFAULT_METHODS)
    without_mc = [m for m in with_mc if TRACKED.get(m, m) != "ransac-fusion"]
    # warm-up: ONNX Runtime sizes its buffers on a model's first runs (the first two
    # frames cost 2–3× the others), which the timed passes should not measure
    _pass(args, seq, models, with_mc, max_frames=min(3, args.max_frames))
    rec_mc, wall = _pass(args, seq, models, with_mc)
    rec, _ = _pass(args, seq, models, without_mc)
    n = len({r["frame"] for r in rec_mc})

    def per_frame(records: list[dict[str, Any]], key: str) -> dict[int, float]:
        first = records[0]["method"]
        return {r["frame"]: r["times_s"].get(key, 0.0) for r in records if r["method"] == first}

    lm, lm_mc, mc = (per_frame(rec, "landmarks"), per_frame(rec_mc, "landmarks"),
                     per_frame(rec_mc, "mc_sampling"))  # fmt: skip
    shared: dict[str, list[float]] = {
        "detection": list(per_frame(rec, "detection").values()),
        "landmarks": list(lm.values()),
        "mc_sampling": [lm_mc[f] + mc[f] - lm[f] for f in lm_mc if f in lm],
    }
    boxes = {r["frame"]: r["bbox"] for r in rec_mc if r["method"] == rec_mc[0]["method"]}
    fusion: dict[str, list[float]] = {m: [] for m in with_mc}
    tracking: dict[str, list[float]] = {m: [] for m in TRACKED}
    # the methods with MC timed in the pass with MC, the others in the pass without
    timed = [r for r in rec_mc if r["method"] not in without_mc] + rec
    for r in timed:
        fusion[r["method"]].append(r["times_s"].get("fusion", 0.0))
        if r["method"] in TRACKED:
            tracking[r["method"]].append(r["times_s"].get("tracking", 0.0))
    mean = {k: float(np.mean(v)) if v else 0.0 for k, v in shared.items()}
    methods = {}
    for m in fusion:
        if not fusion[m]:
            continue
        base_m = TRACKED.get(m, m)  # a tracked method costs its per-frame method + tracking
        single = base_m in ("rgb-only", "event-only")
        per = (
            mean["detection"]
            + mean["landmarks"] / (2 if single else 1)
            + (mean["mc_sampling"] if base_m == "ransac-fusion" else 0.0)
            + float(np.mean(fusion[base_m]))
            + (float(np.mean(tracking[m])) if tracking.get(m) else 0.0)
        )
        methods[m] = {"ms_per_frame": 1e3 * per, "frames_per_s": 1.0 / per}
    stages = {k: _stats(v) for k, v in shared.items()}
    stages.update({f"fusion {m}": _stats(v) for m, v in fusion.items() if m not in TRACKED})
    stages.update({f"tracking {m}": _stats(v) for m, v in tracking.items() if v})
    one_pass = [
        bool(
            mc is not None
            and hasattr(mc, "is_mask_input_twin_of")
            and mc.is_mask_input_twin_of(det)
        )
        for mc, det in (
            (models.landmarks_rgb_mc, models.landmarks_rgb),
            (models.landmarks_event_mc, models.landmarks_event),
        )
    ]
    return {
        "threads": threads,
        "providers": list(models.landmarks_rgb.session.get_providers()),
        "frames": n,
        "one_pass": {"rgb": one_pass[0], "event": one_pass[1]},
        "stages": stages,
        "methods": methods,
        "one_pass_ms_per_frame": 1e3 * wall / n,
        "boxes": boxes,
        "mean_s": mean,
        "fusion_mean_s": float(np.mean(fusion["ransac-fusion"]))
        if fusion["ransac-fusion"]
        else 0.0,
    }


def _time_anchor(
    seq: Path, boxes: dict[int, list[float]], threads: int | None, frames: int, q: int
) -> dict[str, Any]:
    """The anchor's landmark and MC stages on the first ``frames`` frames with a box, as
    :meth:`fresh.pipeline.Pipeline.estimate` runs them (both channels, seeded masks)."""
    import numpy as np

    from fresh.anchor import write_hrnet_w32
    from fresh.dataset import Sequence as FreshSequence
    from fresh.demo import cache_dir
    from fresh.models import LandmarkRegressor

    root = cache_dir() / "anchor"
    det = LandmarkRegressor(write_hrnet_w32(root / "hrnet-w32-512.onnx"), threads=threads)
    mc = LandmarkRegressor(
        write_hrnet_w32(root / "hrnet-w32-512-mc.onnx", mc=True), threads=threads
    )
    s = FreshSequence(seq)
    lm, mcs = [], []
    for i in [f for f in sorted(boxes) if len(boxes[f]) == 4][:frames]:
        rgb, ev = s.rgb(i), np.repeat(s.event(i)[..., None], 3, axis=2)
        box = boxes[i]
        t0 = time.perf_counter()
        det.predict(rgb, box)
        det.predict(ev, box)
        lm.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        mc.predict_mc(rgb, box, q, seed=2 * i)
        mc.predict_mc(ev, box, q, seed=2 * i + 1)
        mcs.append(time.perf_counter() - t0)
    return {
        "threads": threads,
        "frames": len(lm),
        "landmarks": _stats(lm),
        "mc_sampling": _stats(mcs),
    }


def run(args: argparse.Namespace) -> int:
    from fresh.demo import DEMO_TARGET, cache_dir, make_demo_data
    from fresh.runner import model_threads

    root = cache_dir() / "demo" / f"{DEMO_TARGET}-{args.frames}"
    seq = make_demo_data(root, frames=args.frames)[0]
    thread_list: list[int | None] = (
        list(args.threads) if args.threads else [model_threads(args.workers, None)]
    )
    from fresh.models import provider_problem

    problem = provider_problem()
    if problem:
        print(f"fresh bench: {problem}")
    runs = [_time_run(args, seq, t) for t in thread_list]
    print(
        f"fresh bench: {runs[0]['frames']} frames of {seq.name}, preset {args.preset}, "
        f"workers {args.workers}; ONNX Runtime threads per model: "
        f"{', '.join('default' if t is None else str(t) for t in thread_list)}"
    )
    head = " ".join(f"{'median ms':>10s} {'mean ms':>9s}" for _ in runs)
    print(f"\n{'stage':28s} {head}")
    for k in runs[0]["stages"]:
        vals = " ".join(
            f"{r['stages'][k]['median_ms']:10.2f} {r['stages'][k]['mean_ms']:9.2f}" for r in runs
        )
        print(f"{k:28s} {vals}")
    head = " ".join(f"{'ms/frame':>10s} {'frames/s':>9s}" for _ in runs)
    print(f"\n{'method':28s} {head}")
    for m in runs[0]["methods"]:
        vals = " ".join(
            f"{r['methods'][m]['ms_per_frame']:10.2f} {r['methods'][m]['frames_per_s']:9.2f}"
            for r in runs
        )
        print(f"{m:28s} {vals}")
    for r in runs:
        print(
            f"all methods from one inference pass, threads {r['threads'] or 'default'}: "
            f"{r['one_pass_ms_per_frame']:.1f} ms/frame "
            f"({1e3 / r['one_pass_ms_per_frame']:.2f} frames/s; {', '.join(r['providers'])})"
        )
    anchors = []
    if args.anchor:
        from fresh.pipeline import PipelineOptions

        q = PipelineOptions().mc_samples
        for r in runs:
            a = _time_anchor(seq, r["boxes"], r["threads"], args.anchor_frames, q)
            mean = r["mean_s"]
            a_lm, a_mc = a["landmarks"]["mean_ms"] / 1e3, a["mc_sampling"]["mean_ms"] / 1e3
            anchor_frame = mean["detection"] + a_lm + a_mc + r["fusion_mean_s"]
            fresh_frame = 1e-3 * r["methods"]["ransac-fusion"]["ms_per_frame"]
            a.update(
                fresh_over_anchor={
                    "landmarks": mean["landmarks"] / a_lm,
                    "mc_sampling": mean["mc_sampling"] / a_mc,
                    "ransac-fusion": fresh_frame / anchor_frame,
                },
                anchor_ransac_fusion_frames_per_s=1.0 / anchor_frame,
            )
            anchors.append(a)
        print(
            f"\nthe paper's configuration (HRNet-W32, 512² crops, 128² heatmaps, Q = {q}, "
            f"random weights; fresh.anchor), {anchors[0]['frames']} frames, the same boxes:"
        )
        print(
            f"{'threads':>8s} {'stage':14s} {'anchor ms':>10s} {'fresh ms':>9s} {'fresh/anchor':>13s}"
        )
        for r, a in zip(runs, anchors, strict=True):
            for stage in ("landmarks", "mc_sampling"):
                print(
                    f"{r['threads'] or 'default'!s:>8s} {stage:14s} "
                    f"{a[stage]['mean_ms']:10.1f} {1e3 * r['mean_s'][stage]:9.1f} "
                    f"{a['fresh_over_anchor'][stage]:13.4f}"
                )
            print(
                f"{r['threads'] or 'default'!s:>8s} {'ransac-fusion':14s} "
                f"{1e3 / a['anchor_ransac_fusion_frames_per_s']:10.1f} "
                f"{r['methods']['ransac-fusion']['ms_per_frame']:9.1f} "
                f"{a['fresh_over_anchor']['ransac-fusion']:13.4f}"
            )
    if args.json:
        import datetime
        import os

        from fresh.runner import cpu_model

        out = {
            "date": datetime.date.today().isoformat(),
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "sequence": seq.name,
            "preset": args.preset,
            "mc_dropout": args.mc_dropout,
            "workers": args.workers,
            "provider_problem": problem,
            "runs": [{k: v for k, v in r.items() if k not in ("boxes", "mean_s")} for r in runs],
            "anchor": anchors,
        }
        args.json.write_text(json.dumps(out, indent=2) + "\n")
        print(f"\nfresh bench: wrote {args.json}")
    return 0
