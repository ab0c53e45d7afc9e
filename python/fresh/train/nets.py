"""The networks of fresh's training recipe (PyTorch).

- :class:`HeatmapNet`: a small fully convolutional U-Net-style landmark regressor, Z
  heatmaps at stride 4 (or 2: one more decoder stage), dropout (p = 0.1) after each
  activation of the encoder (the paper) or of the stem only (the authors' code:
  ``dropout_where="stem"``);
- :class:`CenterNet`: a small CenterNet-style detector (centre heatmap, box size and
  offset at stride 4) and :class:`DetectorExport`, which decodes the best box inside the
  graph so the ONNX file meets the detector contract (``boxes``, ``scores``).

:class:`MCDropout` is the dropout layer: ordinary dropout while training; at export
either nothing (the deterministic twin) or an explicit random mask (``rand_like <
keep → × mask / keep``, which ONNX exports as RandomUniformLike → Less → Cast → Mul →
Div) that ONNX Runtime keeps at inference.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

DropoutMode = Literal["train", "off", "mask"]


class MCDropout(nn.Module):
    """Dropout whose inference behaviour is chosen by :func:`set_dropout_mode`."""

    def __init__(self, p: float = 0.1) -> None:
        super().__init__()
        self.p = p
        self.mode: DropoutMode = "train"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p <= 0:
            return x
        if self.mode == "mask":
            keep = 1.0 - self.p
            mask = (torch.rand_like(x) < keep).to(x.dtype)
            return x * mask / keep
        if self.mode == "off":
            return x
        return F.dropout(x, self.p, self.training)


def set_dropout_mode(model: nn.Module, mode: DropoutMode) -> None:
    """Sets every :class:`MCDropout` of ``model`` to ``mode``."""
    for m in model.modules():
        if isinstance(m, MCDropout):
            m.mode = mode


def conv_bn(cin: int, cout: int, stride: int = 1, p: float = 0.0) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]
    if p > 0:
        layers.append(MCDropout(p))
    return nn.Sequential(*layers)


class Block(nn.Sequential):
    def __init__(self, cin: int, cout: int, stride: int, p: float) -> None:
        super().__init__(conv_bn(cin, cout, stride, p), conv_bn(cout, cout, 1, p))


class Up(nn.Module):
    def __init__(self, cin: int, cskip: int, cout: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(conv_bn(cin + cskip, cout), conv_bn(cout, cout))

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        return self.conv(torch.cat([x, skip], dim=1))


class Backbone(nn.Module):
    """Stride-4 features of a U-Net: stem (two stride-2 convs), three encoder stages
    (strides 8, 16, 32), decoder back to stride 4; with ``out_stride=2`` one more decoder
    stage joins the stem's first (stride-2) features, at ``widths[0]`` channels."""

    def __init__(
        self,
        widths: tuple[int, int, int, int, int] = (16, 32, 48, 64, 96),
        p: float = 0.1,
        dropout_where: Literal["encoder", "stem", "none"] = "encoder",
        out_stride: int = 4,
    ) -> None:
        super().__init__()
        if out_stride not in (2, 4):
            raise ValueError(f"out_stride must be 2 or 4, got {out_stride}")
        w0, w1, w2, w3, w4 = widths
        ps = p if dropout_where in ("encoder", "stem") else 0.0
        pe = p if dropout_where == "encoder" else 0.0
        self.stem = nn.Sequential(conv_bn(3, w0, 2, ps), conv_bn(w0, w1, 2, ps))
        self.e1 = Block(w1, w2, 2, pe)
        self.e2 = Block(w2, w3, 2, pe)
        self.e3 = Block(w3, w4, 2, pe)
        self.d2 = Up(w4, w3, w3)
        self.d1 = Up(w3, w2, w2)
        self.d0 = Up(w2, w1, w1)
        self.out_stride = out_stride
        self.dm1 = Up(w1, w0, w0) if out_stride == 2 else None
        self.out_channels = w0 if out_stride == 2 else w1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s2 = self.stem[0](x)
        s4 = self.stem[1](s2)
        s8 = self.e1(s4)
        s16 = self.e2(s8)
        s32 = self.e3(s16)
        y = self.d2(s32, s16)
        y = self.d1(y, s8)
        y = self.d0(y, s4)
        return y if self.dm1 is None else self.dm1(y, s2)


