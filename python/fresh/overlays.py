"""Wireframe overlays: the CAD wireframe reprojected with the estimated and the true
pose, the box and the keypoints, drawn on the RGB and event frames side by side; as PNG
frames, a video that plays in a browser and in QuickTime, and an MCAP file that Foxglove
plays and scrubs with the poses and the boxes as topics of their own.

Colours (BGR in OpenCV terms): estimated wireframe cyan, true wireframe red (thin),
detected box green, RGB keypoints yellow, event keypoints magenta.

The video is H.264 (yuv420p, in MP4 with the index first, ``+faststart``), or VP9 in
WebM where the installed PyAV has no H.264 encoder: :data:`VIDEO_ENCODERS` in order of
preference, the first one that opens is used (:func:`video_encoder`). OpenCV's wheels
only write MPEG-4 Part 2 (``mp4v``), which neither browsers nor QuickTime play. Odd
image sizes are padded by one pixel (the edge repeated), as yuv420p needs even sizes.

``overlay.mcap`` (JSON messages, Foxglove's schemas, :mod:`fresh.foxglove`), one message
per recorded frame on each topic but ``/pose/estimate`` (frames with a pose only):

======================== =============================== ===============================
topic                    schema                          content
======================== =============================== ===============================
``/rgb/image``           ``foxglove.CompressedImage``    the RGB frame (its PNG file),
                                                         frame ``camera``
``/event/image``         ``foxglove.CompressedImage``    the event frame (its PNG file),
                                                         frame ``camera`` (the frames
                                                         are aligned, one K)
``/overlay/image``       ``foxglove.CompressedImage``    the overlay image (the PNG
                                                         written)
``/camera/calibration``  ``foxglove.CameraCalibration``  K of the aligned frames (zero
                                                         distortion), frame ``camera``:
                                                         the 3D panel shows the image
                                                         with the poses
``/boxes``               ``foxglove.ImageAnnotations``   the pipeline's box, a LINE_LOOP
                                                         (none without a box)
``/keypoints/rgb``       ``foxglove.ImageAnnotations``   the RGB keypoints, POINTS
``/keypoints/event``     ``foxglove.ImageAnnotations``   the event keypoints, POINTS
``/pose/estimate``       ``foxglove.FrameTransform``     camera → ``target_estimate``
``/pose/truth``          ``foxglove.FrameTransform``     camera → ``target_truth``
                                                         (labels)
``/status``              ``fresh.overlays.Status``       the record's scalars (success,
                                                         status, branch, method, reason,
                                                         ...) and the pose errors
======================== =============================== ===============================

Poses are camera_from_model (p_camera = R·p_model + t), the target frame the child of
the camera frame; translations are in metres, as Foxglove expects: the labels' and the
records' millimetres ÷ 1000. The status keeps millimetres (``translation_error_mm``)
and degrees (``rotation_error_deg``, θ = 2·arccos|⟨q, q̂⟩| as in the evaluation).

Log time (= publish time = every message's timestamp): the records' ``t_us`` where every
record has one (a live run), else the sequence's ``timestamps.txt``, else frame index /
``fps``; a clock with negative times (MCAP times are unsigned) falls back to frame
index / ``fps``. The MCAP metadata record ``fresh.overlays`` says which clock was used.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from fresh import foxglove as fg
from fresh.exceptions import FreshError, FreshValueError

__all__ = [
    "VIDEO_ENCODERS",
    "VideoEncoder",
    "VideoWriter",
    "draw_overlay",
    "video_encoder",
    "write_overlays",
]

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


# --------------------------------------------------------------------------- video


@dataclass(frozen=True)
class VideoEncoder:
    """One of PyAV's FFmpeg encoders and the container its video goes in."""

    codec: str
    """FFmpeg's name of the encoder (``libx264``, ...)."""
    video_format: str
    """What it writes, for messages: ``H.264`` or ``VP9``."""
    container: str
    """FFmpeg's muxer: ``mp4`` or ``webm``."""
    suffix: str
    """The file's suffix: ``.mp4`` or ``.webm``."""
    options: tuple[tuple[str, str], ...] = ()
    """Encoder options (FFmpeg's names and values)."""


