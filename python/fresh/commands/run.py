"""``fresh run``: the pipeline on a FRESH-layout sequence."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "run"
HELP = "run the pose pipeline (all four methods by default) on a FRESH-layout sequence"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequence", type=Path, help="sequence folder (frames/, test.json)")
    parser.add_argument("--out", type=Path, required=True, help="run directory to write")
    parser.add_argument("--models", type=Path, help="folder of models with an index.json")
    parser.add_argument("--target", help="target name (default: from the sequence name)")
    parser.add_argument(
        "--method",
        action="append",
        choices=["rgb-only", "event-only", "ransac-fusion-prime", "ransac-fusion", "all"],
        help="method to run (repeatable; default all)",
    )
    parser.add_argument(
        "--variant",
        choices=["paper", "code"],
        default="paper",
        help="hyperparameters of the paper (k=3, mean) or of the authors' code (k=2, median)",
    )
    parser.add_argument("--alpha", type=float, help="CMKD factor (default 0.2)")
    parser.add_argument("--seed", type=int, default=0, help="RANSAC seed")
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


def run(args: argparse.Namespace) -> int:
    from fresh.pipeline import METHODS, PipelineModels, PipelineOptions
    from fresh.runner import default_workers, guess_target, model_threads, run_sequence

    methods = list(METHODS) if not args.method or "all" in args.method else args.method
    overrides = {"seed": args.seed}
    if args.alpha is not None:
        overrides["alpha"] = args.alpha
    options = (
        PipelineOptions.authors_code(**overrides)
        if args.variant == "code"
        else PipelineOptions(**overrides)
    )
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
    )
    print(f"fresh run: wrote {out / 'predictions.jsonl'} and {out / 'manifest.json'}")
    return 0
