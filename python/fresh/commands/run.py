"""``fresh run``: the pipeline on a FRESH-layout sequence."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fresh.pipeline import PipelineOptions

from fresh.commands import add_executor_arguments

NAME = "run"
HELP = "run the pose pipeline (the paper's methods by default) on FRESH-layout sequences"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "sequence", type=Path, nargs="+", help="sequence folders (frames/, test.json)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="run directory to write (several sequences: one run directory per sequence "
        "under it, named as the sequence)",
    )
    parser.add_argument("--models", type=Path, help="folder of models with an index.json")
    add_adapted_argument(parser)
    parser.add_argument("--target", help="target name (default: from the sequence name)")
    add_method_arguments(parser)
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
        help="cores used (default: the usable cores): one sequence here, frames processed "
        "in parallel after detection; several sequences or --executor ray, tasks in "
        "parallel (local processes, or the CPUs of a Ray cluster started for the job)",
    )
    parser.add_argument(
        "--range-frames",
        type=int,
        default=None,
        metavar="N",
        help="frames per task of a job (several sequences or --executor ray; default "
        "1000): longer sequences are split into frame ranges",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="run again what a run of the same inputs, models and options finished before "
        "(default: kept)",
    )
    add_executor_arguments(parser, default_workers=None, workers=False)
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


METHOD_CHOICES = (
    "rgb-only",
    "event-only",
    "ransac-fusion-prime",
    "ransac-fusion",
    "rgb-only-track",
    "event-only-track",
    "ransac-fusion-track",
    "rgb-uda",
    "event-zeta",
    "all",
)
"""What ``--method`` takes: :data:`fresh.pipeline.ALL_METHODS` and ``all``."""


def _method_list(text: str) -> list[str]:
    """One ``--method`` value: a method or a comma-separated list of them."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError(
            f"expected a method or a comma-separated list, got {text!r}"
        )
    bad = [t for t in items if t not in METHOD_CHOICES]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown method{'s' if len(bad) > 1 else ''} {', '.join(map(repr, bad))} "
            f"(choose from {', '.join(METHOD_CHOICES)})"
        )
    return items


def add_adapted_argument(parser: argparse.ArgumentParser) -> None:
    """``--models-adapted``, shared by ``fresh run`` and ``fresh benchmark``."""
    parser.add_argument(
        "--models-adapted",
        type=Path,
        metavar="DIR",
        help="folder of adapted landmark models with an index.json (models whose "
        "fresh.adaptation record names rgb-uda or event-zeta), for the methods rgb-uda and "
        "event-zeta; without --method the run adds those it has models for",
    )


def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """``--method`` and the method's choices (``--paper``, ``--preset``, ...), shared by
    ``fresh run`` and ``fresh benchmark``; :func:`options_from_args` reads them."""
    parser.add_argument(
        "--method",
        action="extend",
        type=_method_list,
        metavar="METHOD[,METHOD...]",
        help="methods to run, repeatable or comma-separated: "
        f"{', '.join(METHOD_CHOICES[:-1])}. Default all: the paper's four and the "
        "tracked ones (*-track: the same with a pose tracker over the frames), and with "
        "--models-adapted the adapted ones it has models for (rgb-uda, event-zeta: "
        "rgb-only and event-only with landmark networks adapted to the test images)",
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
        "--rgb-only-box gated --mc-dropout trained",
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
        "--mc-dropout",
        choices=["head", "trained"],
        help="the MC twins sampled: head (default; dropout on the heatmap head's input: "
        "one pass of the net per crop and Q heads, where the models folder has such "
        "twins) or trained (the masks where the nets were trained with dropout: Q whole "
        "passes, as the paper samples; --paper's)",
    )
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


def methods_from_args(args: argparse.Namespace, target: str) -> tuple[str, ...]:
    """The methods of ``--method`` for ``target``: those named, in order; none or
    ``all``: :data:`fresh.pipeline.DEFAULT_METHODS` and, with ``--models-adapted``, the
    adapted methods whose models that folder has for ``target``."""
    from fresh import jobs
    from fresh.models import ADAPTED_ROLES
    from fresh.pipeline import ADAPTED_METHODS, DEFAULT_METHODS

    asked = list(dict.fromkeys(args.method or []))
    if asked and "all" not in asked:
        return tuple(asked)
    methods = list(DEFAULT_METHODS)
    if args.models_adapted is not None:
        found = jobs.adapted_models(args.models_adapted, target)
        methods += [m for m in ADAPTED_METHODS if ADAPTED_ROLES[m] in found]
    methods += [m for m in asked if m != "all" and m not in methods]
    return tuple(methods)


def mc_dropout_from_args(args: argparse.Namespace) -> str:
    """``--mc-dropout``, else ``trained`` under ``--paper``, else ``head``."""
    return args.mc_dropout or ("trained" if args.paper else "head")


def run(args: argparse.Namespace) -> int:
    from fresh import jobs
    from fresh.exceptions import FreshValueError
    from fresh.pipeline import PipelineModels
    from fresh.runner import default_workers, guess_target, model_threads, run_sequence

    options = options_from_args(args)
    workers = args.workers or default_workers()
    if workers < 1:
        raise FreshValueError(f"--workers must be >= 1, got {workers}")
    several = len(args.sequence) > 1
    names = [s.name for s in args.sequence]
    if len(set(names)) != len(names):
        raise FreshValueError("fresh run: two of the sequences have the same folder name")
    todo = []
    for seq in args.sequence:
        target = args.target or guess_target(seq)
        job = jobs.RunJob(
            sequence=seq,
            out=args.out / seq.name if several else args.out,
            target=target,
            methods=methods_from_args(args, target),
            options=options,
            models_dir=args.models,
            labels_override=args.override,
            labels_unit=args.labels_unit,
            max_frames=args.max_frames,
            check_landmarks=not args.allow_landmark_mismatch,
            smooth=args.smooth,
            mc_dropout=mc_dropout_from_args(args),
            adapted_dir=args.models_adapted,
        )
        todo.append(job)
    range_frames = args.range_frames or jobs.DEFAULT_RANGE_FRAMES
    tasks: list[jobs.Task] = []
    kept = []
    for job in todo:
        planned = jobs.plan_run(
            job, range_frames=range_frames, executor=args.executor, force=args.force
        )
        if not planned:
            kept.append(job.sequence.name)
            print(f"fresh run: {job.out}: kept (finished before with the same inputs; --force)")
        tasks += planned
    if not tasks:
        return 0
    if args.executor == "local" and not several:
        # one sequence on this machine: frames in parallel on threads, streamed
        job = todo[0]
        threads = model_threads(workers, args.threads)
        models = PipelineModels.load(
            job.models_dir,
            job.target,
            threads=threads,
            mc_dropout=job.mc_dropout,
            adapted=job.adapted_dir,
        )
        out = run_sequence(
            job.sequence,
            job.out,
            models=models,
            target=job.target,
            methods=job.methods,
            options=options,
            labels_override=job.labels_override,
            progress=not args.quiet,
            max_frames=job.max_frames,
            workers=workers,
            check_landmarks=job.check_landmarks,
            labels_unit=job.labels_unit,
            smooth=job.smooth,
        )
        print(f"fresh run: wrote {out / 'predictions.jsonl'} and {out / 'manifest.json'}")
        return 0
    with jobs.make_executor(args.executor, workers=workers, address=args.address) as ex:
        jobs.run_tasks(ex, tasks, progress=not args.quiet, desc="fresh run", groups=kept)
    print(f"fresh run: wrote {len(todo) - len(kept)} run directories under {args.out}")
    return 0