#: The encoders a video is written with, in order of preference: H.264 in MP4 (every
#: browser, QuickTime), then VP9 in WebM (browsers, Safari included; QuickTime Player
#: opens no WebM). The hardware encoders FFmpeg may list (``h264_nvenc``, ...) are not
#: tried: they need their device. At ``crf`` 18 (x264) and 30 (VP9) the codec adds less
#: than 1/255 of mean error to what the conversion to yuv420p costs (tests/test_overlays.py).
VIDEO_ENCODERS: tuple[VideoEncoder, ...] = (
    VideoEncoder("libx264", "H.264", "mp4", ".mp4", (("crf", "18"), ("preset", "medium"))),
    VideoEncoder("libopenh264", "H.264", "mp4", ".mp4", (("b", "4M"),)),
    VideoEncoder(
        "libvpx-vp9",
        "VP9",
        "webm",
        ".webm",
        (("crf", "30"), ("b", "0"), ("deadline", "good"), ("cpu-used", "4"), ("row-mt", "1")),
    ),
)

# yuv420p as libswscale makes it from BGR: BT.601 coefficients, limited range. The
# stream says so (FFmpeg's AVColorSpace / AVColorPrimaries / AVColorTransfer
# SMPTE170M = 6, AVColorRange MPEG = 1), so that players convert it back alike.
_BT601 = 6
_LIMITED_RANGE = 1


def _import_av() -> Any:
    try:
        import av
    except ImportError:
        raise FreshError(
            "the overlay video needs PyAV (pip install av, a dependency of fresh); "
            "write the overlays without the video (video=False, fresh demo --no-video)"
        ) from None
    return av


@functools.cache
def _encoder_opens(codec: str) -> bool:
    """Whether the installed PyAV has the encoder ``codec`` and it encodes a frame."""
    av = _import_av()
    try:
        ctx = av.CodecContext.create(codec, "w")
        ctx.width, ctx.height, ctx.pix_fmt = 64, 64, "yuv420p"
        ctx.time_base = Fraction(1, 30)
        ctx.framerate = Fraction(30)
        frame = av.VideoFrame.from_ndarray(np.zeros((64, 64, 3), np.uint8), format="bgr24")
        frame = frame.reformat(format="yuv420p")
        frame.pts = 0
        ctx.encode(frame)
        ctx.encode(None)
    except (av.FFmpegError, ValueError):  # an unknown codec is a ValueError
        return False
    return True


def video_encoder() -> VideoEncoder:
    """The first of :data:`VIDEO_ENCODERS` that the installed PyAV has and opens.

    Raises :class:`fresh.FreshError` naming the encoders looked for when there is none
    (or no PyAV): fresh writes no video that browsers would not play.
    """
    av = _import_av()
    for enc in VIDEO_ENCODERS:
        if _encoder_opens(enc.codec):
            return enc
    wanted = ", ".join(f"{e.codec} ({e.video_format})" for e in VIDEO_ENCODERS)
    raise FreshError(
        f"PyAV {av.__version__} has no encoder for a video that browsers and QuickTime "
        f"play: none of {wanted} opens. Install PyAV's own wheel (pip install --force-"
        "reinstall av: it ships libx264 and libvpx), or write the overlays without the "
        "video (video=False, fresh demo --no-video)"
    )


