"""Starting a training run from an exported ONNX model (``fresh train --init MODEL.onnx``).

A user fine-tunes a shipped default model (or any model exported by ``fresh train
export``) on their own data without the PyTorch checkpoint it came from.

The export runs the network in inference mode, which folds each BatchNorm into the
convolution before it: the file holds one weight and one bias per convolution, and the
Conv node's name carries the module scope it came from
(``/net/backbone/e1/e1.0/e1.0.0/Conv`` → ``backbone.e1.0.0``). :func:`init_from_onnx`
maps each Conv node onto the network's ``Conv2d`` of the same module path and shape. A
convolution followed by a BatchNorm gets the folded weight, and its BatchNorm the
folded bias with unit scale and unit running variance, which is exact in inference
mode. Training mode normalises by batch statistics instead, which would rescale every
channel at the first step; :func:`calibrate_batchnorm` therefore measures each such
BatchNorm's input on training batches and moves its running statistics, scale and shift
to those statistics while keeping its inference-mode function unchanged, so that
training starts from the exported model.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fresh.exceptions import FreshValueError


def module_path(node_name: str) -> str:
    """The module path of an exported node from its scoped name:
    ``/net/backbone/stem.0/stem.0.0/Conv`` → ``net.backbone.stem.0.0`` (a scope that
    extends the one before it with ``.k`` is a child of a ``Sequential`` and replaces
    it). ``""`` for a node outside any module."""
    parts: list[str] = []
    for c in node_name.strip("/").split("/")[:-1]:
        if parts and c.startswith(parts[-1] + "."):
            parts[-1] = c
        else:
            parts.append(c)
    return ".".join(parts)


def _conv_weights(path: Path) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """(module path, weight, bias or None) of every Conv node whose weights are
    constants of the graph."""
    import onnx
    from onnx import numpy_helper

    try:
        m = onnx.load(str(path))
    except Exception as e:  # onnx raises DecodeError, OSError, ... on a bad file
        raise FreshValueError(f"init: {path}: not a readable ONNX model ({e})") from None
    consts: dict[str, np.ndarray] = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    alias: dict[str, str] = {}
    for n in m.graph.node:
        if n.op_type == "Constant" and n.attribute:
            consts[n.output[0]] = numpy_helper.to_array(n.attribute[0].t)
        elif n.op_type == "Identity":
            alias[n.output[0]] = n.input[0]

    def const(name: str) -> np.ndarray | None:
        for _ in range(16):  # follows Identity chains
            if name in consts:
                return consts[name]
            if name not in alias:
                return None
            name = alias[name]
        return None

    out = []
    for n in m.graph.node:
        if n.op_type != "Conv" or len(n.input) < 2:
            continue
        w = const(n.input[1])
        if w is None:
            continue
        b = const(n.input[2]) if len(n.input) > 2 and n.input[2] else None
        out.append((module_path(n.name), w, b))
    return out


def _find(mods: dict[str, nn.Module], path: str) -> str | None:
    """The module of ``mods`` that ``path`` names, dropping leading scopes (the export
    wraps the network, e.g. ``net.``) until one is a ``Conv2d``."""
    parts = path.split(".") if path else []
    for i in range(len(parts)):
        name = ".".join(parts[i:])
        if isinstance(mods.get(name), nn.Conv2d):
            return name
    return None


def _next_batchnorm(mods: dict[str, nn.Module], conv: str) -> str | None:
    """The BatchNorm right after ``conv`` in its ``Sequential`` (``…0`` → ``…1``)."""
    head, _, last = conv.rpartition(".")
    if not last.isdigit():
        return None
    bn = f"{head}.{int(last) + 1}" if head else str(int(last) + 1)
    return bn if isinstance(mods.get(bn), nn.BatchNorm2d) else None


def lineage_of_onnx(path: str | Path) -> list[dict[str, Any]]:
    """The lineage of a run started from the exported model ``path``: the model's own
    ``fresh.init_lineage``, then an entry for the run that trained it, from its metadata
    (``data`` and ``stages`` are empty for files exported before they were written; a
    model without fresh's metadata gets an entry with its file name alone)."""
    from fresh.models import ModelContractError, read_info

    try:
        info = read_info(path)
    except ModelContractError:
        return [{"run": Path(path).name, "data": [], "stages": [], "seed": None, "steps": 0}]
    x = info.extra

    def js(key: str, default: Any) -> Any:
        try:
            return json.loads(x[key]) if key in x else default
        except json.JSONDecodeError:
            return default

    own = {
        "run": Path(path).name,
        "data": js("train_data", []),
        "stages": js("stages", []),
        "seed": info.seed,
        "antialias": info.antialias,
        "precision": x.get("precision", ""),
        "steps": int(x["trained_steps"]) if x.get("trained_steps", "").isdigit() else 0,
        **({"ema": x["ema"]} if x.get("ema") else {}),
    }
    return [*js("init_lineage", []), own]


def init_from_onnx(
    model: nn.Module, path: str | Path
) -> tuple[int, list[str], list[dict[str, Any]], list[str]]:
    """Copies the convolutions of the exported model ``path`` into ``model`` where the
    module path and the shape match, unfolding BatchNorms as the module docstring says.

    Returns the number of tensors set, the names of ``model``'s tensors left as
    initialised, the new run's lineage and, for :func:`calibrate_batchnorm`, the
    BatchNorms that were set from folded weights. Refuses a file that sets nothing."""
    p = Path(path)
    if not p.is_file():
        raise FreshValueError(f"init: {p}: no such model file")
    mods = dict(model.named_modules())
    state = model.state_dict()
    taken: set[str] = set()
    folded: list[str] = []
    with torch.no_grad():
        for scope, w, b in _conv_weights(p):
            name = _find(mods, scope)
            if name is None or name + ".weight" in taken:
                continue
            conv = mods[name]
            assert isinstance(conv, nn.Conv2d)
            if tuple(conv.weight.shape) != w.shape:
                continue
            bn_name = _next_batchnorm(mods, name) if conv.bias is None else None
            bias = torch.from_numpy(np.array(b, dtype=np.float32)) if b is not None else None
            if conv.bias is None and bias is not None and bn_name is None:
                continue  # a bias with nowhere to go: not this network's layer
            if bias is not None and bias.shape != (w.shape[0],):
                continue
            conv.weight.copy_(torch.from_numpy(np.array(w, dtype=np.float32)))
            taken.add(name + ".weight")
            if conv.bias is not None:
                if bias is None:
                    conv.bias.zero_()
                else:
                    conv.bias.copy_(bias)
                taken.add(name + ".bias")
            if bn_name is not None:
                bn = mods[bn_name]
                assert isinstance(bn, nn.BatchNorm2d)
                shift = bias if bias is not None else torch.zeros(bn.num_features)
                # eval: (u − 0) / sqrt((1 − eps) + eps) · 1 + shift = u + shift, exactly
                bn.weight.fill_(1.0)
                bn.bias.copy_(shift)
                assert bn.running_mean is not None and bn.running_var is not None
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
                for t in ("weight", "bias", "running_mean", "running_var"):
                    taken.add(f"{bn_name}.{t}")
                if bn.num_batches_tracked is not None:
                    taken.add(f"{bn_name}.num_batches_tracked")
                folded.append(bn_name)
    if not taken:
        raise FreshValueError(
            f"init: {p}: no convolution of the model matches this network's module names "
            "and shapes (was it exported by fresh train export, with the same --widths?)"
        )
    new = sorted(k for k in state if k not in taken)
    return len(taken), new, lineage_of_onnx(p), folded


@torch.no_grad()
def calibrate_batchnorm(
    model: nn.Module, batches: Iterable[torch.Tensor], names: Iterable[str]
) -> int:
    """Sets each BatchNorm of ``names`` to the statistics of its input on ``batches``
    (running mean and variance), with scale and shift changed so that its
    inference-mode output is unchanged: training-mode batch statistics then start
    where the exported model's folded ones were. Returns the number of samples seen."""
    mods = dict(model.named_modules())
    bns = {n: mods[n] for n in names if isinstance(mods.get(n), nn.BatchNorm2d)}
    if not bns:
        return 0
    sums: dict[str, list[torch.Tensor]] = {n: [] for n in bns}
    hooks = []
    for n, bn in bns.items():

        def hook(_m: nn.Module, inp: tuple[torch.Tensor, ...], _o: Any, n: str = n) -> None:
            u = inp[0].detach().double()
            count = torch.full((u.shape[1],), float(u.numel() // u.shape[1]), dtype=u.dtype)
            sums[n].append(torch.stack([u.sum(dim=(0, 2, 3)), (u * u).sum(dim=(0, 2, 3)), count]))

        hooks.append(bn.register_forward_hook(hook))
    was_training = model.training
    model.eval()
    seen = 0
    try:
        for x in batches:
            model(x)
            seen += int(x.shape[0])
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    if seen == 0:
        return 0
    for n, bn in bns.items():
        assert isinstance(bn, nn.BatchNorm2d)
        s = torch.stack(sums[n]).sum(dim=0)
        mean = s[0] / s[2]
        var = (s[1] / s[2] - mean * mean).clamp(min=0.0)
        assert bn.running_mean is not None and bn.running_var is not None
        rm, rv = bn.running_mean.double(), bn.running_var.double()
        gamma, beta = bn.weight.double(), bn.bias.double()
        a = gamma / torch.sqrt(rv + bn.eps)  # the inference-mode map u ↦ a·u + c
        c = beta - rm * a
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(var)
        bn.weight.copy_(a * torch.sqrt(var + bn.eps))
        bn.bias.copy_(c + mean * a)
    return seen
