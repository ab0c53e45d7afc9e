"""The paper's landmark network configuration as an ONNX model with random weights: the
speed anchor of ``fresh bench --anchor``.

The FRESH paper regresses landmarks with HRNet-W32 (Sun et al., CVPR 2019) on 512² crops
with 128² heatmaps and Q = 32 MC-dropout samples. :func:`hrnet_w32` writes that network
as an ONNX graph built node by node (no PyTorch needed; ``onnx`` is): the stem (two
3×3 stride-2 convolutions to 64 channels), stage 1 (four bottlenecks, 256 channels),
stages 2–4 with 2, 3 and 4 parallel branches of 32·2ᵏ channels (1, 4 and 3 modules of
four basic blocks per branch, each module ending in the multi-resolution fusion: 1×1
convolutions and nearest upsampling from the coarser branches, chains of 3×3 stride-2
convolutions from the finer ones), the last module keeping the finest branch only, and
a 1×1 convolution to Z heatmaps. BatchNorm is folded into the convolutions' biases (what
ONNX Runtime does with an exported model anyway), and the MC variant carries the same
explicit dropout mask as fresh's own MC models (``RandomUniformLike → Less → Cast →
Mul``, p = 0.1) after the stem, so :meth:`fresh.models.LandmarkRegressor.predict_mc`
runs it through the same code path as the shipped models. The weights are random (He
initialisation, seeded): the anchor measures cost, not accuracy.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from fresh.exceptions import FreshValueError

__all__ = ["HRNET_W32_CHANNELS", "hrnet_w32", "write_hrnet_w32"]

HRNET_W32_CHANNELS = (32, 64, 128, 256)
"""Channels of HRNet-W32's four resolution branches."""
_MODULES = (1, 4, 3)  # fusion modules of stages 2, 3 and 4
_BLOCKS = 4  # residual blocks per branch and module (and bottlenecks of stage 1)


class _Graph:
    """A small ONNX graph builder: convolutions with random weights, ReLU, sums,
    nearest upsampling."""

    def __init__(self, seed: int) -> None:
        self.nodes: list[Any] = []
        self.inits: list[Any] = []
        self.rng = np.random.default_rng(seed)
        self.n = 0

    def name(self, kind: str) -> str:
        self.n += 1
        return f"{kind}_{self.n}"

    def conv(self, x: str, cin: int, cout: int, k: int = 3, stride: int = 1) -> str:
        from onnx import helper, numpy_helper

        w = self.rng.normal(0.0, np.sqrt(2.0 / (cin * k * k)), (cout, cin, k, k))
        b = np.zeros(cout)
        wn, bn, out = self.name("w"), self.name("b"), self.name("conv")
        self.inits += [
            numpy_helper.from_array(w.astype(np.float32), wn),
            numpy_helper.from_array(b.astype(np.float32), bn),
        ]
        pad = k // 2
        self.nodes.append(
            helper.make_node(
                "Conv",
                [x, wn, bn],
                [out],
                kernel_shape=[k, k],
                strides=[stride, stride],
                pads=[pad] * 4,
            )
        )
        return out

    def relu(self, x: str) -> str:
        from onnx import helper

        out = self.name("relu")
        self.nodes.append(helper.make_node("Relu", [x], [out]))
        return out

    def add(self, *xs: str) -> str:
        from onnx import helper

        out = xs[0]
        for x in xs[1:]:
            nxt = self.name("add")
            self.nodes.append(helper.make_node("Add", [out, x], [nxt]))
            out = nxt
        return out

    def upsample(self, x: str, factor: int) -> str:
        from onnx import helper, numpy_helper

        sn, out = self.name("scales"), self.name("up")
        scales = np.array([1.0, 1.0, factor, factor], dtype=np.float32)
        self.inits.append(numpy_helper.from_array(scales, sn))
        self.nodes.append(helper.make_node("Resize", [x, "", sn], [out], mode="nearest"))
        return out

    def dropout_mask(self, x: str, p: float) -> str:
        """fresh's explicit MC-dropout mask (:mod:`fresh.train.export`)."""
        from onnx import TensorProto, helper, numpy_helper

        keep = 1.0 - p
        kn, sn = self.name("keep"), self.name("inv_keep")
        self.inits += [
            numpy_helper.from_array(np.array(keep, dtype=np.float32), kn),
            numpy_helper.from_array(np.array(1.0 / keep, dtype=np.float32), sn),
        ]
        u, m, mf, y, out = (self.name(k) for k in ("u", "m", "mf", "y", "drop"))
        self.nodes += [
            helper.make_node("RandomUniformLike", [x], [u], dtype=TensorProto.FLOAT),
            helper.make_node("Less", [u, kn], [m]),
            helper.make_node("Cast", [m], [mf], to=TensorProto.FLOAT),
            helper.make_node("Mul", [x, mf], [y]),
            helper.make_node("Mul", [y, sn], [out]),
        ]
        return out

    # blocks
    def basic(self, x: str, c: int) -> str:
        y = self.relu(self.conv(x, c, c))
        return self.relu(self.add(self.conv(y, c, c), x))

    def bottleneck(self, x: str, cin: int, planes: int) -> str:
        y = self.relu(self.conv(x, cin, planes, 1))
        y = self.relu(self.conv(y, planes, planes))
        y = self.conv(y, planes, 4 * planes, 1)
        skip = x if cin == 4 * planes else self.conv(x, cin, 4 * planes, 1)
        return self.relu(self.add(y, skip))

    def fuse(self, xs: list[str], outputs: int) -> list[str]:
        ch = HRNET_W32_CHANNELS
        out = []
        for i in range(outputs):
            terms = []
            for j, x in enumerate(xs):
                if j == i:
                    terms.append(x)
                elif j > i:  # coarser: 1×1 to c_i, nearest upsampling
                    terms.append(self.upsample(self.conv(x, ch[j], ch[i], 1), 2 ** (j - i)))
                else:  # finer: 3×3 stride-2 convolutions, the last to c_i without ReLU
                    y = x
                    for k in range(i - j):
                        last = k == i - j - 1
                        y = self.conv(y, ch[j], ch[i] if last else ch[j], 3, 2)
                        if not last:
                            y = self.relu(y)
                    terms.append(y)
            out.append(self.relu(self.add(*terms)))
        return out