class VideoWriter:
    """Writes BGR uint8 images (all of one size) as a video with :func:`video_encoder`'s
    encoder (or ``encoder``): ``path`` is ``stem`` plus the encoder's suffix.

    ``fps``: frames per second (positive); the stream's rate is ``fps`` as a fraction
    (29.97 is 30000/1001). Use as a context manager, or call :meth:`close` (a complete
    file) or :meth:`abort` (no file).
    """

    def __init__(self, stem: Path, fps: float, encoder: VideoEncoder | None = None) -> None:
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise FreshValueError(f"fps must be a positive number, got {fps!r}")
        self._av = _import_av()
        self.encoder = encoder or video_encoder()
        self.path = Path(f"{stem}{self.encoder.suffix}")
        self.rate = Fraction(fps).limit_denominator(1001)
        self.frames = 0
        self.size: tuple[int, int] | None = None
        """(width, height) of the images written; the video's is rounded up to even."""
        self._container: Any = None
        self._stream: Any = None

    def _open(self, width: int, height: int) -> None:
        enc = self.encoder
        options = {"movflags": "+faststart"} if enc.container == "mp4" else {}
        self._container = self._av.open(
            str(self.path), mode="w", format=enc.container, options=options
        )
        stream = self._container.add_stream(enc.codec, rate=self.rate, options=dict(enc.options))
        stream.width, stream.height = width + width % 2, height + height % 2
        stream.pix_fmt = "yuv420p"
        ctx = stream.codec_context
        ctx.colorspace = ctx.color_primaries = ctx.color_trc = _BT601
        ctx.color_range = _LIMITED_RANGE
        self._stream = stream
        self.size = (width, height)

    def write(self, image_bgr: npt.NDArray[np.uint8]) -> None:
        """Appends one H×W×3 uint8 BGR image (OpenCV's channel order)."""
        img = np.asarray(image_bgr)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.size == 0:
            raise FreshValueError(
                f"a video frame is an H×W×3 uint8 BGR image, got {img.dtype} of shape {img.shape}"
            )
        h, w = int(img.shape[0]), int(img.shape[1])
        if self._container is None:
            self._open(w, h)
        elif (w, h) != self.size:
            video = "×".join(str(n) for n in self.size or ())
            raise FreshValueError(f"{self.path}: frame {self.frames} is {w}×{h}, the video {video}")
        if h % 2 or w % 2:
            img = np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        frame = frame.reformat(format="yuv420p")
        frame.pts = self.frames
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flushes the encoder and closes the file (nothing written: no file)."""
        if self._container is None:
            return
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None

    def abort(self) -> None:
        """Closes and removes the file."""
        if self._container is not None:
            try:
                self._container.close()
            except self._av.FFmpegError:
                pass
            self._container = None
        self.path.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --------------------------------------------------------------------------- MCAP

#: The camera frame of the images and the parent of the poses (the RGB and event
#: frames are aligned: one K).
CAMERA_FRAME = "camera"
#: ``/status``: the record's scalars and the pose errors (more fields may come).
STATUS_SCHEMA: dict[str, Any] = {
    "title": "fresh.overlays.Status",
    "type": "object",
    "properties": {
        "frame": {"type": "integer"},
        "method": {"type": "string"},
        "success": {"type": "boolean"},
        "status": {"type": "string"},
        "branch": {"type": "string"},
        "reason": {"type": "string"},
        "box_source": {"type": "string"},
        "score": {"type": "number"},
        "inliers_rgb": {"type": "integer"},
        "inliers_event": {"type": "integer"},
        "rmse_px": {"type": ["number", "null"]},
        "cmkd_px": {"type": ["number", "null"]},
        "cmkd_threshold_px": {"type": ["number", "null"]},
        "u_rgb": {"type": ["number", "null"]},
        "u_event": {"type": ["number", "null"]},
        "t_us": {"type": ["integer", "null"]},
        "times_s": {"type": "object", "additionalProperties": {"type": "number"}},
        "translation_error_mm": {"type": ["number", "null"]},
        "rotation_error_deg": {"type": ["number", "null"]},
    },
}
# record fields on topics of their own, not repeated on /status
_ON_OTHER_TOPICS = ("rotation", "translation", "bbox", "keypoints_rgb", "keypoints_event")


def _frame_times_ns(
    seq: Any, frames: Sequence[int], by_frame: dict[int, dict[str, Any]], fps: float
) -> tuple[dict[int, int], str]:
    """Each frame's time in ns and the name of the clock (module docstring)."""
    t_rec = {i: by_frame[i].get("t_us") for i in frames}
    if all(isinstance(t, int) and t >= 0 for t in t_rec.values()):
        return {i: int(t) * 1000 for i, t in t_rec.items() if t is not None}, "records t_us"
    note = ""
    if seq.timestamps_path.is_file():
        ts = seq.timestamps_us()
        if (ts[list(frames)] >= 0).all():
            return {i: int(ts[i]) * 1000 for i in frames}, "timestamps.txt"
        note = " (timestamps.txt has negative times)"
    return {i: round(i * 1e9 / fps) for i in frames}, f"frame index / fps{note}"


