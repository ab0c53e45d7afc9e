"""The shipped default models: listed, consistent with their files, and they run on a
held-out synthetic frame (tests/golden/synth-proc-satty-close) and land near its labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import fresh.models as fm
from fresh.dataset import Sequence

FRAME = Path(__file__).resolve().parent / "golden" / "synth-proc-satty-close"
CHANNELS = ("event", "rgb")
#: The budget of all shipped models together (the issue: 30 MB at most).
MAX_TOTAL_BYTES = 30 * 1024 * 1024


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    return float(inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter))


@pytest.fixture(scope="module")
def frame() -> Sequence:
    return Sequence(FRAME)


def test_defaults_listed_and_within_budget() -> None:
    models = fm.list_default()
    have = {(m.target, m.channel, m.kind, m.mc_dropout) for m in models}
    for ch in CHANNELS:
        for want in (
            ("proc-satty", ch, "detector", False),
            ("proc-satty", ch, "landmarks", False),
            ("proc-satty", ch, "landmarks", True),
        ):
            assert want in have, f"no shipped model {want}"
    total = sum(m.path.stat().st_size for m in models if m.path is not None)
    assert total <= MAX_TOTAL_BYTES


def test_index_matches_file_metadata() -> None:
    for m in fm.list_default():
        assert m.path is not None and m.path.is_file()
        assert fm.read_info(m.path) == m, m.path.name
        if m.kind == "landmarks":  # each declares the decoding matched to its loss
            assert m.refine == ("local" if "loss=dist" in m.recipe else "quarter"), m.path.name


@pytest.mark.parametrize("channel", CHANNELS)
def test_detector_finds_the_object(frame: Sequence, channel: str) -> None:
    det = fm.load_default("proc-satty", channel, "detector", threads=1)
    assert isinstance(det, fm.Detector)
    img = frame.rgb(0) if channel == "rgb" else frame.event(0)
    d = det.detect(img)
    assert d.box is not None
    assert _iou(d.box, frame.labels.bbox[0].astype(float)) > 0.5


@pytest.mark.parametrize("channel", CHANNELS)
def test_landmarks_land_near_labels(frame: Sequence, channel: str) -> None:
    lm = fm.load_default("proc-satty", channel, "landmarks", threads=1)
    assert isinstance(lm, fm.LandmarkRegressor)
    img = frame.rgb(0) if channel == "rgb" else frame.event(0)
    box = frame.labels.bbox[0]
    out = lm.predict(img, box)
    err = np.linalg.norm(out.keypoints - frame.labels.keypoints[0], axis=1)
    side = max(box[2] - box[0], box[3] - box[1])
    # generous: a median within 10 % of the box side (≈ 47 px here); the measured
    # accuracy is in the metadata and docs/models.md
    assert np.median(err) < 0.1 * side, err
    again = lm.predict(img, box)
    assert again.keypoints.tobytes() == out.keypoints.tobytes()


@pytest.mark.parametrize("channel", CHANNELS)
def test_mc_variant_varies(frame: Sequence, channel: str) -> None:
    mc = fm.load_default("proc-satty", channel, "landmarks", mc=True, threads=1)
    assert isinstance(mc, fm.LandmarkRegressor) and mc.info.mc_dropout
    img = frame.rgb(0) if channel == "rgb" else frame.event(0)
    s = mc.predict_mc(img, frame.labels.bbox[0])
    assert s.samples.shape[0] == 32
    assert float(s.std.max()) > 0


def test_eval_script_leaves_out_psi_frames(tmp_path: Path) -> None:
    """scripts/eval_models.py measures the clean frames only: frames inside a period of
    ``periods.json`` are skipped (counted in ``psi_frames_skipped``) unless --include-psi."""
    import json
    import subprocess
    import sys

    from fresh import synth
    from fresh.dataset import Periods, write_periods

    spec = synth.plan_test("proc-satty", 1, "close", frames=10, seed=5)
    synth.make_sequence(tmp_path, spec, progress=False)
    write_periods(
        Periods(harsh_lighting=[(2, 4)], low_motion=[(7, 7)]),
        tmp_path / spec.name / "periods.json",
    )
    seq = Sequence(tmp_path / spec.name, split="test")
    psi = seq.periods.psi_mask(len(seq))
    assert psi.sum() == 4
    script = Path(__file__).resolve().parents[1] / "scripts" / "eval_models.py"
    got = {}
    for extra in ([], ["--include-psi"]):
        out = tmp_path / f"acc{len(extra)}.json"
        run = subprocess.run(
            [
                sys.executable,
                str(script),
                "--target",
                "proc-satty",
                "--seq",
                str(seq.path),
                "--json",
                str(out),
                *extra,
            ],
            capture_output=True,
            text=True,
        )
        assert run.returncode == 0, run.stderr
        got[len(extra)] = json.loads(out.read_text())
    clean, every = got[0], got[1]
    assert clean["psi_frames_skipped"] == int(psi.sum())
    assert every["psi_frames_skipped"] == 0
    for ch in CHANNELS:
        assert clean["channels"][ch]["detector"]["frames"] == int((~psi).sum())
        assert every["channels"][ch]["detector"]["frames"] == len(seq)
        assert clean["channels"][ch]["landmarks"]["close_frames"] == int((~psi).sum())
        lm = clean["channels"][ch]["landmarks"]
        assert 0.0 < lm["share_in_view"] < 1.0  # satty always hides some landmarks
        assert lm["median_px_in_view_detector_box"] is not None
        assert lm["median_px_hidden_detector_box"] is not None
        # decoded the way the shipped models declare, with the authors' decoding beside it
        assert lm["refine"] == "local" and clean["refine"] == "each model's own"
        assert lm["median_px_detector_box_quarter_decoding"] > 0
