"""``fresh run``: the pipeline on a FRESH-layout sequence."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fresh.pipeline import PipelineOptions

NAME = "run"
HELP = "run the pose pipeline (every method by default) on a FRESH-layout sequence"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", type=Path, help="sequence folder (frames/, test.json)")
    parser.add_argument("--out", type=Path, required=True, help="run directory to write")
    parser.add_argument("--models", type=Path, help="folder of models with an index.json")
    parser.add_argument("--target", help="target name (default: from the sequence name)")
    parser.add_argument(
        "--method",
        action="append",
        choices=[
            "rgb-only",
            "event-only",
            "ransac-fusion-prime",
            "ransac-fusion",
            "rgb-only-track",
            "event-only-track",
            "ransac-fusion-track",
            "all",
        ],
        help="method to run (repeatable; default all: the paper's four and the tracked "
        "ones, *-track: the same with a pose tracker over the frames)",
    )
    parser.add_argument(
        "--smooth",
        action="store_true",
        help="offline: the tracked methods (*-track) report the fixed-interval smoother's "
        "poses (forward filter, Rauch-Tung-Striebel backward), written at the end",
    )
    method = parser.add_argument_group(
        "the method's choices",
        "defaults: the paper's hyperparameters with the fast RANSAC preset; --paper sets "
        "exactly what the paper ran; an option given explicitly overrides either",
    )
    method.add_argument(
        "--paper",
        action="store_true",
        help="the paper's setup: --preset paper --variant paper --mc always --rgb-fallback "
        "--rgb-only-box gated",
    )
    method.add_argument(
        "--variant",
        choices=["paper", "code"],
        help="hyperparameters of the paper (k=3, mean; default) or of the authors' code "
        "(k=2, median)",
    )
    method.add_argument(
        "--preset",
        choices=["fast", "paper", "fixed-10k"],
        help="RANSAC preset (default fast: P3P + LO, adaptive, a success only beyond chance; "
        "paper: OpenCV's solvePnPRansac with EPnP and its 4-inlier rule; fixed-10k: "
        "10,000 EPnP samples)",
    )
    method.add_argument("--alpha", type=float, help="CMKD factor (default 0.2)")
    method.add_argument("--k-sigma", type=float, help="uncertainty = k × std (default 3)")
    method.add_argument(
        "--aggregation", choices=["mean", "median"], help="pooling of U (default mean)"
    )
    method.add_argument("--mc-samples", type=int, help="Q, MC-dropout samples (default 32)")
    method.add_argument(
        "--mc",
        choices=["always", "on-disagreement"],
        help="MC sampling every frame (default) or only when CMKD says the channels disagree",
    )
    method.add_argument(
        "--rgb-fallback",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the RGB detector's box until the event detector is strong (default on)",
    )
    method.add_argument(
        "--rgb-only-box",
        choices=["gated", "rgb"],
        help="box of rgb-only: the event-gated one as in the paper (default) or the RGB detector's",
    )
    method.add_argument(
        "--score-threshold", type=float, help="Alg. 1's score threshold (default 0.98)"
    )
    method.add_argument("--iou-threshold", type=float, help="Alg. 1's IoU threshold (default 0.6)")
    method.add_argument(
        "--threshold-px", type=float, help="RANSAC reprojection threshold (default 20 px)"
    )
    method.add_argument("--seed", type=int, help="RANSAC seed (default 0)")
    parser.add_argument(
        "--labels-unit",
        choices=["auto", "mm", "m"],
        default="auto",
        help="length unit of the label file (default auto: its 'unit' field, else mm)",
    )
    parser.add_argument(
        "--threads", type=int, help="ONNX Runtime threads per model (default 1 with --workers > 1)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        help="frames processed in parallel after detection (default: the usable cores)",
    )
    parser.add_argument("--override", type=Path, help="label file replacing the sequence's")
    parser.add_argument("--max-frames", type=int, help="only the first N frames")
    parser.add_argument(
        "--allow-landmark-mismatch",
        action="store_true",
        help="run models trained for other landmarks than the labels' (refused by default: "
        "keypoints of other points give wrong poses)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def options_from_args(args: argparse.Namespace) -> PipelineOptions:
    """The pipeline options of the command line: the base (``--paper``, ``--variant``),
    then every option given explicitly."""
    from fresh.pipeline import PipelineOptions

    variant = args.variant or "paper"
    if args.paper and variant == "code":
        raise SystemExit("fresh run: --paper and --variant code contradict each other")
    base = PipelineOptions.authors_code if variant == "code" else PipelineOptions
    if args.paper:
        base = PipelineOptions.paper
    overrides = {
        "preset": args.preset,
        "alpha": args.alpha,
        "k_sigma": args.k_sigma,
        "aggregation": args.aggregation,
        "mc_samples": args.mc_samples,
        "mc": None if args.mc is None else args.mc.replace("-", "_"),
        "rgb_fallback": args.rgb_fallback,
        "rgb_only_box": args.rgb_only_box,
        "score_threshold": args.score_threshold,
        "iou_threshold": args.iou_threshold,
        "threshold_px": args.threshold_px,
        "seed": args.seed,
    }
    return base(**{k: v for k, v in overrides.items() if v is not None})


def run(args: argparse.Namespace) -> int:
    from fresh.pipeline import ALL_METHODS, PipelineModels
    from fresh.runner import default_workers, guess_target, model_threads, run_sequence

    methods = list(ALL_METHODS) if not args.method or "all" in args.method else args.method
    options = options_from_args(args)
    target = args.target or guess_target(args.sequence)
    workers = args.workers or default_workers()
    threads = model_threads(workers, args.threads)
    models = (
        PipelineModels.from_dir(args.models, target, threads=threads)
        if args.models
        else PipelineModels.default(target, threads=threads)
    )
    out = run_sequence(
        args.sequence,
        args.out,
        models=models,
        target=target,
        methods=methods,
        options=options,
        labels_override=args.override,
        progress=not args.quiet,
        max_frames=args.max_frames,
        workers=workers,
        check_landmarks=not args.allow_landmark_mismatch,
        labels_unit=args.labels_unit,
        smooth=args.smooth,
    )
    print(f"fresh run: wrote {out / 'predictions.jsonl'} and {out / 'manifest.json'}")
    return 0