def _image_file(path: Path, image_bgr: Callable[[], Any]) -> tuple[bytes, str]:
    """The bytes and Foxglove format of an image file: the file itself when it is a PNG
    or JPEG, else the image (BGR or grey) encoded as PNG."""
    fmt = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}.get(path.suffix.lower())
    if fmt is not None:
        return path.read_bytes(), fmt
    return _png(image_bgr()), "png"


def _png(image: Any) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise FreshError(f"OpenCV could not encode a {image.shape} image as PNG")
    return bytes(buf.tobytes())


def _rotation_error_deg(r_true: Any, r_est: Any) -> float:
    from fresh.dataset import rotation_to_quaternion

    q = rotation_to_quaternion(np.stack([np.reshape(r_true, (3, 3)), np.reshape(r_est, (3, 3))]))
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(q[0] @ q[1])))))


def _rgba(bgr: tuple[int, int, int]) -> dict[str, float]:
    return fg.color(bgr[2] / 255, bgr[1] / 255, bgr[0] / 255)


def _write_frame_messages(
    mw: fg.McapJsonWriter,
    seq: Any,
    rgb: npt.NDArray[np.uint8],
    event: npt.NDArray[np.uint8],
    overlay_png: bytes,
    record: dict[str, Any],
    frame: int,
    t_ns: int,
) -> None:
    """One frame's messages on every topic (module docstring)."""
    import cv2

    from fresh.dataset import rotation_to_quaternion

    labels = seq.labels
    paths = seq.frame_paths(frame)
    images: tuple[tuple[str, Path, Callable[[], Any]], ...] = (
        ("/rgb/image", paths.rgb, lambda: cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)),
        ("/event/image", paths.event, lambda: event),
    )
    h, w = rgb.shape[:2]
    mw.write(
        "/camera/calibration",
        "foxglove.CameraCalibration",
        t_ns,
        fg.camera_calibration(t_ns, CAMERA_FRAME, w, h, labels.K),
    )
    for topic, path, img in images:
        data, fmt = _image_file(path, img)
        mw.write(
            topic,
            "foxglove.CompressedImage",
            t_ns,
            fg.compressed_image(t_ns, CAMERA_FRAME, data, fmt),
        )
    mw.write(
        "/overlay/image",
        "foxglove.CompressedImage",
        t_ns,
        fg.compressed_image(t_ns, "overlay", overlay_png, "png"),
    )
    box = record.get("bbox") or []
    boxes = []
    if len(box) == 4:
        x1, y1, x2, y2 = (float(v) for v in box)
        corners = ((x1, y1), (x2, y1), (x2, y2), (x1, y2))
        boxes.append(fg.points_annotation(t_ns, fg.LINE_LOOP, corners, _rgba(GREEN), 2.0))
    mw.write("/boxes", "foxglove.ImageAnnotations", t_ns, fg.image_annotations(points=boxes))
    for key, topic, bgr in (
        ("keypoints_rgb", "/keypoints/rgb", YELLOW),
        ("keypoints_event", "/keypoints/event", MAGENTA),
    ):
        kp = np.asarray(record.get(key) or [], dtype=np.float64).reshape(-1, 2)
        kp = kp[np.isfinite(kp).all(axis=1)]
        ann = (
            [fg.points_annotation(t_ns, fg.POINTS, kp.tolist(), _rgba(bgr), 6.0)] if len(kp) else []
        )
        mw.write(topic, "foxglove.ImageAnnotations", t_ns, fg.image_annotations(points=ann))
    r_true = labels.rotation[frame]
    t_true_mm = labels.translation[frame]
    mw.write(
        "/pose/truth",
        "foxglove.FrameTransform",
        t_ns,
        fg.frame_transform(
            t_ns, CAMERA_FRAME, "target_truth", t_true_mm / 1000.0, rotation_to_quaternion(r_true)
        ),
    )
    status = {k: v for k, v in record.items() if k not in _ON_OTHER_TOPICS}
    status["translation_error_mm"] = status["rotation_error_deg"] = None
    if record.get("success") and record.get("rotation") is not None:
        r_est = np.reshape(np.asarray(record["rotation"], dtype=np.float64), (3, 3))
        t_est_mm = np.reshape(np.asarray(record["translation"], dtype=np.float64), 3)
        mw.write(
            "/pose/estimate",
            "foxglove.FrameTransform",
            t_ns,
            fg.frame_transform(
                t_ns,
                CAMERA_FRAME,
                "target_estimate",
                t_est_mm / 1000.0,
                rotation_to_quaternion(r_est),
            ),
        )
        status["translation_error_mm"] = float(np.linalg.norm(t_est_mm - t_true_mm))
        status["rotation_error_deg"] = _rotation_error_deg(r_true, r_est)
    mw.write("/status", "fresh.overlays.Status", t_ns, status)