def hrnet_w32(
    *, crop: int = 512, landmarks: int = 18, mc: bool = False, p: float = 0.1, seed: int = 0
) -> Any:
    """The ONNX model (``onnx.ModelProto``) of HRNet-W32 for ``crop``² inputs and
    ``landmarks`` heatmaps of (crop / 4)², with random weights (``seed``); ``mc``: the
    explicit dropout mask (rate ``p``) after the stem."""
    try:
        from onnx import TensorProto, helper
    except ImportError:
        raise FreshValueError("the anchor model needs onnx: pip install onnx") from None
    if crop % 32:
        raise FreshValueError(f"crop must be a multiple of 32 (four halvings), got {crop}")
    g = _Graph(seed)
    ch = HRNET_W32_CHANNELS
    x = g.relu(g.conv("input", 3, 64, 3, 2))
    x = g.relu(g.conv(x, 64, 64, 3, 2))
    if mc:
        x = g.dropout_mask(x, p)
    cin = 64
    for _ in range(_BLOCKS):
        x = g.bottleneck(x, cin, 64)
        cin = 256
    branches = [g.relu(g.conv(x, 256, ch[0])), g.relu(g.conv(x, 256, ch[1], 3, 2))]
    for stage, modules in enumerate(_MODULES):
        nb = stage + 2
        if stage > 0:  # a new, coarser branch from the coarsest one
            branches.append(g.relu(g.conv(branches[-1], ch[nb - 2], ch[nb - 1], 3, 2)))
        for m in range(modules):
            for b in range(nb):
                for _ in range(_BLOCKS):
                    branches[b] = g.basic(branches[b], ch[b])
            last = stage == len(_MODULES) - 1 and m == modules - 1
            branches = g.fuse(branches, 1 if last else nb)
    heat = g.conv(branches[0], ch[0], landmarks, 1)
    inp = helper.make_tensor_value_info("input", TensorProto.FLOAT, ["N", 3, crop, crop])
    out = helper.make_tensor_value_info(
        heat, TensorProto.FLOAT, ["N", landmarks, crop // 4, crop // 4]
    )
    graph = helper.make_graph(g.nodes, "hrnet_w32", [inp], [out], g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model


def write_hrnet_w32(
    path: Path, *, crop: int = 512, landmarks: int = 18, mc: bool = False, seed: int = 0
) -> Path:
    """Writes :func:`hrnet_w32` to ``path`` with fresh's metadata (a landmark model of
    ``crop``² input, stride 4, the authors' quarter-shift decoding), unless a file made
    from the same arguments is there already; returns ``path``."""
    import onnx

    meta = {
        "kind": "landmarks",
        "channel": "rgb",
        "target": "anchor",
        "input_size": [crop, crop],
        "num_landmarks": landmarks,
        "heatmap_stride": 4,
        "mc_dropout": mc,
        "mc_samples": 32,
        "refine": "quarter",
        "recipe": f"hrnet-w32 random weights seed {seed} (speed anchor)",
    }
    stamp = path.with_name(path.name + ".stamp")
    if path.is_file() and stamp.is_file() and json.loads(stamp.read_text()) == meta:
        return path
    model = hrnet_w32(crop=crop, landmarks=landmarks, mc=mc, seed=seed)
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key = f"fresh.{k}"
        entry.value = v if isinstance(v, str) else json.dumps(v)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    onnx.save(model, str(tmp))
    tmp.replace(path)
    stamp.write_text(json.dumps(meta))
    return path
