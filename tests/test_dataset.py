"""Tests of fresh.dataset and ``fresh dataset``: the real label file, synthetic sequences."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import SHARED_DATA, needs_shared
from fresh import dataset as ds
from fresh.cli import main
from fresh.exceptions import DatasetError

REAL_LABELS = SHARED_DATA / "fresh-labels" / "satty-4-far" / "test.json"
GOLDEN = Path(__file__).resolve().parent / "golden" / "labels_tiny.json"

needs_real = needs_shared(REAL_LABELS)

SIZE = (80, 72)  # small synthetic frames (width, height)


# --------------------------------------------------------------------------- helpers


def make_sequence(
    root: Path, labels: ds.Labels | None = None, size: tuple[int, int] = SIZE
) -> Path:
    """A sequence folder with the golden labels and blank frames of ``size``."""
    seq = root / "tiny-1-far"
    (seq / "frames").mkdir(parents=True)
    labels = labels if labels is not None else ds.read_labels(GOLDEN)
    ds.write_labels(labels, seq / "test.json")
    w, h = size
    for i in range(labels.num_frames):
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[..., 0] = 10 * i  # blue channel in cv2's BGR order
        rgb[..., 2] = 200  # red
        assert cv2.imwrite(str(seq / "frames" / labels.filenames_rgb[i]), rgb)
        ev = np.full((h, w), 127, np.uint8)
        ev[i, i] = 255
        assert cv2.imwrite(str(seq / "frames" / labels.filenames_event[i]), ev)
    return seq


def kinds(report: ds.CheckReport) -> set[tuple[int | None, str]]:
    return {(p.frame, p.kind) for p in report.problems}


# --------------------------------------------------------------------------- real file


@needs_real
def test_real_labels_load() -> None:
    lab = ds.read_labels(REAL_LABELS)
    assert lab.num_frames == 273
    assert lab.num_landmarks == 18
    assert lab.landmarks_3d.shape == (18, 3) and lab.landmarks_3d.dtype == np.float64
    assert lab.wireframe_points.shape == (508, 3)
    assert len(lab.wireframe_faces) == 262
    assert lab.K[0, 0] == pytest.approx(1289.07, abs=0.01)
    assert lab.K[1, 1] == pytest.approx(1289.07, abs=0.01)
    assert (lab.K[0, 2], lab.K[1, 2]) == (400.0, 360.0)
    assert lab.camera_from_model.shape == (273, 4, 4)
    assert lab.rotation.shape == (273, 3, 3) and lab.translation.shape == (273, 3)
    assert lab.keypoints.shape == (273, 18, 2)
    assert lab.bbox.shape == (273, 4) and lab.bbox.dtype == np.int64
    assert lab.filenames_rgb[0] == "00000_rgb.png" and lab.filenames_event[-1] == "00272_event.png"
    assert lab.translation[:, 2] == pytest.approx(672.86, abs=0.01)  # `far`, millimetres


@needs_real
def test_real_labels_check_passes() -> None:
    report = ds.check(REAL_LABELS, labels_only=True)
    assert report.ok, report.summary()
    assert report.max_keypoint_deviation_px < 1e-9
    assert "max keypoint deviation" in report.summary()
    # A label file implies labels-only.
    assert ds.check(REAL_LABELS).ok


@needs_real
def test_real_labels_cli_exit_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "check", str(REAL_LABELS), "--labels-only"]) == 0
    out = capsys.readouterr().out
    assert "OK" in out and "frames: 273" in out


@needs_real
def test_real_labels_write_is_byte_identical(tmp_path: Path) -> None:
    lab = ds.read_labels(REAL_LABELS)
    out = tmp_path / "test.json"
    ds.write_labels(lab, out, newline="\r\n")  # the authors' files use CRLF
    assert out.read_bytes() == REAL_LABELS.read_bytes()
    ds.write_labels(lab, out)
    assert out.read_bytes() == REAL_LABELS.read_bytes().replace(b"\r\n", b"\n")


@needs_real
def test_real_projection_and_bbox_rule() -> None:
    lab = ds.read_labels(REAL_LABELS)
    proj = ds.project(lab.landmarks_3d, lab.camera_from_model, lab.K)
    assert np.abs(proj - lab.keypoints).max() < 1e-9
    assert np.allclose(ds.project(lab.landmarks_3d, lab.camera_from_model[5], lab.K), proj[5])
    # floor reproduces every box exactly; nearest rounding does not.
    floor = ds.bbox_from_keypoints(lab.keypoints)
    assert np.array_equal(floor, lab.bbox)
    rounded = ds.bbox_from_keypoints(lab.keypoints, rounding="round")
    assert (rounded == lab.bbox).all(axis=1).mean() < 0.1
    assert np.array_equal(ds.bbox_from_keypoints(lab.keypoints[3]), lab.bbox[3])


@needs_real
def test_real_quaternions() -> None:
    lab = ds.read_labels(REAL_LABELS)
    q = lab.quaternions()
    assert q.shape == (273, 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert (q[:, 0] >= 0).all()
    w, x, y, z = q.T
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(-1, 3, 3)  # fmt: skip
    assert np.abs(R - lab.rotation).max() < 1e-6


def test_quaternion_conventions() -> None:
    assert np.allclose(ds.rotation_to_quaternion(np.eye(3)), [1, 0, 0, 0])
    # 180° about x: w = 0, scalar-first.
    assert np.allclose(np.abs(ds.rotation_to_quaternion(np.diag([1.0, -1.0, -1.0]))), [0, 1, 0, 0])
    # 90° about z, and a rotation whose quaternion would come out with w < 0.
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    s = np.sqrt(0.5)
    assert np.allclose(ds.rotation_to_quaternion(Rz), [s, 0, 0, s])
    assert np.allclose(ds.rotation_to_quaternion(Rz.T), [s, 0, 0, -s])


# --------------------------------------------------------------------------- label format


def test_golden_write_is_byte_identical(tmp_path: Path) -> None:
    lab = ds.read_labels(GOLDEN)
    out = tmp_path / "labels.json"
    ds.write_labels(lab, out)
    assert out.read_bytes() == GOLDEN.read_bytes()


def test_label_round_trip(tmp_path: Path) -> None:
    lab = ds.read_labels(GOLDEN)
    lab.keypoints[1, 2] += [0.1234567891234, -1e-7]
    lab.camera_from_model[0, :3, 3] = [1 / 3, -2 / 7, 512.000001]
    out = tmp_path / "labels.json"
    ds.write_labels(lab, out)
    back = ds.read_labels(out)
    assert back == lab
    assert back != ds.read_labels(GOLDEN)
    assert back.source == out


def test_flat_pose_accepted(tmp_path: Path) -> None:
    obj = json.loads(GOLDEN.read_text())
    obj["annotations"][1]["pose"] = [v for row in obj["annotations"][1]["pose"] for v in row]
    p = tmp_path / "flat.json"
    p.write_text(json.dumps(obj))
    assert ds.read_labels(p) == ds.read_labels(GOLDEN)


@pytest.mark.parametrize(
    ("mutate", "where", "key"),
    [
        (lambda o: o["annotations"][1].pop("keypoints"), "annotation 1", "keypoints"),
        (lambda o: o["annotations"][0].__setitem__("pose", [1.0] * 12), "annotation 0", "pose"),
        (lambda o: o["annotations"][1]["keypoints"].pop(), "annotation 1", "keypoints"),
        (lambda o: o["annotations"][1].__setitem__("bbox", [1, 2, 3]), "annotation 1", "bbox"),
        (
            lambda o: o["annotations"][0].__setitem__("filename_rgb", 7),
            "annotation 0",
            "filename_rgb",
        ),
        (lambda o: o.pop("intrinsics"), "key", "intrinsics"),
        (lambda o: o["wireframe_faces"].append([0, 99]), "key", "wireframe_faces"),
    ],
)
def test_read_labels_errors_name_file_index_key(
    tmp_path: Path, mutate: object, where: str, key: str
) -> None:
    obj = json.loads(GOLDEN.read_text())
    mutate(obj)  # type: ignore[operator]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(obj))
    with pytest.raises(DatasetError) as exc:
        ds.read_labels(p)
    msg = str(exc.value)
    assert str(p) in msg and where in msg and repr(key) in msg


def test_read_labels_not_json(tmp_path: Path) -> None:
    p = tmp_path / "broken.json"
    p.write_text('{"landmarks_3d": [')
    with pytest.raises(DatasetError, match=r"broken\.json: not JSON"):
        ds.read_labels(p)
    with pytest.raises(DatasetError, match="cannot read"):
        ds.read_labels(tmp_path / "absent.json")


def test_bbox_from_keypoints_rule() -> None:
    kp = np.array([[10.0, 20.0], [30.0, 60.0], [20.0, 40.0]])
    # w = 20, h = 40: grow 2 px in x and 4 px in y on each side.
    assert ds.bbox_from_keypoints(kp).tolist() == [8, 16, 32, 64]
    kp2 = np.array([[-1.05, 0.0], [10.0, 10.0]])
    assert ds.bbox_from_keypoints(kp2, rounding="floor").tolist()[0] == -3
    assert ds.bbox_from_keypoints(kp2, rounding="trunc").tolist()[0] == -2
    assert ds.bbox_from_keypoints(np.stack([kp, kp + 1])).shape == (2, 4)


# --------------------------------------------------------------------------- checker


def test_synthetic_sequence_valid(tmp_path: Path) -> None:
    seq = make_sequence(tmp_path)
    report = ds.check(seq, image_size=SIZE)
    assert report.ok, report.summary()
    assert report.images_checked
    # The declared size is checked: the default 800×720 does not match.
    report = ds.check(seq)
    assert kinds(report) == {(0, "image_size"), (1, "image_size")}
    assert "80×72, expected 800×720" in report.problems[0].message


def test_corrupted_sequence_reports_frames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lab = ds.read_labels(GOLDEN)
    lab.keypoints[1, 2, 0] += 3.5  # wrong keypoint in frame 1 (box still within 1 px)
    lab.camera_from_model[0, :3, :3] *= 1.1  # frame 0: a scaled "rotation"
    lab.keypoints[0] = ds.project(lab.landmarks_3d, lab.camera_from_model[0], lab.K)
    lab.bbox[0] = ds.bbox_from_keypoints(lab.keypoints[0])
    seq = make_sequence(tmp_path, lab)
    (seq / "frames" / "00001_event.png").unlink()

    report = ds.check(seq, image_size=SIZE)
    assert not report.ok
    assert kinds(report) == {
        (0, "not_rotation"),
        (1, "keypoints"),
        (1, "bbox"),
        (1, "missing_image"),
    }
    by_kind = {p.kind: p for p in report.problems}
    assert "det R = 1.331" in by_kind["not_rotation"].message
    assert "keypoint 2 is" in by_kind["keypoints"].message
    assert by_kind["keypoints"].values["max_deviation_px"] == pytest.approx(3.5)
    assert "00001_event.png does not exist" in by_kind["missing_image"].message
    assert report.max_keypoint_deviation_px == pytest.approx(3.5)

    # The same through the command line: exit 1, problems with their frames.
    assert main(["dataset", "check", str(seq), "--size", "80x72"]) == 1
    out = capsys.readouterr().out
    assert "frame 0: not_rotation" in out
    assert "frame 1: keypoints" in out
    assert "frame 1: missing_image" in out
    assert "INVALID (4 problem(s))" in out

    # Labels only: no image check; a larger keypoint tolerance hides the keypoint.
    assert main(["dataset", "check", str(seq), "--labels-only", "--kp-tol", "4"]) == 1
    out = capsys.readouterr().out
    assert "missing_image" not in out and "frame 1: keypoints" not in out
    assert "frame 0: not_rotation" in out


def test_bbox_and_filename_and_period_problems(tmp_path: Path) -> None:
    lab = ds.read_labels(GOLDEN)
    lab.bbox[0, 2] += 5
    lab.filenames_event[1] = "1_event.png"
    seq = make_sequence(tmp_path, lab)
    ds.write_periods(ds.Periods(harsh_lighting=[(0, 0)], low_motion=[(1, 5)]), seq / "periods.json")
    report = ds.check(seq, labels_only=True)
    assert kinds(report) == {(0, "bbox"), (1, "filename"), (None, "period")}
    period = next(p for p in report.problems if p.kind == "period")
    assert "low_motion period [1, 5]" in period.message


def test_check_reports_unreadable_labels(tmp_path: Path) -> None:
    obj = json.loads(GOLDEN.read_text())
    del obj["annotations"][1]["bbox"]
    p = tmp_path / "test.json"
    p.write_text(json.dumps(obj))
    report = ds.check(p)
    assert [(q.frame, q.kind) for q in report.problems] == [(1, "labels")]
    assert main(["dataset", "check", str(p)]) == 1


def test_check_missing_frames_folder(tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    seq.mkdir()
    ds.write_labels(ds.read_labels(GOLDEN), seq / "test.json")
    report = ds.check(seq)
    assert kinds(report) == {(None, "missing_image")}
    assert ds.check(seq, labels_only=True).ok


def test_cli_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    seq = make_sequence(tmp_path)
    ds.write_periods(ds.Periods(harsh_lighting=[(1, 1)]), seq / "periods.json")
    assert main(["dataset", "info", str(seq)]) == 0
    out = capsys.readouterr().out
    assert "frames: 2" in out and "landmarks: 3" in out
    assert "distance |t|: 500.0 to 500.0 mm" in out
    assert "harsh lighting: [1, 1]" in out and "Ψ frames: 1 of 2" in out


# --------------------------------------------------------------------------- periods


def test_periods_masks_and_round_trip(tmp_path: Path) -> None:
    per = ds.Periods(harsh_lighting=[(2, 4), (8, 8)], low_motion=[(3, 6)])
    m = per.mask("harsh_lighting", 10)
    assert m.dtype == np.bool_ and np.flatnonzero(m).tolist() == [2, 3, 4, 8]
    assert np.flatnonzero(per.mask("low_motion", 10)).tolist() == [3, 4, 5, 6]
    assert np.flatnonzero(per.psi_mask(10)).tolist() == [2, 3, 4, 5, 6, 8]
    assert np.flatnonzero(per.psi_mask(5)).tolist() == [2, 3, 4]  # clipped
    p = tmp_path / "periods.json"
    ds.write_periods(per, p)
    assert (
        p.read_text() == '{\n  "harsh_lighting": [[2, 4], [8, 8]],\n  "low_motion": [[3, 6]]\n}\n'
    )
    assert ds.read_periods(p) == per
    assert ds.Periods().psi_mask(3).tolist() == [False, False, False]


def test_read_periods_partial_and_invalid(tmp_path: Path) -> None:
    p = tmp_path / "periods.json"
    p.write_text('{"low_motion": [[0, 1]]}')
    assert ds.read_periods(p) == ds.Periods(low_motion=[(0, 1)])
    for bad, match in [
        ('{"harsh": []}', "unknown key"),
        ('{"low_motion": [[3, 1]]}', "first ≤ last"),
        ('{"low_motion": [[0, 1.5]]}', "integers"),
        ('{"low_motion": [0, 1]}', "range 0"),
    ]:
        p.write_text(bad)
        with pytest.raises(DatasetError, match=match):
            ds.read_periods(p)


# --------------------------------------------------------------------------- sequences


def test_sequence_lazy_access(tmp_path: Path) -> None:
    seq_dir = make_sequence(tmp_path)
    seq = ds.Sequence(seq_dir)
    assert len(seq) == 2 and list(seq) == [0, 1]
    assert seq.name == "tiny-1-far"
    assert seq.periods.is_empty() and seq.clean_frames().tolist() == [0, 1]
    ds.write_periods(ds.Periods(low_motion=[(1, 3)]), seq_dir / "periods.json")
    assert ds.Sequence(seq_dir).clean_frames().tolist() == [0]  # ranges past the end clip
    paths = seq.frame_paths(1)
    assert paths.rgb == seq_dir / "frames" / "00001_rgb.png"
    assert paths.event == seq_dir / "frames" / "00001_event.png"
    rgb = seq.rgb(1)
    assert rgb.shape == (72, 80, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0].tolist() == [200, 0, 10]  # R, G, B
    ev = seq.event(1)
    assert ev.shape == (72, 80) and ev.dtype == np.uint8
    assert ev[1, 1] == 255 and ev[0, 0] == 127
    with pytest.raises(IndexError):
        seq.frame_paths(2)
    (seq_dir / "frames" / "00000_rgb.png").unlink()
    with pytest.raises(DatasetError, match=r"00000_rgb\.png"):
        seq.rgb(0)
    with pytest.raises(DatasetError, match="not a sequence folder"):
        ds.Sequence(tmp_path / "nope")


def test_events_path_and_lazy_reader(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seq = ds.Sequence(make_sequence(tmp_path))
    assert seq.events_path is None
    with pytest.raises(DatasetError, match="no events"):
        seq.events()
    ev = seq.path / "events" / "events.txt"
    ev.parent.mkdir()
    ev.write_text("0,1,2,1\n")
    assert seq.events_path == ev
    fake = types.ModuleType("fresh.events")
    fake.read = lambda path: ("read", Path(path))  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fresh.events", fake)
    import fresh

    monkeypatch.setattr(fresh, "events", fake, raising=False)
    assert seq.events() == ("read", ev)


def test_label_override(tmp_path: Path) -> None:
    seq_dir = make_sequence(tmp_path)
    corrected = ds.read_labels(GOLDEN)
    corrected.camera_from_model[:, 2, 3] = 600.0
    corrected.keypoints[:] = ds.project(
        corrected.landmarks_3d, corrected.camera_from_model, corrected.K
    )
    corrected.bbox[:] = ds.bbox_from_keypoints(corrected.keypoints)
    over_dir = tmp_path / "overrides"
    (over_dir / "tiny-1-far").mkdir(parents=True)
    (over_dir / "other-2-close").mkdir()
    override = over_dir / "tiny-1-far" / "test.json"
    ds.write_labels(corrected, override)

    assert ds.Sequence(seq_dir).labels.translation[0, 2] == 500.0
    seq = ds.Sequence(seq_dir, labels_override=override)
    assert seq.labels_path == override
    assert seq.labels == corrected
    assert ds.Sequence(seq_dir, labels_override=corrected).labels is corrected

    assert ds.load_overrides(over_dir) == {"tiny-1-far": override}
    assert ds.open_sequence(seq_dir, overrides=over_dir).labels == corrected
    assert ds.open_sequence(seq_dir, overrides={}).labels.translation[0, 2] == 500.0

    assert ds.check(seq_dir, image_size=SIZE, labels_override=override).ok
    assert (
        main(["dataset", "check", str(seq_dir), "--size", "80x72", "--override", str(override)])
        == 0
    )


def test_timestamps(tmp_path: Path) -> None:
    seq = ds.Sequence(make_sequence(tmp_path))
    with pytest.raises(DatasetError, match="no timestamps"):
        seq.timestamps_us()
    ts = seq.path / "timestamps.txt"
    ts.write_text("name, ts\n00000, 12.5\n00001, 12.5333333\n")
    assert seq.timestamps_us().tolist() == [12_500_000, 12_533_333]
    ts.write_text("00001_rgb.png, 1033333\n00000_rgb.png, 1000000\n")  # µs, reordered
    assert seq.timestamps_us().tolist() == [1_000_000, 1_033_333]
    ts.write_text("a, 0.0\nb, 33.3\n")  # ms by the step; names without numbers: file order
    assert seq.timestamps_us().tolist() == [0, 33_300]
    assert seq.timestamps_us(unit="s").tolist() == [0, 33_300_000]
    ts.write_text("# comment\n\n00000 5\n")
    with pytest.raises(DatasetError, match="1 timestamps for 2 frames"):
        seq.timestamps_us()
    names, t = ds.read_timestamps(ts)
    assert names == ["00000"] and t.tolist() == [5]
    ts.write_text("00000, 1.0\n00001, x\n")
    with pytest.raises(DatasetError, match="line 2"):
        ds.read_timestamps(ts)


def test_landmark_behind_camera(tmp_path: Path) -> None:
    lab = ds.read_labels(GOLDEN)
    lab.camera_from_model[1, 2, 3] = 0.0  # landmarks in the camera plane: z = 0
    p = tmp_path / "test.json"
    ds.write_labels(lab, p)
    report = ds.check(p)
    assert (1, "behind_camera") in kinds(report)
    assert (1, "keypoints") in kinds(report)
