"""Overlays: the video (H.264 or VP9, read back with PyAV) and the MCAP for Foxglove (read
back with mcap's reader), on a small sequence made here: labels and frames written by
hand, records whose poses are the labels' moved by known amounts."""

from __future__ import annotations

import base64
import json
import math
import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import fresh.overlays as overlays
from fresh.dataset import Labels, bbox_from_keypoints, project, write_labels
from fresh.exceptions import FreshError, FreshValueError
from fresh.overlays import VideoWriter, video_encoder, write_overlays

av = pytest.importorskip("av")

W, H = 160, 120
FRAMES = 4
K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
# the estimate of frames 0 and 1: the label's pose turned by DELTA_DEG about AXIS and
# moved by OFFSET_MM; frame 2 fails with a box, frame 3 has no box at all
DELTA_DEG = 2.0
AXIS = np.array([1.0, 2.0, 2.0]) / 3.0
OFFSET_MM = np.array([3.0, -4.0, 12.0])  # 13 mm


def rodrigues(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * (k @ k)


def smooth_frames(rng: np.random.Generator, n: int, w: int, h: int) -> list[np.ndarray]:
    """Seeded BGR frames of low-frequency sinusoids that move (codecs keep them well)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    freq = rng.uniform(0.01, 0.05, size=(3, 2))
    phase = rng.uniform(0, 2 * np.pi, size=3)
    out = []
    for i in range(n):
        chans = [
            127 + 100 * np.sin(freq[c, 0] * xx + freq[c, 1] * yy + phase[c] + 0.3 * i)
            for c in range(3)
        ]
        out.append(np.clip(np.stack(chans, axis=-1), 0, 255).astype(np.uint8))
    return out


def decode(path: Path) -> tuple[Any, list[np.ndarray]]:
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        info = {
            "codec": s.codec_context.name,
            "pix_fmt": s.codec_context.pix_fmt,
            "size": (s.codec_context.width, s.codec_context.height),
            "rate": s.average_rate,
        }
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
    return info, frames


def top_level_boxes(path: Path) -> list[str]:
    """The MP4's top-level box types, in file order."""
    data = path.read_bytes()
    boxes, offset = [], 0
    while offset + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[offset : offset + 8])
        boxes.append(kind.decode("ascii"))
        if size == 1:
            size = struct.unpack(">Q", data[offset + 8 : offset + 16])[0]
        offset += size if size else len(data)
    return boxes


# --------------------------------------------------------------------------- video


def test_the_video_is_h264_or_vp9_yuv420p_and_decodes_to_the_frames(tmp_path: Path) -> None:
    """An odd frame size is padded to even (yuv420p) by repeating the edge."""
    rng = np.random.default_rng(7)
    frames = smooth_frames(rng, 6, 101, 75)
    enc = video_encoder()
    with VideoWriter(tmp_path / "v", 25.0) as vw:
        for f in frames:
            vw.write(f)
    assert vw.path == tmp_path / f"v{enc.suffix}" and vw.frames == 6
    info, decoded = decode(vw.path)
    assert info["codec"] == {"H.264": "h264", "VP9": "vp9"}[enc.video_format]
    assert info["pix_fmt"] == "yuv420p" and info["size"] == (102, 76)
    assert info["rate"] == 25
    assert len(decoded) == len(frames)
    for src, dec in zip(frames, decoded, strict=True):
        # BGR → yuv420p → BGR alone costs about 2.4 of 255 here (8-bit limited range,
        # chroma at half resolution); the codec adds little to it
        padded = np.pad(src, ((0, 1), (0, 1), (0, 0)), mode="edge")
        yuv = av.VideoFrame.from_ndarray(padded, format="bgr24").reformat(format="yuv420p")
        floor = np.abs(yuv.to_ndarray(format="bgr24")[:75, :101].astype(int) - src).mean()
        err = np.abs(dec[:75, :101].astype(int) - src).mean()
        assert err < 3.5 and err - floor < 1.0
        # the padding repeats the last column and row
        assert np.abs(dec[:75, 101].astype(int) - src[:, 100]).mean() < 4.0
    if enc.container == "mp4":  # +faststart: the index before the media data
        boxes = top_level_boxes(vw.path)
        assert boxes.index("moov") < boxes.index("mdat")


def test_vp9_in_webm_when_pyav_has_no_h264_encoder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not overlays._encoder_opens("libvpx-vp9"):
        pytest.skip("this PyAV has no libvpx-vp9")
    monkeypatch.setattr(overlays, "_encoder_opens", lambda codec: codec == "libvpx-vp9")
    frames = smooth_frames(np.random.default_rng(3), 4, 64, 48)
    with VideoWriter(tmp_path / "v", 30.0) as vw:
        for f in frames:
            vw.write(f)
    assert vw.path.name == "v.webm"
    info, decoded = decode(vw.path)
    assert info["codec"] == "vp9" and info["pix_fmt"] == "yuv420p" and len(decoded) == 4
    assert np.abs(decoded[0].astype(int) - frames[0]).mean() < 3.0


