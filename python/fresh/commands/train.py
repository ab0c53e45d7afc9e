"""``fresh train``: train fresh's detectors and landmark regressors (needs ``fresh[train]``).

``fresh train landmarks --data DIR... --val DIR... --target satty --channel rgb --out DIR
[--stages 128:2.5:3000,256:2:2000] [--batch 16] [--seed 0] [--device auto] [--threads 1]
[--precision fp32|bf16|auto] [--heatmap-stride 4|2] [--antialias] [--init CKPT|MODEL.onnx] [--resume]
[--max-minutes M] [--nproc N]`` trains a landmark regressor with the curriculum (``--nproc``,
or ``torchrun``: data-parallel, see :func:`fresh.train.trainer.train`); ``fresh train
detector ...`` a CenterNet-style detector (default stage 256:0:4000); ``fresh train
export CKPT OUT.onnx [--mc]`` writes the ONNX model with its metadata (``--mc``: the
explicit-mask MC-dropout variant of the same weights). Training reads only FRESH-layout
folders with ``train.json`` (``fresh synth`` training sets); validation reads ``test.json``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from fresh.exceptions import FreshError

NAME = "train"
HELP = "train a detector or landmark regressor on fresh synth data, or export one to ONNX"

_DEFAULT_STAGES = {"landmarks": "128:2.5:3000,256:2:2000", "detector": "256:0:4000"}


def _need_torch() -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise FreshError(
            "fresh train needs PyTorch: from a checkout, install the training extra with "
            "pip install '.[train]' (it brings torch and onnx)"
        ) from None


def register(parser: argparse.ArgumentParser) -> None:
    """Adds ``landmarks``, ``detector`` and ``export``."""
    sub = parser.add_subparsers(dest="train_command", metavar="ACTION", required=True)
    for kind in ("landmarks", "detector"):
        p = sub.add_parser(kind, help=f"train a {kind} model", description=f"Train a {kind} model.")
        p.add_argument(
            "--data",
            type=Path,
            nargs="+",
            required=True,
            help="training sequence folders (or folders of them)",
        )
        p.add_argument(
            "--val", type=Path, nargs="*", default=[], help="held-out sequence folders (test.json)"
        )
        p.add_argument(
            "--target", required=True, help="target name written into the model (e.g. satty)"
        )
        p.add_argument("--channel", choices=["rgb", "event"], required=True)
        p.add_argument(
            "--out", type=Path, required=True, help="run folder: checkpoints, log, curves"
        )
        p.add_argument(
            "--stages",
            default=_DEFAULT_STAGES[kind],
            help="curriculum size:sigma:steps[:lr],... (default %(default)s)",
        )
        p.add_argument(
            "--batch", type=int, default=16, help="samples a step, per process (default 16)"
        )
        p.add_argument(
            "--nproc",
            type=int,
            default=1,
            metavar="N",
            help="data-parallel processes on this machine, one per GPU on CUDA (gloo on "
            "the CPU); each takes --batch samples a step, N x batch in all (default 1; "
            "under torchrun, leave it out: the run joins torchrun's processes)",
        )
        p.add_argument("--seed", type=int, default=0)
        p.add_argument(
            "--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:1, ..."
        )
        p.add_argument("--threads", type=int, default=1, help="PyTorch CPU threads (default 1)")
        p.add_argument("--dropout", type=float, default=0.1 if kind == "landmarks" else 0.0)
        p.add_argument(
            "--dropout-where",
            choices=["encoder", "stem"],
            default="encoder",
            help="the paper: after every encoder activation; the authors' code: stem only",
        )
        if kind == "landmarks":
            p.add_argument(
                "--loss",
                choices=["dist", "mse"],
                default="dist",
                help="dist: spatial-softmax cross-entropy + soft-argmax L1 (default); "
                "mse: MSE on the Gaussian heatmaps",
            )
            p.add_argument(
                "--heatmap-stride",
                type=int,
                choices=[4, 2],
                default=4,
                help="input pixels per heatmap cell (default 4; 2 adds a decoder stage: "
                "128² maps at 256² crops, the paper's map size)",
            )
        p.add_argument(
            "--antialias",
            action="store_true",
            help="low-pass filter inputs that shrink the image, keeping event edges "
            "(fresh.models.warp_crop; written into the model, which is then given such "
            "inputs at inference)",
        )
        p.add_argument(
            "--init",
            default=None,
            help="checkpoint (.pt) or exported model (.onnx, e.g. a shipped default) whose "
            "weights of matching name and shape start the run (fine-tuning; new layers, "
            "e.g. a stride-2 stage, start as initialised)",
        )
        p.add_argument("--widths", default=None, help="five channel widths, e.g. 12,24,32,48,64")
        p.add_argument(
            "--ema",
            type=float,
            default=0.0,
            metavar="DECAY",
            help="keep a moving average of the weights (e.g. 0.999: about the last 1,000 "
            "steps); validation and export use it (default 0: off)",
        )
        p.add_argument("--val-every", type=int, default=250)
        p.add_argument("--ckpt-every", type=int, default=200)
        p.add_argument(
            "--cache-gb",
            type=float,
            default=8.0,
            help="decoded training frames kept in memory, GB (default 8; ≈ 1.7 per 1,000 "
            "RGB frames); frames beyond it are decoded again when drawn",
        )
        p.add_argument(
            "--precision",
            choices=["fp32", "bf16", "auto"],
            default="fp32",
            help="bf16: bfloat16 autocast, about 2x faster on CPUs with AMX / AVX-512 BF16 "
            "and on recent GPUs (weights and losses stay float32), emulated and slower on "
            "other CPUs; auto: bf16 where it is native, else fp32",
        )
        p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
        p.add_argument(
            "--stop-after",
            type=int,
            default=None,
            metavar="STEP",
            help="stop at this step (OUT/last.pt saved; --resume continues exactly as an "
            "uninterrupted run), e.g. to export an intermediate model",
        )
        p.add_argument(
            "--max-minutes",
            type=float,
            default=None,
            help="stop (with a checkpoint) after this long",
        )
        p.set_defaults(func=_run_train, kind=kind)
    e = sub.add_parser("export", help="export a checkpoint to ONNX with fresh's metadata")
    e.add_argument("checkpoint", type=Path)
    e.add_argument("output", type=Path)
    e.add_argument(
        "--mc", action="store_true", help="the MC-dropout variant (explicit random mask)"
    )
    e.add_argument("--size", type=int, default=None, help="input size (default: the last stage's)")
    e.set_defaults(func=_run_export)


def _run_train(args: argparse.Namespace) -> int:
    _need_torch()
    from fresh.train.trainer import TrainConfig, parse_stages, train

    widths = [int(w) for w in args.widths.split(",")] if args.widths else None
    cfg = TrainConfig(
        kind=args.kind,
        channel=args.channel,
        target=args.target,
        data=[str(p) for p in args.data],
        val=[str(p) for p in args.val],
        out=str(args.out),
        stages=parse_stages(args.stages),
        batch=args.batch,
        nproc=args.nproc,
        seed=args.seed,
        device=args.device,
        threads=args.threads,
        dropout=args.dropout,
        dropout_where=args.dropout_where,
        val_every=args.val_every,
        ckpt_every=args.ckpt_every,
        cache_gb=args.cache_gb,
        precision=args.precision,
        heatmap_stride=getattr(args, "heatmap_stride", 4),
        init=args.init,
        ema=args.ema,
        antialias=args.antialias,
        loss=getattr(args, "loss", "mse"),
    )
    if widths is not None:
        cfg.widths = widths
    elif args.kind == "detector":
        cfg.widths = [8, 16, 24, 32, 48]
    last = train(cfg, resume=args.resume, max_minutes=args.max_minutes, stop_after=args.stop_after)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 says it
        print(f"checkpoint: {last}")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    _need_torch()
    from fresh.train.export import export_checkpoint

    info = export_checkpoint(args.checkpoint, args.output, mc=args.mc, size=args.size)
    print(f"{args.output}: {info.kind} {info.channel} {info.target} input {info.input_size}")
    return 0
