"""``fresh demo``: synthetic data, the paper's four methods and the tracker with the shipped models, Table 2,
figures and the overlays (frames, video, MCAP), offline."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "demo"
HELP = "make a small synthetic test set, run the four methods and the tracker with the shipped models, report"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("fresh-demo"),
        help="the demo's folder (default ./fresh-demo): the report in OUT/report (tables, "
        "figures; overlays in OUT/report/overlays/SEQUENCE: PNG frames, overlay.mp4 or "
        ".webm, overlay.mcap for Foxglove), the runs in OUT/runs; the data is cached in "
        "~/.cache/fresh ($FRESH_CACHE)",
    )
    parser.add_argument("--frames", type=int, default=48, help="frames per sequence")
    parser.add_argument(
        "--preset",
        default="fast",
        choices=["fast", "paper", "fixed-10k"],
        help="RANSAC preset (default fast: P3P + LO, adaptive, a success only beyond chance; "
        "paper: OpenCV's solvePnPRansac with EPnP; fixed-10k: 10,000 EPnP samples, slow)",
    )
    parser.add_argument("--models", type=Path, help="models folder instead of the shipped ones")
    parser.add_argument(
        "--mc-dropout",
        choices=["head", "trained"],
        default="head",
        help="the MC twins sampled (default head: dropout on the heatmap head's input; "
        "trained: the masks where the nets were trained with dropout, Q whole passes)",
    )
    parser.add_argument(
        "--no-video",
        action="store_true",
        help="skip the overlay video (the overlay frames and the MCAP stay)",
    )
    parser.add_argument(
        "--workers", type=int, help="frames in parallel after detection (default: the cores)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fresh.demo import run_demo

    res = run_demo(
        args.out,
        frames=args.frames,
        preset=args.preset,
        progress=not args.quiet,
        video=not args.no_video,
        models_dir=args.models,
        workers=args.workers,
        mc_dropout=args.mc_dropout,
    )
    paths = res["paths"]
    print()
    print(paths["table2.md"].read_text())
    from fresh.pipeline import DEFAULT_METHODS

    print("PnP failures per method (all demo sequences; for the tracker: frames without a pose):")
    methods = DEFAULT_METHODS
    for m in methods:
        n = sum(r.methods[m].failures for r in res["results"] if m in r.methods)
        print(f"  {m:22s} {n}")
    print("\nOverlays of ransac-fusion:")
    for key, path in paths.items():
        if key.startswith("overlay:"):
            _, seq, kind = key.split(":", 2)
            what = {"frames": "PNG frames", "video": "video", "mcap": "MCAP (Foxglove)"}
            print(f"  {seq:22s} {what.get(kind, kind):16s} {path}")
    s = res["seconds"]
    print(
        f"\nfresh demo: data {s['data']:.0f} s, pipeline {s['pipeline']:.0f} s, total {s['total']:.0f} s;"
        f" report in {args.out / 'report'}"
    )
    return 0
