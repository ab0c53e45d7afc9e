"""``fresh adapt``: the paper's test-time-adapted baselines (needs ``fresh[train]``).

``fresh adapt rgb-uda|event-zeta --target T --data SEQ... --out DIR [--models DIR]
[--source DIR...]`` fine-tunes the target's landmark model of the method's channel on
the unlabelled frames of the test sequences ``SEQ`` (:mod:`fresh.train.adapt`) and
writes ``DIR/<target>-<channel>-landmarks-<method>.onnx`` with ``DIR/index.json``;
``fresh run --models-adapted DIR --method rgb-uda,event-zeta`` runs them. The defaults
are the paper's settings.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fresh.commands.train import _need_torch

NAME = "adapt"
HELP = (
    "adapt a landmark model to unlabelled test sequences: the paper's RGB-UDA and Event-ζ "
    "baselines (needs fresh[train])"
)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "method",
        choices=["rgb-uda", "event-zeta"],
        help="rgb-uda: self-training with geometrically consistent pseudo-labels beside "
        "labelled synthetic crops (the RGB model); event-zeta: certified self-supervision "
        "(the event model)",
    )
    parser.add_argument("--target", required=True, help="target name (e.g. satty)")
    parser.add_argument(
        "--data",
        type=Path,
        nargs="+",
        required=True,
        help="the unlabelled test sequences (folders with frames/ and test.json, of which "
        "only the intrinsics are read; or folders of them)",
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="folder of the adapted models (and the runs)"
    )
    parser.add_argument(
        "--models",
        type=Path,
        help="models folder (index.json) with the landmark model to adapt and the "
        "detectors (default: the shipped models)",
    )
    parser.add_argument(
        "--model", type=Path, help="the landmark model to adapt (default: the folder's)"
    )
    parser.add_argument(
        "--source",
        type=Path,
        nargs="*",
        default=[],
        help="rgb-uda: the labelled synthetic training sets (fresh synth --kind train)",
    )
    parser.add_argument("--epochs", type=int, help="default 2 (rgb-uda), 10 (event-zeta)")
    parser.add_argument(
        "--batch", type=int, help="real crops a step (default 4 rgb-uda, 12 event-zeta)"
    )
    parser.add_argument(
        "--batch-source", type=int, help="rgb-uda: synthetic crops a step (default 12)"
    )
    parser.add_argument(
        "--lr",
        help="learning rate per epoch, comma-separated, the last repeating (default "
        "1e-3,1e-4 rgb-uda; 1e-4 for epochs 0-4 then 1e-5, event-zeta)",
    )
    parser.add_argument(
        "--noise-filter",
        type=float,
        dest="noise_confidence",
        help="event-zeta: the event noise filter's confidence (default 0.96)",
    )
    parser.add_argument(
        "--cert-threshold",
        type=float,
        dest="cert_threshold_px2",
        help="event-zeta: the certificate's first threshold, px² (default 100)",
    )
    parser.add_argument(
        "--cert-factor",
        type=float,
        help="event-zeta: the threshold's factor per epoch (default 0.975)",
    )
    parser.add_argument("--max-frames", type=int, help="only the first N frames of each sequence")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda")
    parser.add_argument("--threads", type=int, default=1, help="PyTorch CPU threads (default 1)")
    parser.add_argument(
        "--resume", action="store_true", help="continue after the last finished epoch"
    )
    parser.add_argument("--quiet", action="store_true", help="no per-epoch lines")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    _need_torch()
    from fresh import models
    from fresh.exceptions import FreshValueError
    from fresh.train.adapt import CHANNEL, adapt, default_config

    channel = CHANNEL[args.method]
    if args.model is not None:
        model = args.model
    else:
        infos = (
            models.list_models(args.models) if args.models is not None else models.list_default()
        )
        roles = models.model_roles(
            infos, args.target, where=str(args.models or "the shipped models")
        )
        info = roles[f"landmarks_{channel}"]
        assert info.path is not None
        model = info.path
    lr = None
    if args.lr:
        try:
            lr = [float(v) for v in args.lr.split(",")]
        except ValueError:
            raise FreshValueError(
                f"--lr: expected numbers separated by commas, got {args.lr!r}"
            ) from None
    cfg = default_config(
        args.method,
        target=args.target,
        model=str(model),
        data=[str(p) for p in args.data],
        out=str(args.out / f"run-{args.target}-{args.method}"),
        source=[str(p) for p in args.source],
        models=None if args.models is None else str(args.models),
        epochs=args.epochs,
        batch=args.batch,
        batch_source=args.batch_source,
        lr=lr,
        seed=args.seed,
        threads=args.threads,
        device=args.device,
        max_frames=args.max_frames,
        noise_confidence=args.noise_confidence,
        cert_threshold_px2=args.cert_threshold_px2,
        cert_factor=args.cert_factor,
    )

    def say(entry: dict[str, object]) -> None:
        if not args.quiet and entry.get("event") in ("start", "pseudo_labels", "epoch"):
            print(f"fresh adapt: {json.dumps(entry)}")

    path = adapt(cfg, resume=args.resume, log=say, out_models=args.out)
    print(f"fresh adapt: wrote {path} (listed in {args.out / 'index.json'})")
    return 0
