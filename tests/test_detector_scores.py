"""Detector score calibration (Platt scaling or a logistic model on the score and the box's
event contrast, stored in a model's metadata) and Alg. 1's gate on the shipped event
detector's calibrated scores."""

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
    assert det.score_calibration == fm.ScoreCalibration("platt", ("logit_score",), (2.0,), 1.5)
    np.testing.assert_allclose(det.detect(img).scores, fm.calibrate_scores(raw, (2.0, 1.5)))
    with pytest.raises(fm.ModelContractError, match="score_calibration"):
        fm.parse_score_calibration(json.dumps({"method": "isotonic"}), "x.onnx")
    with pytest.raises(fm.ModelContractError, match="positive"):
        fm.parse_score_calibration({"method": "platt", "a": -1, "b": 0}, "x.onnx")


def test_event_contrast_matches_hand_counts() -> None:
    h, w = 100, 200
    img = np.full((h, w), 127, np.uint8)
    img[20:40, 50:90] = 255  # 800 events, all inside the box below
    rng = np.random.default_rng(3)
    far = rng.choice(h * w, 600, replace=False)
    far = far[(far % w >= 130) | (far // w >= 60)]  # outside the box grown to 2× (30..110, 10..50)
    img.reshape(-1)[far] = 0
    box = np.array([[50.0, 20.0, 90.0, 40.0]])
    a_grown = 80 * 40
    d_in = 1.0
    d_far = len(far) / (h * w - a_grown)
    eps = fm.EVENT_CONTRAST_EPS
    want = np.log((d_in + eps) / (d_far + eps))
    np.testing.assert_allclose(fm.event_contrast(img, box), [want], rtol=1e-12)
    # a box on the noise only, and one outside the image (empty: no events inside)
    noise_box = np.array([150.0, 70.0, 190.0, 90.0])
    n_in = int((img[70:90, 150:190] != 127).sum())
    got = fm.event_contrast(img, np.stack([noise_box, [300.0, 0.0, 350.0, 10.0]]))
    assert got[0] < 1.0 and n_in > 0
    assert got[1] == pytest.approx(np.log(eps / ((800 + len(far)) / (h * w) + eps)))
    with pytest.raises(FreshValueError, match="H×W"):
        fm.event_contrast(np.zeros((4, 4, 4), np.uint8), box)


def test_logistic_fit_recovers_a_known_relation_and_refuses_bad_ones() -> None:
    rng = np.random.default_rng(1)
    z = rng.normal(0.0, 2.0, 30000)
    c = rng.normal(1.0, 1.0, z.size)
    raw = 1.0 / (1.0 + np.exp(-z))
    p = 1.0 / (1.0 + np.exp(-(0.7 * z + 2.0 * c - 1.5)))
    correct = rng.random(z.size) < p
    cal = fm.fit_logistic_calibration(raw, correct, event_contrast=c, l2=0.0)
    assert cal.method == "logistic" and cal.features == ("logit_score", "event_contrast")
    assert cal.weights == pytest.approx((0.7, 2.0), rel=0.06)
    assert cal.bias == pytest.approx(-1.5, abs=0.1)
    got = fm.calibrate_scores(raw, cal, event_contrast=c)
    np.testing.assert_allclose(got, p, atol=0.05)
    # stored and read back
    assert fm.parse_score_calibration(json.dumps(cal.to_metadata())) == cal
    with pytest.raises(FreshValueError, match="event_contrast"):
        fm.calibrate_scores(raw, cal)
    with pytest.raises(FreshValueError, match="rank"):  # contrast lowers P(correct)
        fm.fit_logistic_calibration(raw, correct, event_contrast=-c, l2=0.0)
    for bad, what in [
        (
            {"method": "logistic", "features": ["logit_score"], "weights": [1, 2], "bias": 0},
            "2 weights",
        ),
        ({"method": "logistic", "features": ["area"], "weights": [1], "bias": 0}, "unknown"),
        (
            {"method": "logistic", "features": ["logit_score"], "weights": [-1], "bias": 0},
            "positive",
        ),
        ({"method": "logistic", "features": "logit_score", "weights": [1], "bias": 0}, "lists"),
    ]:
        with pytest.raises(fm.ModelContractError, match=what):
            fm.parse_score_calibration(bad, "x.onnx")


def test_an_rgb_detector_refuses_an_event_contrast_calibration(tmp_path: Path) -> None:
    pytest.importorskip("onnx")
    src = next(i for i in fm.list_default() if i.kind == "detector" and i.channel == "rgb")
    assert src.path is not None
    path = tmp_path / "det.onnx"
    shutil.copy(src.path, path)
    cal = fm.ScoreCalibration("logistic", ("logit_score", "event_contrast"), (1.0, 1.0), 0.0)
    fm.write_metadata(path, {"score_calibration": cal.to_metadata()})
    with pytest.raises(fm.ModelContractError, match="rgb detector"):
        fm.Detector(path, threads=1)


def _blank(img: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The event frame with the label box, grown by 60 %, set to the background."""
    out = img.copy()
    c, half = (box[:2] + box[2:]) / 2, (box[2:] - box[:2]) * 0.8
    x1, y1 = np.maximum(0, np.floor(c - half)).astype(int)
    x2, y2 = np.ceil(c + half).astype(int)
    out[y1:y2, x1:x2] = 127
    return out


@pytest.mark.parametrize("trajectory", [1, 4])
def test_gate_accepts_the_shipped_event_detector_on_a_moving_target(trajectory: int) -> None:
    """Alg. 1 with the paper's thresholds (0.98, 0.6), unchanged, on the shipped event
    detector's calibrated scores: on a held-out moving-target sequence (seed 5, neither
    the calibration's 3001 nor the held-out set's 4000/4001) it accepts the detector's
    box on at least 90 % of the clean frames, each accepted box is right (IoU > 0.5 with
    the labels), and a frame with the target blanked out, or without any event, scores
    below 0.98."""
    from fresh import synth
    from fresh.geometry import BoxGate
    from fresh.geometry import iou as box_iou

    det = fm.load_default("proc-satty", "event", "detector", threads=1)
    assert isinstance(det, fm.Detector) and det.score_calibration is not None
    res = synth.run_sequence(
        synth.plan_test("proc-satty", trajectory, "far", frames=60, seed=5), progress=False
    )
    assert res.event_frames is not None and res.labels is not None
    n = len(res.event_frames)
    gt = res.labels.bbox.astype(np.float64)
    centres = (gt[:, :2] + gt[:, 2:]) / 2
    assert np.ptp(centres[:, 0]) > 40  # the target moves across the image
    clean = ~res.periods.psi_mask(n)
    assert clean.sum() >= 20
    gate = BoxGate(0.98, 0.6)
    accepted = np.zeros(n, bool)
    for i in range(n):
        d = det.detect(res.event_frames[i])
        assert d.box is not None
        g = gate.update(d.box, d.score)
        accepted[i] = g.source == "accepted"
        if accepted[i]:
            assert box_iou(d.box, gt[i]) > 0.5, i
    share = accepted[clean].mean()
    assert share >= 0.9, f"the gate accepted the event box on {share:.0%} of the clean frames"
    for i in np.flatnonzero(clean)[::6]:
        assert det.detect(_blank(res.event_frames[i], gt[i])).score < 0.98, i
    assert det.detect(np.full_like(res.event_frames[0], 127)).score < 0.98


def test_calibrate_script_writes_the_calibration_and_the_index(tmp_path: Path) -> None:
    """scripts/calibrate_detectors.py --write on a tiny sequence: the model then carries
    the calibration it printed, and its index.json entry mirrors the file's metadata
    (the other entries unchanged)."""
    pytest.importorskip("onnx")
    import subprocess
    import sys

    from fresh import synth

    spec = synth.plan_test("proc-satty", 1, "far", frames=8, seed=9)
    synth.make_sequence(tmp_path / "data", spec, progress=False)
    models = tmp_path / "models"
    models.mkdir()
    src = fm.DEFAULT_MODELS_DIR
    index = json.loads((src / "index.json").read_text())
    keep = [e for e in index["models"] if "detector" in e["file"]]
    for e in keep:
        shutil.copy(src / e["file"], models / e["file"])
    (models / "index.json").write_text(json.dumps({"models": keep}, indent=2) + "\n")
    script = Path(__file__).resolve().parents[1] / "scripts" / "calibrate_detectors.py"
    seq = tmp_path / "data" / spec.name
    cmd = [sys.executable, str(script), "--models", str(models), "--channel", "event"]
    run = subprocess.run(
        [*cmd, "--seq", str(seq), "--write"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.splitlines()[0])
    assert report["n"] == 16 and report["samples"] == "calibration"
    det_file = next(e["file"] for e in keep if "event" in e["file"])
    info = fm.read_info(models / det_file)
    cal = fm.parse_score_calibration(info.extra["score_calibration"])
    assert cal is not None and cal.method == "logistic"
    assert cal.weights == pytest.approx(report["logistic"]["weights"], abs=1e-6)
    assert cal.bias == pytest.approx(report["logistic"]["bias"], abs=1e-6)
    listed = {m.path.name: m for m in fm.list_models(models) if m.path is not None}
    assert listed[det_file] == info
    rgb_file = next(e["file"] for e in keep if "rgb" in e["file"])
    assert "score_calibration" not in fm.read_info(models / rgb_file).extra