class HeatmapNet(nn.Module):
    """Z heatmaps at ``stride`` (4 or 2) of a square crop in [0, 1]. The paper's maps are
    128² (512² crops at stride 4); stride 2 gives them at 256² crops."""

    def __init__(
        self,
        num_landmarks: int,
        widths: tuple[int, int, int, int, int] = (16, 32, 48, 64, 96),
        p: float = 0.1,
        dropout_where: Literal["encoder", "stem", "none"] = "encoder",
        stride: int = 4,
    ) -> None:
        super().__init__()
        self.num_landmarks = num_landmarks
        self.stride = stride
        self.backbone = Backbone(widths, p, dropout_where, stride)
        self.head = nn.Conv2d(self.backbone.out_channels, num_landmarks, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x))


class SpatialSoftmax(nn.Module):
    """Wraps a :class:`HeatmapNet` trained with the distribution loss: each of its Z
    maps becomes a probability distribution over the cells, so the peak value is the
    landmark's confidence in (0, 1] (argmax and neighbour order are unchanged)."""

    def __init__(self, net: HeatmapNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.net(x)
        n, z, h, w = y.shape
        return torch.softmax(y.reshape(n, z, h * w), dim=2).reshape(n, z, h, w)


class CenterNet(nn.Module):
    """Centre heatmap (logits), box size (w, h in input pixels / 64) and sub-cell
    offset, all at stride 4."""

    stride = 4
    size_unit = 64.0

    def __init__(
        self, widths: tuple[int, int, int, int, int] = (16, 24, 32, 48, 64), p: float = 0.0
    ) -> None:
        super().__init__()
        self.backbone = Backbone(widths, p, "none" if p <= 0 else "stem")
        c = self.backbone.out_channels
        self.hm = nn.Sequential(conv_bn(c, c), nn.Conv2d(c, 1, 1))
        self.wh = nn.Sequential(conv_bn(c, c), nn.Conv2d(c, 2, 1))
        self.off = nn.Sequential(conv_bn(c, c), nn.Conv2d(c, 2, 1))
        nn.init.constant_(self.hm[-1].bias, -2.19)  # type: ignore[arg-type]  # prior 0.1, as CenterNet

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        f = self.backbone(x)
        return self.hm(f), self.wh(f), self.off(f)


class DetectorExport(nn.Module):
    """Wraps a :class:`CenterNet`: image → ``boxes`` (N×1×4, input pixels), ``scores``
    (N×1), the best centre's box."""

    def __init__(self, net: CenterNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hm, wh, off = self.net(x)
        n, _, h, w = hm.shape
        flat = torch.sigmoid(hm).reshape(n, h * w)
        score, idx = flat.max(dim=1)
        ys = torch.div(idx, w, rounding_mode="floor")
        xs = idx - ys * w
        g = idx.reshape(n, 1, 1).expand(n, 2, 1)
        whv = wh.reshape(n, 2, h * w).gather(2, g).reshape(n, 2) * self.net.size_unit
        ofv = off.reshape(n, 2, h * w).gather(2, g).reshape(n, 2)
        s = float(self.net.stride)
        cx = (xs.to(x.dtype) + ofv[:, 0]) * s
        cy = (ys.to(x.dtype) + ofv[:, 1]) * s
        bw, bh = whv[:, 0].clamp(min=1.0), whv[:, 1].clamp(min=1.0)
        boxes = torch.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], dim=1)
        return boxes.reshape(n, 1, 4), score.reshape(n, 1)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
