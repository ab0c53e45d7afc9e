"""ONNX export of trained checkpoints, with fresh's metadata.

- landmark models: the deterministic twin (dropout removed) and the MC variant (the same
  weights, every dropout an explicit random mask, BatchNorm in inference mode), both
  from one dropout-trained network;
- detectors: :class:`fresh.train.nets.DetectorExport` (best box decoded in the graph).

Both have a dynamic batch dimension, so Q = 32 MC samples run as one batch.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import torch

from fresh.models import ModelInfo
from fresh.train.nets import DetectorExport, SpatialSoftmax, set_dropout_mode
from fresh.train.trainer import TrainConfig, build_model, heatmap_decoding, trained_weights


def data_names(dirs: list[str]) -> list[str]:
    """How an export names its training data (``fresh.train_data``): each folder relative
    to the folders' common parent, or its name alone when there is one, so that sets
    made under the same name in different places (one per tumbling seed) stay apart."""
    paths = [Path(d).resolve() for d in dirs]
    if len(paths) < 2:
        return [p.name for p in paths]
    root = Path(os.path.commonpath(paths))
    return [p.relative_to(root).as_posix() if p != root else p.name for p in paths]


def load_checkpoint(path: str | Path) -> tuple[torch.nn.Module, TrainConfig, dict[str, Any]]:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    cfg = TrainConfig.from_json(ck["config"])
    model = build_model(cfg, int(ck["num_landmarks"]))
    model.load_state_dict(trained_weights(ck))
    model.eval()
    return model, cfg, ck


def _export(module: torch.nn.Module, size: int, path: Path, outputs: list[str]) -> None:
    x = torch.rand(2, 3, size, size)
    axes = {"image": {0: "N"}, **{o: {0: "N"} for o in outputs}}
    # The TorchScript exporter, on purpose: it needs no onnxscript and maps rand_like to
    # RandomUniformLike directly; PyTorch ≥ 2.9 warns that it is deprecated.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        torch.onnx.export(
            module,
            (x,),
            str(path),
            input_names=["image"],
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=17,
            dynamo=False,
        )


def _set_metadata(path: Path, meta: dict[str, str]) -> None:
    import onnx
    from onnx import helper

    m = onnx.load(str(path))
    del m.metadata_props[:]
    helper.set_model_props(m, meta)
    onnx.save(m, str(path))


def export_checkpoint(
    ckpt: str | Path,
    out: str | Path,
    *,
    mc: bool = False,
    size: int | None = None,
    accuracy: dict[str, Any] | None = None,
) -> ModelInfo:
    """Exports ``ckpt`` to ``out`` (ONNX); ``mc`` for the random-mask landmark variant;
    ``size`` defaults to the size of the stage the checkpoint was trained at. Returns the metadata written."""
    model, cfg, ck = load_checkpoint(ckpt)
    if size is None:  # the stage the checkpoint was trained at (fully convolutional nets)
        stage = min(int(ck["stage"]), len(cfg.stages) - 1)
        if ck["step_in_stage"] == 0 and stage > 0 and ck["stage"] < len(cfg.stages):
            stage -= 1  # at a stage boundary: the finished stage
        size = cfg.stages[stage].size
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    extra = {
        "params": str(sum(p.numel() for p in model.parameters())),
        "trained_steps": str(ck["step"]),
        # what a later fine-tune from this file (--init MODEL.onnx) records as its lineage
        "train_data": json.dumps(data_names(cfg.data)),
        "stages": json.dumps([[s.size, s.sigma, s.steps, s.lr] for s in cfg.stages]),
        "precision": cfg.precision,
    }
    if cfg.channel == "rgb":  # the order the training images were decoded in
        extra["color_order"] = "rgb"
    if cfg.ema > 0:  # the exported weights are the run's moving average
        extra["ema"] = str(cfg.ema)
    lineage = ck.get("lineage", [])
    if lineage:  # a fine-tune (--init): the runs before it, and the steps of them all
        extra["init_lineage"] = json.dumps(lineage)
        extra["total_steps"] = str(int(ck["step"]) + sum(int(e["steps"]) for e in lineage))
    if cfg.kind == "landmarks":
        set_dropout_mode(model, "mask" if mc else "off")
        model.eval()  # BatchNorm in inference mode either way
        # distribution-loss nets output logits: the exported maps are their softmax
        head = SpatialSoftmax(model) if cfg.loss == "dist" else model  # type: ignore[arg-type]
        _export(head.eval(), size, out, ["heatmaps"])
        extra["dropout_p"] = str(cfg.dropout)
        extra["dropout_where"] = cfg.dropout_where
        extra["landmarks_3d"] = json.dumps(ck.get("landmarks_3d", []))
        info = ModelInfo(
            kind="landmarks",
            channel=cfg.channel,  # type: ignore[arg-type]
            target=cfg.target,
            input_size=(size, size),
            num_landmarks=int(ck["num_landmarks"]),
            heatmap_stride=cfg.heatmap_stride,
            refine=heatmap_decoding(cfg.loss),
            antialias=cfg.antialias,
            mc_dropout=mc,
            recipe=f"{cfg.recipe} heatmap-unet stride={cfg.heatmap_stride} antialias={cfg.antialias} loss={cfg.loss} stages={[(s.size, s.sigma, s.steps) for s in cfg.stages]}",
            seed=cfg.seed,
            accuracy=accuracy or {},
            extra=extra,
        )
    else:
        if mc:
            raise ValueError("detectors have no MC variant")
        _export(DetectorExport(model).eval(), size, out, ["boxes", "scores"])  # type: ignore[arg-type]
        info = ModelInfo(
            kind="detector",
            channel=cfg.channel,  # type: ignore[arg-type]
            target=cfg.target,
            input_size=(size, size),
            antialias=cfg.antialias,
            recipe=f"{cfg.recipe} centernet antialias={cfg.antialias} stages={[(s.size, s.steps) for s in cfg.stages]}",
            seed=cfg.seed,
            accuracy=accuracy or {},
            extra=extra,
        )
    _set_metadata(out, info.to_metadata())
    return info