def test_no_browser_encoder_is_an_error_before_anything_is_drawn(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, hand_sequence: Path
) -> None:
    monkeypatch.setattr(overlays, "_encoder_opens", lambda codec: False)
    with pytest.raises(FreshError, match=r"libx264.*libvpx-vp9.*--no-video"):
        video_encoder()
    with pytest.raises(FreshError, match="libx264"):
        write_overlays(hand_sequence, records(), tmp_path / "o")
    assert not list(tmp_path.glob("o/*"))


def test_bad_video_frames_and_rates_are_refused(tmp_path: Path) -> None:
    with pytest.raises(FreshValueError, match="fps"):
        VideoWriter(tmp_path / "v", 0.0)
    vw = VideoWriter(tmp_path / "v", 30.0)
    with pytest.raises(FreshValueError, match="uint8"):
        vw.write(np.zeros((8, 8), np.uint8))
    vw.write(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(FreshValueError, match="10×8"):
        vw.write(np.zeros((8, 10, 3), np.uint8))
    vw.abort()
    assert not vw.path.exists()


# --------------------------------------------------------------------------- MCAP


def true_pose(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rodrigues(np.array([0.2, 1.0, 0.1]), 0.4 + 0.15 * i)
    T[:3, 3] = [20.0 - 5 * i, -10.0 + 3 * i, 900.0 + 20 * i]
    return T


LANDMARKS = np.array(
    [[-60, -40, 0], [60, -40, 0], [60, 40, 0], [-60, 40, 0], [0, 0, 50]], dtype=np.float64
)
CUBE = np.array([[x, y, z] for x in (-50, 50) for y in (-50, 50) for z in (-30, 30)], np.float64)
TIMES_US = [1_000_000 + 40_000 * i + 7 * i * i for i in range(FRAMES)]


@pytest.fixture
def hand_sequence(tmp_path: Path) -> Path:
    """A FRESH-layout folder: seeded frames, labels, ``timestamps.txt``."""
    seq = tmp_path / "hand-seq"
    (seq / "frames").mkdir(parents=True)
    rng = np.random.default_rng(11)
    poses = np.stack([true_pose(i) for i in range(FRAMES)])
    kp = np.stack([project(LANDMARKS, poses[i], K) for i in range(FRAMES)])
    labels = Labels(
        landmarks_3d=LANDMARKS,
        wireframe_points=CUBE,
        wireframe_faces=[[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6]],
        K=K,
        filenames_rgb=[f"{i:05d}_rgb.png" for i in range(FRAMES)],
        filenames_event=[f"{i:05d}_event.png" for i in range(FRAMES)],
        camera_from_model=poses,
        keypoints=kp,
        bbox=np.stack([bbox_from_keypoints(k) for k in kp]),
    )
    write_labels(labels, seq / "test.json")
    for i, rgb in enumerate(smooth_frames(rng, FRAMES, W, H)):
        ev = np.full((H, W), 127, np.uint8)
        ev[rng.integers(0, H, 200), rng.integers(0, W, 200)] = 255
        cv2.imwrite(str(seq / "frames" / f"{i:05d}_rgb.png"), rgb)
        cv2.imwrite(str(seq / "frames" / f"{i:05d}_event.png"), ev)
    (seq / "timestamps.txt").write_text(
        "".join(f"{i:05d}_rgb.png, {t}\n" for i, t in enumerate(TIMES_US))
    )
    return seq


def records() -> list[dict[str, Any]]:
    """ransac-fusion records (two estimates, a failure, a frame without a box) and
    rgb-only ones that the overlays of ransac-fusion must leave out."""
    out = []
    turn = rodrigues(AXIS, math.radians(DELTA_DEG))
    for i in range(FRAMES):
        T = true_pose(i)
        kp = project(LANDMARKS, T, K)
        ok = i < 2
        rec: dict[str, Any] = {
            "frame": i,
            "method": "ransac-fusion",
            "success": ok,
            "status": "success" if ok else ("too_few_inliers" if i == 2 else "no_detection"),
            "rotation": (turn @ T[:3, :3]).reshape(-1).tolist() if ok else None,
            "translation": (T[:3, 3] + OFFSET_MM).tolist() if ok else None,
            "bbox": [] if i == 3 else [10.0 + i, 12.0, 140.5, 100.0 + i],
            "keypoints_rgb": None if i == 3 else (kp + 0.5).reshape(-1).tolist(),
            "keypoints_event": None if i == 3 else (kp - 1.25).reshape(-1).tolist(),
            "branch": "both" if i % 2 == 0 else "rgb",
            "reason": "fused" if ok else "",
            "score": 0.9,
            "u_rgb": float("nan") if i == 1 else 1.5,
            "times_s": {"detection": 0.01},
            "t_us": None,
        }
        out.append(rec)
        out.append(dict(rec, method="rgb-only", success=False, rotation=None, translation=None))
    return out


def read_mcap(path: Path) -> tuple[dict[str, tuple[str, str, str]], dict[str, list[Any]], Any]:
    """Per topic: (schema name, schema encoding, message encoding) and the messages as
    (log time, publish time, decoded JSON); and the metadata records."""
    from mcap.reader import make_reader

    topics: dict[str, tuple[str, str, str]] = {}
    msgs: dict[str, list[Any]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            assert json.loads(schema.data)["title"] == schema.name
            topics[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            msgs.setdefault(channel.topic, []).append(
                (m.log_time, m.publish_time, json.loads(m.data))
            )
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    return topics, msgs, meta


def quat_to_matrix(q: dict[str, float]) -> np.ndarray:
    w, x, y, z = q["w"], q["x"], q["y"], q["z"]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    assert abs(n - 1.0) < 1e-9
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def ns(t: dict[str, int]) -> int:
    assert set(t) == {"sec", "nsec"} and 0 <= t["nsec"] < 1_000_000_000
    return t["sec"] * 1_000_000_000 + t["nsec"]


def test_the_mcap_has_a_topic_per_kind_and_the_records_values(
    hand_sequence: Path, tmp_path: Path
) -> None:
    recs = records()
    out = tmp_path / "ov"
    paths = write_overlays(hand_sequence, recs, out, scale=1.0)
    assert set(paths) == {"frames", "video", "mcap"}
    assert paths["mcap"] == out / "overlay.mcap"
    topics, msgs, meta = read_mcap(paths["mcap"])
    image, ann, tf = (
        "foxglove.CompressedImage",
        "foxglove.ImageAnnotations",
        "foxglove.FrameTransform",
    )
    assert {t: s[0] for t, s in topics.items()} == {
        "/rgb/image": image,
        "/event/image": image,
        "/overlay/image": image,
        "/camera/calibration": "foxglove.CameraCalibration",
        "/boxes": ann,
        "/keypoints/rgb": ann,
        "/keypoints/event": ann,
        "/pose/estimate": tf,
        "/pose/truth": tf,
        "/status": "fresh.overlays.Status",
    }
    assert {s[1:] for s in topics.values()} == {("jsonschema", "json")}
    ok = [r for r in recs if r["method"] == "ransac-fusion" and r["success"]]
    assert {t: len(m) for t, m in msgs.items()} == {
        t: (len(ok) if t == "/pose/estimate" else FRAMES) for t in topics
    }
    assert meta["fresh.overlays"]["clock"] == "timestamps.txt"
    assert meta["fresh.overlays"]["length_unit"] == "m"

    # the sequence clock: log time = publish time = every message's timestamp
    for topic, ms in msgs.items():
        want = [t * 1000 for t in TIMES_US]
        if topic == "/pose/estimate":
            want = want[: len(ok)]
        assert [m[0] for m in ms] == [m[1] for m in ms] == want
        for _, log_time, body in ms:
            for item in [body] if "timestamp" in body else body.get("points", []):
                assert ns(item["timestamp"]) == log_time

    fusion = {r["frame"]: r for r in recs if r["method"] == "ransac-fusion"}
    for i in range(FRAMES):
        rgb = msgs["/rgb/image"][i][2]
        assert rgb["format"] == "png" and rgb["frame_id"] == "camera"
        assert (
            base64.b64decode(rgb["data"])
            == (hand_sequence / f"frames/{i:05d}_rgb.png").read_bytes()
        )
        ev = msgs["/event/image"][i][2]
        assert (
            base64.b64decode(ev["data"])
            == (hand_sequence / f"frames/{i:05d}_event.png").read_bytes()
        )
        assert (
            base64.b64decode(msgs["/overlay/image"][i][2]["data"])
            == (out / f"{i:05d}.png").read_bytes()
        )

        cal = msgs["/camera/calibration"][i][2]
        assert cal["frame_id"] == "camera" and cal["distortion_model"] == "plumb_bob"
        assert (cal["width"], cal["height"]) == (W, H)
        np.testing.assert_array_equal(np.reshape(cal["K"], (3, 3)), K)
        np.testing.assert_array_equal(
            np.reshape(cal["P"], (3, 4)), np.concatenate([K, np.zeros((3, 1))], axis=1)
        )
        assert cal["D"] == [0.0] * 5 and cal["R"] == np.eye(3).reshape(9).tolist()

        rec = fusion[i]
        boxes = msgs["/boxes"][i][2]
        assert boxes["circles"] == [] and boxes["texts"] == []
        if rec["bbox"]:
            (loop,) = boxes["points"]
            x1, y1, x2, y2 = rec["bbox"]
            assert loop["type"] == 2  # LINE_LOOP
            assert [(p["x"], p["y"]) for p in loop["points"]] == [
                (x1, y1),
                (x2, y1),
                (x2, y2),
                (x1, y2),
            ]
        else:
            assert boxes["points"] == []
        for key, topic in (
            ("keypoints_rgb", "/keypoints/rgb"),
            ("keypoints_event", "/keypoints/event"),
        ):
            pts = msgs[topic][i][2]["points"]
            if rec[key] is None:
                assert pts == []
            else:
                (p,) = pts
                assert p["type"] == 1  # POINTS
                got = [c for q in p["points"] for c in (q["x"], q["y"])]
                assert np.allclose(got, rec[key], rtol=0, atol=1e-12)

        truth = msgs["/pose/truth"][i][2]
        T = true_pose(i)  # the labels (written from these poses)
        assert (truth["parent_frame_id"], truth["child_frame_id"]) == ("camera", "target_truth")
        tr = truth["translation"]
        assert np.allclose([tr["x"], tr["y"], tr["z"]], T[:3, 3] / 1000.0, rtol=0, atol=1e-12)
        assert np.allclose(quat_to_matrix(truth["rotation"]), T[:3, :3], atol=1e-9)

        status = msgs["/status"][i][2]
        for k in ("frame", "method", "success", "status", "branch", "reason", "score"):
            assert status[k] == rec[k]
        assert "rotation" not in status and "bbox" not in status
        assert status["u_rgb"] is None if i == 1 else status["u_rgb"] == 1.5  # NaN → null
        if rec["success"]:
            assert status["translation_error_mm"] == pytest.approx(13.0, abs=1e-9)
            assert status["rotation_error_deg"] == pytest.approx(DELTA_DEG, abs=1e-6)
        else:
            assert status["translation_error_mm"] is None and status["rotation_error_deg"] is None

    for i, (_, _, est) in enumerate(msgs["/pose/estimate"]):
        rec = fusion[i]
        assert (est["parent_frame_id"], est["child_frame_id"]) == ("camera", "target_estimate")
        tr = est["translation"]
        assert np.allclose(
            [tr["x"], tr["y"], tr["z"]], np.array(rec["translation"]) / 1000.0, atol=1e-12
        )
        assert np.allclose(
            quat_to_matrix(est["rotation"]), np.reshape(rec["rotation"], (3, 3)), atol=1e-9
        )

    # the video of the same overlays: one frame per record, the PNGs' pixels
    info, decoded = decode(paths["video"])
    assert len(decoded) == FRAMES and info["pix_fmt"] == "yuv420p"
    png0 = cv2.imread(str(out / "00000.png"))
    assert info["size"] == (png0.shape[1], png0.shape[0])
    yuv = av.VideoFrame.from_ndarray(png0, format="bgr24").reformat(format="yuv420p")
    floor = np.abs(yuv.to_ndarray(format="bgr24").astype(int) - png0).mean()
    err = np.abs(decoded[0].astype(int) - png0).mean()
    assert (
        err < 8.0 and err - floor < 1.0
    )  # thin coloured lines lose most to the chroma subsampling


def test_without_timestamps_the_mcap_clock_is_frame_index_over_fps(
    hand_sequence: Path, tmp_path: Path
) -> None:
    (hand_sequence / "timestamps.txt").unlink()
    paths = write_overlays(hand_sequence, records(), tmp_path / "ov", video=False, fps=20.0)
    assert set(paths) == {"frames", "mcap"}
    assert (
        not list((tmp_path / "ov").glob("overlay.mp4"))
        and len(list((tmp_path / "ov").glob("*.png"))) == FRAMES
    )
    _, msgs, meta = read_mcap(paths["mcap"])
    assert meta["fresh.overlays"]["clock"] == "frame index / fps"
    assert [m[0] for m in msgs["/status"]] == [i * 50_000_000 for i in range(FRAMES)]
    paths = write_overlays(hand_sequence, records(), tmp_path / "ov2", video=False, mcap=False)
    assert set(paths) == {"frames"}


def test_overlays_refuse_bad_arguments(hand_sequence: Path, tmp_path: Path) -> None:
    with pytest.raises(FreshValueError, match="no records of method 'event-only'"):
        write_overlays(hand_sequence, records(), tmp_path / "o", method="event-only")
    with pytest.raises(FreshValueError, match="fps"):
        write_overlays(hand_sequence, records(), tmp_path / "o", fps=-1.0)
    late = dict(records()[0], frame=FRAMES + 3)
    with pytest.raises(FreshValueError, match=rf"frames \[{FRAMES + 3}\].*has {FRAMES} frames"):
        write_overlays(hand_sequence, [late], tmp_path / "o")
