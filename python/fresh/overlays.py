"""Wireframe overlays: the CAD wireframe reprojected with the estimated and the true
pose, the box and the keypoints, drawn on the RGB and event frames side by side; as PNG
frames and an MP4 a user can scrub.

Colours (BGR in OpenCV terms): estimated wireframe cyan, true wireframe red (thin),
detected box green, RGB keypoints yellow, event keypoints magenta.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["draw_overlay", "write_overlays"]

CYAN = (255, 255, 0)
RED = (0, 0, 255)
GREEN = (0, 200, 0)
YELLOW = (0, 255, 255)
MAGENTA = (255, 0, 255)


def _project(
    points: npt.NDArray[np.float64], R: Any, t: Any, K: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    cam = points @ np.asarray(R, dtype=np.float64).reshape(3, 3).T + np.asarray(
        t, dtype=np.float64
    ).reshape(3)
    z = np.where(cam[:, 2:3] > 1e-6, cam[:, 2:3], np.nan)
    uv = (cam / z) @ K.T
    return uv[:, :2]


def _draw_wireframe(
    img: npt.NDArray[np.uint8],
    uv: npt.NDArray[np.float64],
    faces: Sequence[Any],
    color: tuple[int, int, int],
    thickness: int,
) -> None:
    import cv2

    for face in faces:
        idx = np.asarray(face, dtype=np.int64)
        pts = uv[idx]
        if not np.isfinite(pts).all():
            continue
        cv2.polylines(img, [np.round(pts).astype(np.int32)], True, color, thickness, cv2.LINE_AA)


def draw_overlay(
    rgb: npt.NDArray[np.uint8],
    event: npt.NDArray[np.uint8],
    record: dict[str, Any],
    labels: Any,
    frame: int,
) -> npt.NDArray[np.uint8]:
    """One overlay image (BGR, RGB view | event view) for one frame's record."""
    import cv2

    views: list[Any] = [
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
        cv2.cvtColor(event, cv2.COLOR_GRAY2BGR),
    ]
    pts = np.asarray(labels.wireframe_points, dtype=np.float64)
    faces = labels.wireframe_faces
    K = np.asarray(labels.K, dtype=np.float64)
    true_uv = _project(pts, labels.rotation[frame], labels.translation[frame], K)
    est_uv = None
    if record.get("success") and record.get("rotation") is not None:
        est_uv = _project(pts, record["rotation"], record["translation"], K)
    for v in views:
        _draw_wireframe(v, true_uv, faces, RED, 1)
        if est_uv is not None:
            _draw_wireframe(v, est_uv, faces, CYAN, 1)
        b = record.get("bbox")
        if b:
            cv2.rectangle(v, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), GREEN, 2)
        for key, color in (("keypoints_rgb", YELLOW), ("keypoints_event", MAGENTA)):
            kp = record.get(key)
            if kp:
                for x, y in np.asarray(kp).reshape(-1, 2):
                    if np.isfinite(x) and np.isfinite(y):
                        cv2.circle(v, (round(x), round(y)), 3, color, -1, cv2.LINE_AA)
    text = f"{frame:05d} {record.get('method', '')} branch={record.get('branch', '')} {'ok' if record.get('success') else 'FAIL'}"
    out: npt.NDArray[np.uint8] = np.concatenate(views, axis=1).astype(np.uint8, copy=False)
    cv2.putText(out, text, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    _draw_legend(out)
    return out


#: What each overlay colour shows (BGR), drawn on every overlay image.
LEGEND: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("ground truth", RED),
    ("estimate", CYAN),
    ("box", GREEN),
    ("RGB keypoints", YELLOW),
    ("event keypoints", MAGENTA),
)


def _draw_legend(img: npt.NDArray[np.uint8]) -> None:
    """The colour key in the image's bottom-left corner, on a dark band."""
    import cv2

    h = img.shape[0]
    y0 = h - 14 * len(LEGEND) - 8
    cv2.rectangle(img, (4, y0 - 4), (150, h - 4), (0, 0, 0), -1)
    for k, (name, color) in enumerate(LEGEND):
        y = y0 + 14 * k + 8
        cv2.rectangle(img, (10, y - 7), (22, y + 3), color, -1)
        cv2.putText(
            img, name, (28, y + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA
        )


def write_overlays(
    sequence: Path,
    records: Sequence[dict[str, Any]],
    out: Path,
    *,
    method: str = "ransac-fusion",
    video: bool = True,
    fps: float = 30.0,
    scale: float = 0.5,
    labels_override: Path | None = None,
) -> dict[str, Path]:
    """Writes ``out/NNNNN.png`` per frame for ``method`` and ``out/overlay.mp4``."""
    import cv2

    from fresh.dataset import Sequence as FreshSequence

    seq = FreshSequence(sequence, labels_override=labels_override)
    labels = seq.labels
    by_frame = {int(r["frame"]): r for r in records if r["method"] == method}
    out.mkdir(parents=True, exist_ok=True)
    writer = None
    paths: dict[str, Path] = {}
    for i in sorted(by_frame):
        img: Any = draw_overlay(seq.rgb(i), seq.event(i), by_frame[i], labels, i)
        if scale != 1.0:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        p = out / f"{i:05d}.png"
        cv2.imwrite(str(p), img)
        if video:
            if writer is None:
                mp4 = out / "overlay.mp4"
                writer = cv2.VideoWriter(
                    str(mp4), cv2.VideoWriter.fourcc(*"mp4v"), fps, (img.shape[1], img.shape[0])
                )
                if not writer.isOpened():
                    writer = None
                    video = False
                else:
                    paths["video"] = mp4
            if writer is not None:
                writer.write(img)
    if writer is not None:
        writer.release()
    paths["frames"] = out
    return paths
