"""Checkerboard calibration of the RGB and event cameras, and their 2D alignment.

As in the FRESH paper's rig: each sensor is calibrated on its own with OpenCV
(``cv2.findChessboardCorners`` → ``cv2.cornerSubPix`` → ``cv2.calibrateCamera``) from
views of an 11×6 (inner corners) checkerboard — RGB frames, and event frames of the
board flickering (a recording turned into frames with :func:`fresh.events.frames`, see
:func:`event_frame_from_events`). The corners of one view pair are undistorted, and
the event → RGB warp is fitted by least squares: the paper's scale + translation
``x' = sx·x + tx, y' = sy·y + ty`` (``model="scale_translation"``) or a full 2×3 affine
(``model="affine"``).

The result is one JSON file (schema in ``docs/calibration.md``) written by
:meth:`Calibration.save` and read by :func:`load`. ``fresh-events convert
--calibration FILE`` and ``fresh.capture.Session(calibration=FILE)`` bin events through
its warp into frames of the RGB size. All coordinates are pixels, OpenCV convention
(pixel centres at integer coordinates).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fresh.exceptions import FreshError, FreshValueError

__all__ = [
    "BOARD",
    "SCHEMA_VERSION",
    "Calibration",
    "CalibrationError",
    "CameraCalibration",
    "calibrate",
    "calibrate_camera",
    "event_frame_from_events",
    "find_corners",
    "fit_warp",
    "load",
    "undistort_points",
]

BOARD: tuple[int, int] = (11, 6)
"""Inner corners (columns, rows) of the calibration board."""

SCHEMA_VERSION = 1
"""Version of the calibration JSON schema."""

PathLike = str | os.PathLike[str]
F64 = npt.NDArray[np.float64]
WarpModel = Literal["scale_translation", "affine"]


class CalibrationError(FreshError):
    """A calibration could not be computed or a calibration file is malformed."""


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one sensor."""

    K: F64
    """(3, 3) camera matrix, pixels."""
    dist: F64
    """OpenCV distortion coefficients ``(k1, k2, p1, p2, k3[, k4, k5, k6])``."""
    size: tuple[int, int]
    """Image size ``(width, height)`` in pixels."""
    rms_px: float
    """RMS reprojection error of ``cv2.calibrateCamera``, pixels."""
    views: int
    """Board views used."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this camera."""
        return {
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "size": list(self.size),
            "rms_px": self.rms_px,
            "views": self.views,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str) -> CameraCalibration:
        """Parses :meth:`to_dict`'s object; ``where`` names it in errors."""
        try:
            K = np.asarray(d["K"], dtype=np.float64)
            dist = np.asarray(d["dist"], dtype=np.float64).ravel()
            w, h = (int(v) for v in d["size"])
            out = cls(K, dist, (w, h), float(d["rms_px"]), int(d.get("views", 0)))
        except (KeyError, TypeError, ValueError) as e:
            raise CalibrationError(f"{where}: malformed camera ({e!r})") from None
        if K.shape != (3, 3):
            raise CalibrationError(f"{where}.K: expected 3×3, got shape {K.shape}")
        return out


