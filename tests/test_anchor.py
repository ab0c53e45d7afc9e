"""The speed anchor (fresh.anchor): HRNet-W32 as the paper configures it, run through
the same LandmarkRegressor path as fresh's own models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx")

from fresh.anchor import hrnet_w32, write_hrnet_w32
from fresh.exceptions import FreshValueError
from fresh.models import LandmarkRegressor


def test_it_has_hrnet_w32s_published_size() -> None:
    """Sun et al. (2019), Table 1: pose HRNet-W32, 28.5 M parameters (BatchNorm folded
    here into the convolutions' biases, which the published count includes as its
    shift; the scale folds into the weights)."""
    model = hrnet_w32(crop=64)
    params = sum(int(np.prod(t.dims)) for t in model.graph.initializer if len(t.dims) == 4)
    assert 28.3e6 < params < 28.7e6, params
    with pytest.raises(FreshValueError, match="multiple of 32"):
        hrnet_w32(crop=100)


def test_it_runs_through_the_landmark_regressor(tmp_path: Path) -> None:
    det = LandmarkRegressor(write_hrnet_w32(tmp_path / "a.onnx", crop=64, landmarks=5))
    assert det.info.input_size == (64, 64) and det.info.num_landmarks == 5
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    lm = det.predict(img, [40, 30, 100, 90])
    assert lm.keypoints.shape == (5, 2)
    mc = LandmarkRegressor(write_hrnet_w32(tmp_path / "m.onnx", crop=64, landmarks=5, mc=True))
    a = mc.predict_mc(img, [40, 30, 100, 90], 4, seed=1).samples
    b = mc.predict_mc(img, [40, 30, 100, 90], 4, seed=1).samples
    assert a.shape == (4, 5, 2) and np.array_equal(a, b)
    crop = np.repeat(mc.preprocess(img, [40, 30, 100, 90])[0][None], 2, axis=0)
    maps = mc.heatmaps(crop, seed=3)
    assert not np.allclose(maps[0], maps[1]), "each sample has a mask of its own"
    # a file made from the same arguments is kept, others are made again
    before = (tmp_path / "a.onnx").stat().st_mtime_ns
    write_hrnet_w32(tmp_path / "a.onnx", crop=64, landmarks=5)
    assert (tmp_path / "a.onnx").stat().st_mtime_ns == before
    write_hrnet_w32(tmp_path / "a.onnx", crop=64, landmarks=6)
    assert LandmarkRegressor(tmp_path / "a.onnx").info.num_landmarks == 6
