"""Detector score calibration (Platt scaling stored in a model's metadata)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from fresh import models as fm
from fresh.exceptions import FreshValueError


def test_platt_fit_recovers_a_known_logistic_relation() -> None:
    rng = np.random.default_rng(0)
    a, b = 2.5, 1.2
    z = rng.normal(0.0, 2.0, 20000)
    raw = 1.0 / (1.0 + np.exp(-z))
    correct = rng.random(z.size) < 1.0 / (1.0 + np.exp(-(a * z + b)))
    fa, fb = fm.fit_score_calibration(raw, correct, l2=0.0)
    assert fa == pytest.approx(a, rel=0.05) and fb == pytest.approx(b, abs=0.08)
    # the calibrated score is the frequency of correct boxes, bin by bin
    cal = fm.calibrate_scores(raw, (fa, fb))
    for lo, hi in [(0.1, 0.3), (0.4, 0.6), (0.8, 0.95)]:
        sel = (cal >= lo) & (cal < hi)
        assert correct[sel].mean() == pytest.approx(cal[sel].mean(), abs=0.03)


def test_platt_fit_stays_finite_on_separable_data_and_refuses_one_outcome() -> None:
    raw = np.r_[np.full(50, 0.94), np.full(50, 0.2)]
    ok = np.r_[np.ones(50, bool), np.zeros(50, bool)]
    a, b = fm.fit_score_calibration(raw, ok)
    assert np.isfinite([a, b]).all() and a > 0
    cal = fm.calibrate_scores(raw, (a, b))
    assert cal[:50].min() > 0.98 and cal[50:].max() < 0.05
    with pytest.raises(FreshValueError, match="both correct and wrong"):
        fm.fit_score_calibration(raw[:50], ok[:50])
    assert np.array_equal(fm.calibrate_scores(raw, None), raw)
    np.testing.assert_allclose(fm.calibrate_scores(raw, (1.0, 0.0)), raw, atol=1e-12)


def test_a_detector_applies_its_stored_calibration(tmp_path: Path) -> None:
    pytest.importorskip("onnx")
    src = next(i for i in fm.list_default() if i.kind == "detector" and i.channel == "event")
    assert src.path is not None
    path = tmp_path / "det.onnx"
    shutil.copy(src.path, path)
    fm.write_metadata(path, {"score_calibration": {"method": "platt", "a": 1.0, "b": 0.0}})
    img = np.full((720, 800), 127, np.uint8)
    img[300:400, 350:470] = 255
    raw = fm.Detector(path, threads=1, raw_scores=True).detect(img).scores
    fm.write_metadata(path, {"score_calibration": {"method": "platt", "a": 2.0, "b": 1.5}})
    det = fm.Detector(path, threads=1)
    assert det.score_calibration == (2.0, 1.5)
    np.testing.assert_allclose(det.detect(img).scores, fm.calibrate_scores(raw, (2.0, 1.5)))
    with pytest.raises(fm.ModelContractError, match="score_calibration"):
        fm.parse_score_calibration(json.dumps({"method": "isotonic"}), "x.onnx")
    with pytest.raises(fm.ModelContractError, match="positive"):
        fm.parse_score_calibration({"method": "platt", "a": -1, "b": 0}, "x.onnx")