@dataclass(frozen=True)
class Calibration:
    """Both cameras and the event → RGB alignment."""

    rgb: CameraCalibration
    """RGB camera intrinsics."""
    event: CameraCalibration
    """Event camera intrinsics."""
    event_to_rgb_warp: F64
    """(2, 3) affine map of undistorted event pixels to undistorted RGB pixels."""
    warp_model: WarpModel
    """``"scale_translation"`` (b = d = 0) or ``"affine"``."""
    warp_rms_px: float
    """RMS distance between warped event corners and RGB corners of the fitted pair, px."""
    K: F64
    """(3, 3) intrinsics shared by the aligned frames (undistorted RGB frame and the
    warped event frame): the RGB camera matrix."""
    board: tuple[int, int] = BOARD
    """Inner corners (columns, rows)."""
    square_size: float = 1.0
    """Board square side in the unit of the extrinsics (e.g. mm)."""

    @property
    def rgb_size(self) -> tuple[int, int]:
        """RGB (and aligned frame) size ``(width, height)``."""
        return self.rgb.size

    @property
    def event_size(self) -> tuple[int, int]:
        """Event sensor size ``(width, height)``."""
        return self.event.size

    def warp_points(self, points: npt.ArrayLike) -> F64:
        """Maps (N, 2) event pixels to RGB pixels with :attr:`event_to_rgb_warp`."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return np.asarray(p @ self.event_to_rgb_warp[:, :2].T + self.event_to_rgb_warp[:, 2])

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (``docs/calibration.md``)."""
        return {
            "schema": "fresh.calibration",
            "version": SCHEMA_VERSION,
            "board": {"inner_corners": list(self.board), "square_size": self.square_size},
            "rgb": self.rgb.to_dict(),
            "event": self.event.to_dict(),
            "event_to_rgb_warp": self.event_to_rgb_warp.tolist(),
            "warp_model": self.warp_model,
            "warp_rms_px": self.warp_rms_px,
            "K": self.K.tolist(),
            "rgb_size": list(self.rgb_size),
            "event_size": list(self.event_size),
        }

    def save(self, path: PathLike) -> None:
        """Writes the JSON file."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")


def load(path: PathLike) -> Calibration:
    """Reads a calibration JSON file written by :meth:`Calibration.save`."""
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise CalibrationError(f"{p}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{p}: not JSON ({e})") from None
    if not isinstance(d, dict) or d.get("schema") != "fresh.calibration":
        raise CalibrationError(f"{p}: not a fresh.calibration document")
    if int(d.get("version", 0)) > SCHEMA_VERSION:
        raise CalibrationError(f"{p}: schema version {d.get('version')} is newer than this fresh")
    warp = np.asarray(d.get("event_to_rgb_warp"), dtype=np.float64)
    if warp.shape != (2, 3) or not np.isfinite(warp).all():
        raise CalibrationError(f"{p}: event_to_rgb_warp must be a finite 2×3 matrix")
    model = d.get("warp_model", "affine")
    if model not in ("scale_translation", "affine"):
        raise CalibrationError(f"{p}: unknown warp_model {model!r}")
    board = d.get("board", {})
    return Calibration(
        rgb=CameraCalibration.from_dict(d.get("rgb"), f"{p}: rgb"),
        event=CameraCalibration.from_dict(d.get("event"), f"{p}: event"),
        event_to_rgb_warp=warp,
        warp_model=model,
        warp_rms_px=float(d.get("warp_rms_px", float("nan"))),
        K=np.asarray(d["K"], dtype=np.float64),
        board=tuple(board.get("inner_corners", BOARD)),  # type: ignore[arg-type]
        square_size=float(board.get("square_size", 1.0)),
    )


def _gray(image: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        lo, hi = float(img.min()), float(img.max())
        img = ((img - lo) * (255.0 / (hi - lo if hi > lo else 1.0))).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def find_corners(image: npt.ArrayLike, board: tuple[int, int] = BOARD) -> F64 | None:
    """Finds the board's inner corners with sub-pixel refinement.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) array
        Grey or RGB image (any dtype; non-uint8 is rescaled to 0..255).
    board : (columns, rows)
        Inner corners.

    Returns
    -------
    (columns·rows, 2) float64 pixel coordinates, row by row, or None if not found.
    """
    import cv2

    g = _gray(image)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(g, board, flags=flags)
    if not ok or corners is None:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(g, corners, (5, 5), (-1, -1), crit)
    return np.asarray(corners, dtype=np.float64).reshape(-1, 2)


def _object_points(board: tuple[int, int], square_size: float) -> npt.NDArray[np.float32]:
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
    return np.hstack([grid * square_size, np.zeros((cols * rows, 1), np.float32)])


def calibrate_camera(
    corners: Sequence[F64],
    size: tuple[int, int],
    board: tuple[int, int] = BOARD,
    square_size: float = 1.0,
    flags: int = 0,
) -> CameraCalibration:
    """``cv2.calibrateCamera`` over the corners of several views.

    Parameters
    ----------
    corners : sequence of (N, 2) arrays
        Corners of each view (:func:`find_corners`), at least 3 views.
    size : (width, height)
        Image size in pixels.
    flags : int
        ``cv2.calibrateCamera`` flags (e.g. ``cv2.CALIB_FIX_K3``).
    """
    import cv2

    if len(corners) < 3:
        raise CalibrationError(f"need at least 3 board views, got {len(corners)}")
    obj = _object_points(board, square_size)
    img_pts = [np.asarray(c, np.float32).reshape(-1, 1, 2) for c in corners]
    rms, K, dist, _, _ = cv2.calibrateCamera(
        [obj] * len(img_pts), img_pts, size, None, None, flags=flags
    )
    return CameraCalibration(
        np.asarray(K, np.float64),
        np.asarray(dist, np.float64).ravel(),
        size,
        float(rms),
        len(corners),
    )


def undistort_points(points: npt.ArrayLike, camera: CameraCalibration) -> F64:
    """Undistorts (N, 2) pixels of ``camera``, keeping its camera matrix (``P = K``)."""
    import cv2

    p = np.asarray(points, np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(p, camera.K, camera.dist, P=camera.K)
    return np.asarray(out, np.float64).reshape(-1, 2)


def fit_warp(
    src: npt.ArrayLike, dst: npt.ArrayLike, model: WarpModel = "scale_translation"
) -> tuple[F64, float]:
    """Least-squares 2D map of ``src`` (event) pixels onto ``dst`` (RGB) pixels.

    ``"scale_translation"`` solves ``x' = sx·x + tx`` and ``y' = sy·y + ty`` (the
    paper's alignment); ``"affine"`` the six entries of a 2×3 matrix.

    Returns
    -------
    warp : (2, 3) float64
    rms_px : float
        RMS residual in pixels.
    """
    s = np.asarray(src, np.float64).reshape(-1, 2)
    d = np.asarray(dst, np.float64).reshape(-1, 2)
    if s.shape != d.shape or len(s) < 3:
        raise FreshValueError(f"need ≥ 3 matched points, got {s.shape} and {d.shape}")
    one = np.ones(len(s))
    if model == "scale_translation":
        ax = np.linalg.lstsq(np.column_stack([s[:, 0], one]), d[:, 0], rcond=None)[0]
        ay = np.linalg.lstsq(np.column_stack([s[:, 1], one]), d[:, 1], rcond=None)[0]
        warp = np.array([[ax[0], 0.0, ax[1]], [0.0, ay[0], ay[1]]])
    elif model == "affine":
        A = np.column_stack([s, one])
        warp = np.linalg.lstsq(A, d, rcond=None)[0].T
    else:
        raise FreshValueError(f"model: expected scale_translation or affine, got {model!r}")
    res = s @ warp[:, :2].T + warp[:, 2] - d
    return np.asarray(warp, np.float64), float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


def event_frame_from_events(
    events: npt.ArrayLike, width: int, height: int, t0_us: int, window_us: int
) -> npt.NDArray[np.uint8]:
    """An 8-bit image of a flickering board from the events of one window.

    Counts the events of ``[t0_us, t0_us + window_us)`` per pixel with
    :func:`fresh.events.frames` (mode ``"count"``, both polarities) and scales the 99th
    percentile of the non-zero counts to 255: flickering (white) squares come out bright,
    static (black) squares dark.
    """
    from fresh import events as fev

    f = fev.frames(
        events, width=width, height=height, mode="count", t0_us=t0_us, window_us=window_us, count=1
    )
    counts = np.asarray(f.frames[0], np.float64)
    nz = counts[counts > 0]
    top = float(np.percentile(nz, 99)) if nz.size else 1.0
    return np.asarray(np.clip(counts * (255.0 / max(top, 1.0)), 0, 255), dtype=np.uint8)


def calibrate(
    rgb_images: Sequence[npt.ArrayLike],
    event_images: Sequence[npt.ArrayLike],
    *,
    board: tuple[int, int] = BOARD,
    square_size: float = 1.0,
    pair_index: int | None = None,
    model: WarpModel = "scale_translation",
    flags: int = 0,
) -> Calibration:
    """Calibrates both cameras and fits the event → RGB warp.

    Parameters
    ----------
    rgb_images, event_images : sequences of images
        Board views of each sensor (need not be paired, except ``pair_index``).
    pair_index : int, optional
        Index of the simultaneous view pair whose undistorted corners fit the warp
        (default: the first index where the board is found in both).
    model : {"scale_translation", "affine"}
        Warp model (:func:`fit_warp`).
    flags : int
        ``cv2.calibrateCamera`` flags for both sensors.
    """
    rgb_c = [find_corners(im, board) for im in rgb_images]
    ev_c = [find_corners(im, board) for im in event_images]
    ok_rgb = [c for c in rgb_c if c is not None]
    ok_ev = [c for c in ev_c if c is not None]
    if not ok_rgb or not ok_ev:
        raise CalibrationError(
            f"board {board[0]}×{board[1]} found in {len(ok_rgb)} RGB and {len(ok_ev)} event views"
        )

    def size_of(im: npt.ArrayLike) -> tuple[int, int]:
        a = np.asarray(im)
        return int(a.shape[1]), int(a.shape[0])

    rgb = calibrate_camera(ok_rgb, size_of(rgb_images[0]), board, square_size, flags)
    ev = calibrate_camera(ok_ev, size_of(event_images[0]), board, square_size, flags)
    if pair_index is None:
        pair_index = next(
            (
                i
                for i, (a, b) in enumerate(zip(rgb_c, ev_c, strict=False))
                if a is not None and b is not None
            ),
            None,
        )
        if pair_index is None:
            raise CalibrationError("no view has the board in both the RGB and the event image")
    a, b = rgb_c[pair_index], ev_c[pair_index]
    if a is None or b is None:
        raise CalibrationError(f"view {pair_index}: the board is not found in both images")
    warp, rms = fit_warp(undistort_points(b, ev), undistort_points(a, rgb), model)
    return Calibration(rgb, ev, warp, model, rms, rgb.K.copy(), board, square_size)