# --------------------------------------------------------------------------- writing


def write_overlays(
    sequence: Path,
    records: Sequence[dict[str, Any]],
    out: Path,
    *,
    method: str = "ransac-fusion",
    video: bool = True,
    mcap: bool = True,
    fps: float = 30.0,
    scale: float = 0.5,
    labels_override: Path | None = None,
) -> dict[str, Path]:
    """Draws ``method``'s records of ``sequence`` and writes, in ``out``:

    - ``NNNNN.png``, one overlay image per recorded frame, ``scale`` times the size of
      the two views side by side (key ``frames``: the folder);
    - with ``video``: ``overlay.mp4`` (H.264) or ``overlay.webm`` (VP9), whichever
      :func:`video_encoder` offers, at ``fps`` (key ``video``); with no such encoder a
      :class:`fresh.FreshError` before anything is drawn;
    - with ``mcap``: ``overlay.mcap`` for Foxglove (key ``mcap``; topics, units and log
      times in the module docstring).

    Returns the paths by key. A file that was being written when an error came is
    removed.
    """
    import cv2

    from fresh.dataset import Sequence as FreshSequence

    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise FreshValueError(f"fps must be a positive number, got {fps!r}")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise FreshValueError(f"scale must be a positive number, got {scale!r}")
    seq = FreshSequence(sequence, labels_override=labels_override)
    labels = seq.labels
    by_frame = {int(r["frame"]): r for r in records if r["method"] == method}
    if not by_frame:
        present = sorted({str(r.get("method")) for r in records})
        raise FreshValueError(f"no records of method {method!r} (the records have {present})")
    frames = sorted(by_frame)
    outside = [i for i in frames if not 0 <= i < len(seq)]
    if outside:
        raise FreshValueError(
            f"records for frames {outside[:5]} of {seq.name}, which has {len(seq)} frames"
        )
    encoder = video_encoder() if video else None  # no encoder: fail before drawing
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {"frames": out}
    vw = VideoWriter(out / "overlay", fps, encoder) if encoder is not None else None
    mw = None
    if mcap:
        times_ns, clock = _frame_times_ns(seq, frames, by_frame, fps)
        meta = {"sequence": seq.name, "method": method, "clock": clock, "length_unit": "m"}
        mw = fg.McapJsonWriter(out / "overlay.mcap", metadata={"fresh.overlays": meta})
        mw.add_schema("fresh.overlays.Status", STATUS_SCHEMA)
    try:
        for i in frames:
            rgb, event = seq.rgb(i), seq.event(i)
            img: Any = draw_overlay(rgb, event, by_frame[i], labels, i)
            if scale != 1.0:
                img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            png = _png(img)
            (out / f"{i:05d}.png").write_bytes(png)
            if vw is not None:
                vw.write(img)
            if mw is not None:
                _write_frame_messages(mw, seq, rgb, event, png, by_frame[i], i, times_ns[i])
    except BaseException:
        if vw is not None:
            vw.abort()
        if mw is not None:
            mw.close()
            mw.path.unlink(missing_ok=True)
        raise
    if vw is not None:
        vw.close()
        paths["video"] = vw.path
    if mw is not None:
        mw.close()
        paths["mcap"] = mw.path
    return paths
