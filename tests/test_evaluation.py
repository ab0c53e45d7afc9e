"""Evaluation against hand-computed success rates on a fixture run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fresh import dataset, geometry
from fresh.cli import main
from fresh.evaluation import (
    TABLE2_NOTE,
    MethodResult,
    SequenceResult,
    evaluate_run,
    load_run,
    write_report,
)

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
    # Frame 0: a weak event box 10 px off (IoU ≈ 0.8 with the label box); the pipeline
    # took the RGB fallback's box there.
    ev_boxes = bbox.astype(float).copy()
    ev_boxes[0] += 10.0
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
                    "event_bbox_raw": ev_boxes[i].tolist(),
                    "event_score_raw": 0.5 if i == 0 else 0.99,
                    "box_source": "fallback" if i == 0 else "accepted",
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
    # Detection: the pipeline's box is the label box; the RGB box is off by 200 px.
    assert result.detection["Alg. 1 + RGB fallback"] == (pytest.approx(1.0), pytest.approx(1.0))
    assert result.detection["RGB-only"][1] == 0.0
    assert result.fallback_share == pytest.approx(0.1)
    # Alg. 1 on the event boxes alone: frame 0 initialises with the offset box, frame 1's
    # strong box overlaps it by more than 0.6 and is accepted, the rest follow.
    bbox = dataset.read_labels(Path(load_run(run)[0]["sequence"]) / "test.json").bbox
    first = float(geometry.iou(bbox[0] + 10.0, bbox[0]))
    assert 0.6 < first < 0.9
    mean_iou, success = result.detection["Event-only w. Alg. 1"]
    assert mean_iou == pytest.approx((first + 9) / 10)
    assert success == 1.0
    # Kelvins: e_q (rad) + e_t per frame; the failed frame scores its zero pose (0 + 1).
    per_frame = np.radians(R_ERR) + np.array(T_ERR) / 600.0
    per_frame[6] = 0.0 + 1.0
    assert rgb.kelvins == pytest.approx(per_frame.mean(), rel=1e-9)


def test_runs_of_the_first_frames_and_labels_in_metres(tmp_path: Path) -> None:
    run = make_fixture(tmp_path)
    full = evaluate_run(*load_run(run))
    # A run of the first 8 frames (--max-frames 8) is scored on those.
    manifest, records = load_run(run)
    short = evaluate_run(dict(manifest, frames=8), [r for r in records if r["frame"] < 8])
    assert short.num_frames == 8
    rgb = short.methods["rgb-only"]
    np.testing.assert_array_equal(rgb.omega, full.methods["rgb-only"].omega[:8])
    # ω < 10 mm in frames 0–7: 0, 1, 3, 4, 7 → 5/8
    assert rgb.Omega == pytest.approx(5 / 8)
    # The same labels in metres, with a unit field or an explicit unit, score the same.
    seq = Path(manifest["sequence"])
    obj = json.loads((seq / "test.json").read_text())
    obj["landmarks_3d"] = (np.asarray(obj["landmarks_3d"]) / 1000).tolist()
    obj["wireframe_points"] = (np.asarray(obj["wireframe_points"]) / 1000).tolist()
    for a in obj["annotations"]:
        pose = np.asarray(a["pose"], dtype=float)
        pose[:3, 3] /= 1000
        a["pose"] = pose.tolist()
    metres = tmp_path / "labels-m.json"
    metres.write_text(json.dumps(obj))
    as_m = evaluate_run(dict(manifest, labels_override=str(metres), labels_unit="m"), records)
    np.testing.assert_allclose(as_m.methods["rgb-only"].omega, full.methods["rgb-only"].omega)
    assert as_m.methods["rgb-only"].Omega == full.methods["rgb-only"].Omega
    metres.write_text(json.dumps(dict(obj, unit="m")))
    as_field = evaluate_run(dict(manifest, labels_override=str(metres)), records)
    assert as_field.methods["rgb-only"].Theta == full.methods["rgb-only"].Theta
    np.testing.assert_allclose(as_field.methods["rgb-only"].omega, full.methods["rgb-only"].omega)
    with pytest.raises(dataset.DatasetError, match="unit"):
        dataset.read_labels(metres, unit="mm")


def test_report_and_cli_write_tables_and_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = make_fixture(tmp_path)
    paths = write_report([evaluate_run(*load_run(run))], tmp_path / "report")
    for name in ("table1", "table2"):
        for ext in ("md", "csv", "tex"):
            assert paths[f"{name}.{ext}"].stat().st_size > 0
    md = paths["table2.md"].read_text()
    # RANSAC-fusion's cells (0.70, 0.60: mean 0.65) beat RGB-only's (0.60, 0.60): bold,
    # and † as the best of the synthetic-only methods (both are)
    assert "| Ω | satty-9-close | 0.60 | 0.60 | **0.70** † | **0.60** † |" in md
    assert md.rstrip().endswith(TABLE2_NOTE)
    assert "| PnP failures | satty-9-close | 1 |  | 0 |  |" in md  # no marks there
    assert "0.60,0.60,0.70,0.60" in paths["table2.csv"].read_text()  # the CSV: plain values
    assert paths["figure:satty-9-close"].stat().st_size > 10_000
    assert main(["eval", str(run), "--out", str(tmp_path / "r2")]) == 0
    assert "PnP failures" in capsys.readouterr().out
    assert geometry.success_rate(np.array([1.0, 20.0]), 10.0) == 0.5


def _result(name: str, rates: dict[str, tuple[float, float | None]]) -> SequenceResult:
    """A scored sequence with the given (all frames, Ψ frames) rates per method, the
    same for Ω and Θ."""
    z = np.zeros(3)
    methods = {
        m: MethodResult(
            method=m,
            omega=z,
            theta_deg=z,
            failed=np.zeros(3, dtype=bool),
            Omega=a,
            Theta=a,
            Omega_psi=p,
            Theta_psi=p,
            kelvins=0.1,
            kelvins_spec2021=0.1,
            u_rgb=z,
            u_event=z,
            branches=["rgb"] * 3,
        )
        for m, (a, p) in rates.items()
    }
    no = np.zeros(3, dtype=bool)
    return SequenceResult(name=name, num_frames=3, methods=methods, harsh=no, low_motion=no)


SIX = ["ransac-fusion", "event-only", "ransac-fusion-prime", "rgb-only", "event-zeta", "rgb-uda"]


def test_table2_is_in_the_papers_order_and_marks_the_papers_way(tmp_path: Path) -> None:
    """Bold: the best mean of a method's two cells in the row; †/green: the best of the
    four synthetic-only methods. The adapted RGB-UDA is best overall on seq-a but not
    on seq-b; on seq-b RANSAC-fusion and RANSAC-fusion' tie for the green cell; Event-ζ
    has no Ψ cell on seq-c: its all-frames cell counts alone."""
    a = _result(
        "seq-a",
        {
            "rgb-uda": (0.90, 0.80),  # 0.85: best of the row
            "event-zeta": (0.50, 0.50),
            "rgb-only": (0.40, 0.30),
            "event-only": (0.60, 0.70),  # 0.65: best synthetic-only
            "ransac-fusion-prime": (0.60, 0.60),
            "ransac-fusion": (0.70, 0.50),
        },
    )
    b = _result(
        "seq-b",
        {
            "rgb-uda": (0.10, 0.10),
            "event-zeta": (0.20, 0.20),
            "rgb-only": (0.30, 0.30),
            "event-only": (0.40, 0.40),
            "ransac-fusion-prime": (0.50, 0.70),  # 0.60, tied: both best of the row
            "ransac-fusion": (0.60, 0.60),
        },
    )
    c = _result("seq-c", {"event-zeta": (0.93, None), "rgb-only": (0.90, 1.00)})
    paths = write_report([a, b, c], tmp_path, SIX)  # any order given: the paper's
    md = paths["table2.md"].read_text().splitlines()
    titles = ["RGB-UDA", "Event-ζ", "RGB-only", "Event-only", "RANSAC-fusion'", "RANSAC-fusion"]
    assert md[0] == "| metric | sequence | " + " | ".join(f"{t} | {t} Ψ" for t in titles) + " |"
    rows = {(r.split(" | ")[0][2:], r.split(" | ")[1]): r for r in md[2:] if r.startswith("| ")}
    for metric in ("Ω", "Θ"):
        assert rows[metric, "seq-a"] == (
            f"| {metric} | seq-a | **0.90** | **0.80** | 0.50 | 0.50 | 0.40 | 0.30 "
            "| 0.60 † | 0.70 † | 0.60 | 0.60 | 0.70 | 0.50 |"
        )
        assert rows[metric, "seq-b"] == (
            f"| {metric} | seq-b | 0.10 | 0.10 | 0.20 | 0.20 | 0.30 | 0.30 | 0.40 | 0.40 "
            "| **0.50** † | **0.70** † | **0.60** † | **0.60** † |"
        )
        # seq-c: Event-ζ's 0.93 alone against RGB-only's (0.90 + 1.00) / 2
        assert rows[metric, "seq-c"] == (
            f"| {metric} | seq-c | – | – | 0.93 | – | **0.90** † | **1.00** † "
            "| – | – | – | – | – | – |"
        )
        # averages: RANSAC-fusion' (0.55, 0.65) and RANSAC-fusion (0.65, 0.55) tie
        assert rows[metric, "average"] == (
            f"| {metric} | average | 0.50 | 0.45 | 0.54 | 0.35 | 0.53 | 0.53 | 0.50 | 0.55 "
            "| **0.55** † | **0.65** † | **0.65** † | **0.55** † |"
        )
    assert md[-1] == TABLE2_NOTE
    assert not any("**" in r or "†" in r for r in md if r.startswith(("| Kelvins", "| PnP")))
    tex = paths["table2.tex"].read_text()
    assert tex.startswith("% bold: best of the row; green cells") and "xcolor" in tex.split("\n")[0]
    seq_a = next(line for line in tex.splitlines() if line.startswith("Ω & seq-a"))
    cells = seq_a.removesuffix(r" \\").split(" & ")
    assert cells[2:4] == [r"\textbf{0.90}", r"\textbf{0.80}"]
    assert cells[8:10] == [r"\cellcolor{green!20}0.60", r"\cellcolor{green!20}0.70"]
    assert not any("textbf" in x or "cellcolor" in x for x in cells[4:8] + cells[10:])
    seq_b = next(line for line in tex.splitlines() if line.startswith("Θ & seq-b"))
    assert seq_b.count(r"\cellcolor{green!20}\textbf{") == 4
    # the CSV keeps the plain values
    csv_text = paths["table2.csv"].read_text()
    assert "**" not in csv_text and "†" not in csv_text and "cellcolor" not in csv_text
