"""Evaluation against hand-computed success rates on a fixture run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fresh import dataset, geometry
from fresh.cli import main
from fresh.evaluation import evaluate_run, load_run, write_report

N = 10
# Frame i: translation error (mm) and rotation error (deg) chosen by hand.
T_ERR = [0, 5, 20, 9, 0, 11, 0, 0, 3, 50]
R_ERR = [0, 2, 3, 12, 0, 0, 9, 30, 1, 0]
K = np.array([[1000.0, 0, 400], [0, 1000.0, 360], [0, 0, 1]])


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def make_fixture(tmp_path: Path) -> Path:
    seq = tmp_path / "satty-9-close"
    seq.mkdir()
    rng = np.random.default_rng(3)
    l3 = rng.uniform(-50, 50, (6, 3))
    poses = np.tile(np.eye(4), (N, 1, 1))
    poses[:, :3, 3] = [0.0, 0.0, 600.0]
    kp = np.stack([dataset.project(l3, p, K) for p in poses])
    bbox = np.stack([dataset.bbox_from_keypoints(k) for k in kp])
    labels = dataset.Labels(
        landmarks_3d=l3,
        wireframe_points=l3,
        wireframe_faces=[np.array([0, 1, 2])],
        K=K,
        filenames_rgb=[f"{i:05d}_rgb.png" for i in range(N)],
        filenames_event=[f"{i:05d}_event.png" for i in range(N)],
        camera_from_model=poses,
        keypoints=kp,
        bbox=bbox,
    )
    dataset.write_labels(labels, seq / "test.json")
    dataset.write_periods(
        dataset.Periods(harsh_lighting=[(2, 4)], low_motion=[(8, 9)]), seq / "periods.json"
    )
    run = tmp_path / "run"
    run.mkdir()
    t_err, r_err = T_ERR, R_ERR
    fail = {6}  # RANSAC failed on frame 6 → zero pose, a failure in both metrics
    lines = []
    for method in ("rgb-only", "ransac-fusion"):
        for i in range(N):
            ok = i not in fail or method == "ransac-fusion"
            R = rot_z(r_err[i])
            t = poses[i, :3, 3] + [t_err[i], 0, 0]
            lines.append(
                {
                    "frame": i,
                    "method": method,
                    "success": ok,
                    "status": "success" if ok else "too_few_inliers",
                    "rotation": R.reshape(-1).tolist() if ok else None,
                    "translation": t.tolist() if ok else None,
                    "bbox": bbox[i].tolist(),
                    "rgb_bbox": (bbox[i] + 200).tolist(),
                    "event_bbox_raw": bbox[i].tolist(),
                    "branch": "rgb",
                    "u_rgb": 1.0,
                    "u_event": 2.0,
                }
            )
    (run / "predictions.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (run / "manifest.json").write_text(json.dumps({"sequence": str(seq)}))
    return run


def test_success_rates_match_hand_computation(tmp_path: Path) -> None:
    run = make_fixture(tmp_path)
    result = evaluate_run(*load_run(run))
    rgb = result.methods["rgb-only"]
    # ω < 10 mm: frames 0, 1, 3, 4, 7, 8 (6 is a failure) → 6/10; Ψ = {2, 3, 4, 8, 9}: 3, 4, 8 → 3/5
    assert rgb.Omega == pytest.approx(0.6)
    assert rgb.Omega_psi == pytest.approx(0.6)
    # θ < 10°: frames 0, 1, 2, 4, 5, 8, 9 → 7/10; Ψ: 2, 4, 8, 9 → 4/5
    assert rgb.Theta == pytest.approx(0.7)
    assert rgb.Theta_psi == pytest.approx(0.8)
    assert rgb.failures == 1 and rgb.failed[6]
    fused = result.methods["ransac-fusion"]
    assert (
        fused.failures == 0
        and fused.Omega == pytest.approx(0.7)
        and fused.Theta == pytest.approx(0.8)
    )
    # The zero pose of a failure is scored as OpenCV leaves it: ω = ‖t‖.
    assert rgb.omega[6] == pytest.approx(600.0)
    # Detection: the gated box is the label box; the RGB box is off by 200 px.
    assert result.detection["Event-only w. Alg. 1"] == (pytest.approx(1.0), pytest.approx(1.0))
    assert result.detection["RGB-only"][1] == 0.0
    # Kelvins: e_q (rad) + e_t per frame; the failed frame scores its zero pose (0 + 1).
    per_frame = np.radians(R_ERR) + np.array(T_ERR) / 600.0
    per_frame[6] = 0.0 + 1.0
    assert rgb.kelvins == pytest.approx(per_frame.mean(), rel=1e-9)


def test_report_and_cli_write_tables_and_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = make_fixture(tmp_path)
    paths = write_report([evaluate_run(*load_run(run))], tmp_path / "report")
    for name in ("table1", "table2"):
        for ext in ("md", "csv", "tex"):
            assert paths[f"{name}.{ext}"].stat().st_size > 0
    md = paths["table2.md"].read_text()
    assert "| Ω | satty-9-close | 0.60 | 0.60 | 0.70 |" in md
    assert paths["figure:satty-9-close"].stat().st_size > 10_000
    assert main(["eval", str(run), "--out", str(tmp_path / "r2")]) == 0
    assert "PnP failures" in capsys.readouterr().out
    assert geometry.success_rate(np.array([1.0, 20.0]), 10.0) == 0.5
