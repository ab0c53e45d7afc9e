"""The FRESH dataset: label files, period metadata, sequence folders and a checker.

Layout of one sequence (real or synthetic)::

    <sequence>/
        frames/00000_rgb.png, 00000_event.png, ...   800×720, 5-digit frame numbers
        test.json                                     labels (synthetic: also train.json)
        periods.json                                  optional, this project's format (below)
        timestamps.txt                                optional, "name, ts" per frame
        events/events.txt                             optional, full event stream

Label schema (``test.json`` / ``train.json``), as written by the dataset's authors:

- ``landmarks_3d``: N×3 landmark positions in the model frame, millimetres;
- ``wireframe_points``: M×3 CAD wireframe vertices (model frame, millimetres);
- ``wireframe_faces``: list of closed polygons, each a list of indices into
  ``wireframe_points``;
- ``intrinsics``: 3×3 camera matrix K of the aligned frames (pixels), shared by both
  modalities, zero distortion;
- ``annotations``: one object per frame with ``filename_rgb``, ``filename_event``,
  ``pose`` (4×4 row-major camera_from_model [R | t], t in millimetres; a flat list of
  16 numbers is accepted on reading), ``keypoints`` (N×2 pixels, the projections
  x ≃ K(R·X + t) of ``landmarks_3d``) and ``bbox`` ([x1, y1, x2, y2] integer pixels,
  the keypoint box grown by 10 % of its width and height on each side, see
  :func:`bbox_from_keypoints`).

Periods schema (``periods.json``, this project's own format; the paper's metadata for
the Ψ subsets is not public)::

    {
      "harsh_lighting": [[first, last], ...],
      "low_motion": [[first, last], ...]
    }

Both keys are optional (missing means no period); ``first`` and ``last`` are inclusive,
0-based frame indices, i.e. positions in the label file's ``annotations`` list (for the
real sequences these equal the ``NNNNN`` frame numbers). The Ψ frames of the paper are
the union of both kinds (:meth:`Periods.psi_mask`).

Units: the authors' files are in millimetres and say nothing of it. A label file may
carry a top-level ``"unit": "mm"`` or ``"m"``; :func:`read_labels` (``unit=``) and
:class:`Sequence` (``labels_unit=``) take it as an argument too. Labels in metres are
converted on reading (translations, ``landmarks_3d``, ``wireframe_points`` × 1000), so
that everything downstream, the 10 mm threshold of the paper's Ω included, is in
millimetres.

``write_labels`` writes ``json.dumps(obj, indent=2)`` without a trailing newline: the
formatting of the authors' files. Their files use CRLF line endings; ``write_labels``
writes LF by default and CRLF with ``newline="\\r\\n"``, which reproduces a label
file they wrote byte for byte.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple, Union

import numpy as np
import numpy.typing as npt

from fresh.exceptions import DatasetError, FreshValueError

__all__ = [
    "DEFAULT_IMAGE_SIZE",
    "FILENAME_EVENT_RE",
    "FILENAME_RGB_RE",
    "CheckReport",
    "FramePaths",
    "LabelFormatError",
    "Labels",
    "Periods",
    "Problem",
    "Sequence",
    "bbox_from_keypoints",
    "check",
    "load_overrides",
    "open_sequence",
    "project",
    "read_labels",
    "read_periods",
    "read_timestamps",
    "write_labels",
    "write_periods",
]

PathLike = Union[str, "os.PathLike[str]"]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Rounding = Literal["floor", "trunc", "round"]
PeriodKind = Literal["harsh_lighting", "low_motion", "psi"]

#: Size (width, height) of the aligned frames of the real sequences, pixels.
DEFAULT_IMAGE_SIZE: tuple[int, int] = (800, 720)
#: File name of an RGB frame: 5-digit frame number, ``_rgb.png``.
FILENAME_RGB_RE = re.compile(r"^(\d{5})_rgb\.png$")
#: File name of an event frame: 5-digit frame number, ``_event.png``.
FILENAME_EVENT_RE = re.compile(r"^(\d{5})_event\.png$")

_PERIOD_KINDS = ("harsh_lighting", "low_motion")


class LabelFormatError(DatasetError):
    """A label file does not follow the schema.

    Attributes
    ----------
    file : str
        The label file.
    index : int or None
        The annotation index (0-based frame index), ``None`` for a top-level key.
    key : str
        The offending key.
    """

    def __init__(self, file: PathLike, index: int | None, key: str, message: str) -> None:
        self.file = str(file)
        self.index = index
        self.key = key
        where = f"annotation {index}, key {key!r}" if index is not None else f"key {key!r}"
        super().__init__(f"{self.file}: {where}: {message}")


# --------------------------------------------------------------------------- labels


def _as_f64(value: Any, shape: tuple[int | None, ...], what: str) -> F64:
    """``value`` as a float64 array of ``shape`` (``None``: any length); raises ValueError."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: not an array of numbers ({e})") from None
    if arr.ndim != len(shape) or any(
        s is not None and s != n for s, n in zip(shape, arr.shape, strict=False)
    ):
        want = "×".join("N" if s is None else str(s) for s in shape)
        raise ValueError(f"{what}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: contains non-finite values")
    return arr


@dataclass(eq=False)
class Labels:
    """The content of one label file (``test.json`` / ``train.json``).

    Attributes
    ----------
    landmarks_3d : (N, 3) float64
        Landmarks in the model frame, millimetres.
    wireframe_points : (M, 3) float64
        CAD wireframe vertices in the model frame, millimetres.
    wireframe_faces : list of (k,) int64
        Closed polygons, indices into ``wireframe_points``.
    K : (3, 3) float64
        Camera matrix of the aligned frames, pixels.
    filenames_rgb, filenames_event : list of str
        Per-frame image names, relative to the sequence's ``frames/`` folder.
    camera_from_model : (F, 4, 4) float64
        Per-frame pose [R | t; 0 0 0 1], t in millimetres.
    keypoints : (F, N, 2) float64
        Per-frame landmark projections, pixels.
    bbox : (F, 4) int64 (float64 if the file stores non-integers)
        Per-frame box [x1, y1, x2, y2], pixels.
    source : Path or None
        The file the labels were read from (not part of equality).
    """

    landmarks_3d: F64
    wireframe_points: F64
    wireframe_faces: list[I64]
    K: F64
    filenames_rgb: list[str]
    filenames_event: list[str]
    camera_from_model: F64
    keypoints: F64
    bbox: I64 | F64
    source: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        f = len(self.filenames_rgb)
        n = np.shape(self.landmarks_3d)[0] if np.ndim(self.landmarks_3d) == 2 else -1
        try:
            self.landmarks_3d = _as_f64(self.landmarks_3d, (None, 3), "landmarks_3d")
            self.wireframe_points = _as_f64(self.wireframe_points, (None, 3), "wireframe_points")
            self.K = _as_f64(self.K, (3, 3), "K")
            self.camera_from_model = _as_f64(self.camera_from_model, (f, 4, 4), "camera_from_model")
            self.keypoints = _as_f64(self.keypoints, (f, n, 2), "keypoints")
            bbox = np.asarray(self.bbox)
            if bbox.shape != (f, 4):
                raise ValueError(f"bbox: expected shape {f}×4, got {bbox.shape}")
            self.bbox = (
                bbox.astype(np.int64)
                if np.issubdtype(bbox.dtype, np.integer)
                else _as_f64(bbox, (f, 4), "bbox")
            )
        except ValueError as e:
            raise FreshValueError(str(e)) from None
        if len(self.filenames_event) != f:
            raise FreshValueError(
                f"filenames_event: {len(self.filenames_event)} names for {f} frames"
            )
        self.wireframe_faces = [
            np.asarray(p, dtype=np.int64).reshape(-1) for p in self.wireframe_faces
        ]
        self.filenames_rgb = [str(s) for s in self.filenames_rgb]
        self.filenames_event = [str(s) for s in self.filenames_event]

    # ---- derived quantities
    @property
    def num_frames(self) -> int:
        """Number of frames (annotations), F."""
        return len(self.filenames_rgb)

    @property
    def num_landmarks(self) -> int:
        """Number of landmarks, N."""
        return int(self.landmarks_3d.shape[0])

    @property
    def rotation(self) -> F64:
        """(F, 3, 3) rotations R of camera_from_model (a view, not a copy)."""
        return self.camera_from_model[:, :3, :3]

    @property
    def translation(self) -> F64:
        """(F, 3) translations t of camera_from_model, millimetres (a view)."""
        return self.camera_from_model[:, :3, 3]

    def quaternions(self) -> F64:
        """(F, 4) unit quaternions of :attr:`rotation`, scalar first (w, x, y, z), w ≥ 0.

        The rotation matrices are used as stored (float32 precision in the released
        files); the result is normalised.
        """
        return rotation_to_quaternion(self.rotation)

    # ---- equality and conversion
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Labels):
            return NotImplemented
        return (
            np.array_equal(self.landmarks_3d, other.landmarks_3d)
            and np.array_equal(self.wireframe_points, other.wireframe_points)
            and len(self.wireframe_faces) == len(other.wireframe_faces)
            and all(
                np.array_equal(a, b)
                for a, b in zip(self.wireframe_faces, other.wireframe_faces, strict=True)
            )
            and np.array_equal(self.K, other.K)
            and self.filenames_rgb == other.filenames_rgb
            and self.filenames_event == other.filenames_event
            and np.array_equal(self.camera_from_model, other.camera_from_model)
            and np.array_equal(self.keypoints, other.keypoints)
            and np.array_equal(self.bbox, other.bbox)
        )

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """The labels as the JSON object of the label schema (nested lists, 4×4 poses)."""
        return {
            "landmarks_3d": self.landmarks_3d.tolist(),
            "wireframe_points": self.wireframe_points.tolist(),
            "wireframe_faces": [p.tolist() for p in self.wireframe_faces],
            "intrinsics": self.K.tolist(),
            "annotations": [
                {
                    "filename_rgb": self.filenames_rgb[i],
                    "filename_event": self.filenames_event[i],
                    "pose": self.camera_from_model[i].tolist(),
                    "keypoints": self.keypoints[i].tolist(),
                    "bbox": self.bbox[i].tolist(),
                }
                for i in range(self.num_frames)
            ],
        }

    @classmethod
    def from_dict(cls, obj: Any, source: PathLike = "<labels>", unit: LabelUnit = "auto") -> Labels:
        """Labels from a parsed label JSON object; errors name ``source``, index and key.
        ``unit``: the length unit of the object (``"auto"``: its ``"unit"`` field, else
        millimetres); metres are converted to millimetres."""
        src = str(source)
        if not isinstance(obj, dict):
            raise LabelFormatError(src, None, "<root>", "the top level is not a JSON object")
        scale = _unit_scale(obj.get("unit"), unit, src)
        for key in (
            "landmarks_3d",
            "wireframe_points",
            "wireframe_faces",
            "intrinsics",
            "annotations",
        ):
            if key not in obj:
                raise LabelFormatError(src, None, key, "missing")

        def top(key: str, shape: tuple[int | None, ...]) -> F64:
            try:
                return _as_f64(obj[key], shape, key)
            except ValueError as e:
                raise LabelFormatError(src, None, key, str(e).split(": ", 1)[1]) from None

        landmarks = top("landmarks_3d", (None, 3))
        wire = top("wireframe_points", (None, 3))
        K = top("intrinsics", (3, 3))
        faces_raw = obj["wireframe_faces"]
        if not isinstance(faces_raw, list):
            raise LabelFormatError(src, None, "wireframe_faces", "not a list")
        faces: list[I64] = []
        for j, poly in enumerate(faces_raw):
            if not isinstance(poly, list) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in poly
            ):
                raise LabelFormatError(
                    src, None, "wireframe_faces", f"polygon {j} is not a list of integers"
                )
            arr = np.asarray(poly, dtype=np.int64).reshape(-1)
            if arr.size and (arr.min() < 0 or arr.max() >= len(wire)):
                raise LabelFormatError(
                    src,
                    None,
                    "wireframe_faces",
                    f"polygon {j} indexes outside the {len(wire)} wireframe points",
                )
            faces.append(arr)

        anns = obj["annotations"]
        if not isinstance(anns, list):
            raise LabelFormatError(src, None, "annotations", "not a list")
        n = len(landmarks)
        f = len(anns)
        poses = np.empty((f, 4, 4), dtype=np.float64)
        kps = np.empty((f, n, 2), dtype=np.float64)
        boxes: list[list[Any]] = []
        names_rgb: list[str] = []
        names_ev: list[str] = []
        all_int = True
        for i, a in enumerate(anns):
            if not isinstance(a, dict):
                raise LabelFormatError(src, i, "<annotation>", "not a JSON object")
            for key in ("filename_rgb", "filename_event", "pose", "keypoints", "bbox"):
                if key not in a:
                    raise LabelFormatError(src, i, key, "missing")
            for key, out in (("filename_rgb", names_rgb), ("filename_event", names_ev)):
                if not isinstance(a[key], str):
                    raise LabelFormatError(src, i, key, "not a string")
                out.append(a[key])
            try:
                p = np.asarray(a["pose"], dtype=np.float64)
            except (TypeError, ValueError):
                raise LabelFormatError(src, i, "pose", "not an array of numbers") from None
            if p.shape == (16,):
                p = p.reshape(4, 4)
            if p.shape != (4, 4):
                raise LabelFormatError(
                    src, i, "pose", f"expected 4×4 or a flat list of 16, got shape {p.shape}"
                )
            if not np.all(np.isfinite(p)):
                raise LabelFormatError(src, i, "pose", "contains non-finite values")
            poses[i] = p
            try:
                kps[i] = _as_f64(a["keypoints"], (n, 2), "keypoints")
            except ValueError as e:
                msg = str(e).split(": ", 1)[1]
                raise LabelFormatError(src, i, "keypoints", f"{msg} ({n} landmarks)") from None
            b = a["bbox"]
            if not (
                isinstance(b, list)
                and len(b) == 4
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in b)
                and all(math.isfinite(v) for v in b)
            ):
                raise LabelFormatError(src, i, "bbox", "expected 4 finite numbers [x1, y1, x2, y2]")
            all_int = all_int and all(isinstance(v, int) for v in b)
            boxes.append(b)
        bbox: I64 | F64 = (
            np.asarray(boxes, dtype=np.int64).reshape(f, 4)
            if all_int
            else np.asarray(boxes, dtype=np.float64).reshape(f, 4)
        )
        if scale != 1.0:
            landmarks = landmarks * scale
            wire = wire * scale
            poses[:, :3, 3] *= scale
        return cls(
            landmarks_3d=landmarks,
            wireframe_points=wire,
            wireframe_faces=faces,
            K=K,
            filenames_rgb=names_rgb,
            filenames_event=names_ev,
            camera_from_model=poses,
            keypoints=kps,
            bbox=bbox,
            source=Path(src) if src != "<labels>" else None,
        )


LabelUnit = Literal["auto", "mm", "m"]
_UNITS = {"mm": 1.0, "m": 1000.0}


def _unit_scale(field: Any, unit: str, src: str) -> float:
    """The factor to millimetres of a label file with ``"unit": field`` read as ``unit``."""
    if field is not None and field not in _UNITS:
        raise LabelFormatError(src, None, "unit", f"{field!r}, expected 'mm' or 'm'")
    if unit == "auto":
        return _UNITS[field or "mm"]
    if unit not in _UNITS:
        raise FreshValueError(f"unit: {unit!r}, expected 'auto', 'mm' or 'm'")
    if field is not None and field != unit:
        raise LabelFormatError(
            src, None, "unit", f"the file says {field!r} but {unit!r} was asked for"
        )
    return _UNITS[unit]


def read_labels(path: PathLike, unit: LabelUnit = "auto") -> Labels:
    """Reads a label file (``test.json`` / ``train.json``).

    Parameters
    ----------
    path : str or path-like
        The label file.
    unit : {"auto", "mm", "m"}
        Length unit of the file (``"auto"``: its ``"unit"`` field, else millimetres, the
        authors' unit). Labels in metres are converted to millimetres.

    Returns
    -------
    Labels

    Raises
    ------
    LabelFormatError
        (a :class:`~fresh.exceptions.DatasetError`) naming the file, the annotation
        index and the key when the file does not follow the schema;
    DatasetError
        when the file cannot be read or is not JSON.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise DatasetError(f"{p}: cannot read the label file ({e.strerror or e})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise DatasetError(f"{p}: not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    return Labels.from_dict(obj, p, unit)


def write_labels(labels: Labels, path: PathLike, newline: Literal["\n", "\r\n"] = "\n") -> None:
    """Writes ``labels`` in the label schema, formatted as the authors' files.

    The text is ``json.dumps(labels.to_dict(), indent=2)`` with no trailing newline;
    floats are written with Python's shortest round-trip repr, so
    ``read_labels(path) == labels``. Poses are always written as nested 4×4 lists.

    Parameters
    ----------
    labels : Labels
    path : str or path-like
    newline : {"\\n", "\\r\\n"}
        Line ending. The authors' released files use ``"\\r\\n"`` (written on
        Windows): with it, the real ``satty-4-far/test.json`` is reproduced byte for
        byte. The default ``"\\n"`` gives the same text with Unix line endings.
    """
    if newline not in ("\n", "\r\n"):
        raise FreshValueError(f"newline: expected '\\n' or '\\r\\n', got {newline!r}")
    text = json.dumps(labels.to_dict(), indent=2)
    with open(path, "w", encoding="utf-8", newline=newline) as fh:
        fh.write(text)


# --------------------------------------------------------------------------- geometry


def rotation_to_quaternion(R: npt.ArrayLike) -> F64:
    """Unit quaternions (w, x, y, z), scalar first with w ≥ 0, of rotation matrices.

    Parameters
    ----------
    R : (..., 3, 3) array_like
        Rotation matrices (near-orthonormal input is tolerated).

    Returns
    -------
    (..., 4) float64
    """
    m = np.asarray(R, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise FreshValueError(f"expected (..., 3, 3) rotations, got shape {m.shape}")
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Shepperd's method: pick the numerically largest of 4w², 4x², 4y², 4z².
    cand = np.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
        axis=-1,
    )
    k = np.argmax(cand, axis=-1)
    q = np.empty((*m.shape[:-2], 4), dtype=np.float64)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], axis=-1)[..., 0], 1e-300))
    d21 = m[..., 2, 1] - m[..., 1, 2]
    d02 = m[..., 0, 2] - m[..., 2, 0]
    d10 = m[..., 1, 0] - m[..., 0, 1]
    s01 = m[..., 0, 1] + m[..., 1, 0]
    s02 = m[..., 0, 2] + m[..., 2, 0]
    s12 = m[..., 1, 2] + m[..., 2, 1]
    rows = [
        np.stack([s, d21 / s, d02 / s, d10 / s], axis=-1),
        np.stack([d21 / s, s, s01 / s, s02 / s], axis=-1),
        np.stack([d02 / s, s01 / s, s, s12 / s], axis=-1),
        np.stack([d10 / s, s02 / s, s12 / s, s], axis=-1),
    ]
    for j, r in enumerate(rows):
        sel = k == j
        q[sel] = r[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def project(points_3d: npt.ArrayLike, camera_from_model: npt.ArrayLike, K: npt.ArrayLike) -> F64:
    """Pinhole projection x ≃ K(R·X + t), zero distortion.

    Parameters
    ----------
    points_3d : (N, 3) array_like
        Points in the model frame, millimetres (any unit consistent with t).
    camera_from_model : (4, 4), (3, 4) or (F, 4, 4) / (F, 3, 4) array_like
        Pose(s) [R | t].
    K : (3, 3) array_like
        Camera matrix, pixels.

    Returns
    -------
    (N, 2) or (F, N, 2) float64
        Pixel coordinates (points behind the camera are projected all the same).
    """
    X = np.asarray(points_3d, dtype=np.float64)
    T = np.asarray(camera_from_model, dtype=np.float64)
    Km = np.asarray(K, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise FreshValueError(f"points_3d: expected N×3, got shape {X.shape}")
    if Km.shape != (3, 3):
        raise FreshValueError(f"K: expected 3×3, got shape {Km.shape}")
    if T.ndim not in (2, 3) or T.shape[-1] != 4 or T.shape[-2] not in (3, 4):
        raise FreshValueError(f"camera_from_model: expected (F,)4×4 or 3×4, got {T.shape}")
    cam = np.einsum("...ij,nj->...ni", T[..., :3, :3], X) + T[..., None, :3, 3]
    pix = np.einsum("ij,...nj->...ni", Km, cam)
    out: F64 = pix[..., :2] / pix[..., 2:3]
    return out


def _grown_box(kp: F64, grow: float) -> F64:
    lo = kp.min(axis=-2)
    hi = kp.max(axis=-2)
    pad = grow * (hi - lo)
    out: F64 = np.concatenate([lo - pad, hi + pad], axis=-1)
    return out


def bbox_from_keypoints(kp: npt.ArrayLike, grow: float = 0.1, rounding: Rounding = "floor") -> I64:
    """The FRESH box: the keypoint box grown by ``grow`` × its width/height on each side.

    With w = max x − min x and h = max y − min y the box is
    [min x − grow·w, min y − grow·h, max x + grow·w, max y + grow·h], each coordinate
    rounded by ``rounding``.

    Rounding: on the real ``satty-4-far/test.json`` (273 frames) ``"floor"`` (and
    ``"trunc"``, identical there since every coordinate is positive) reproduces 273 of
    273 boxes exactly, all four coordinates; ``"round"`` reproduces 13 of 273 (4.8 %)
    and ceiling none. The two differ only for negative coordinates (a box leaving the
    image on the left or top), which no public file shows; ``"floor"`` is the default.
    Boxes are not clipped to the image.

    Parameters
    ----------
    kp : (N, 2) or (F, N, 2) array_like
        Keypoints, pixels.
    grow : float
        Growth per side as a fraction of the width and height (the dataset's 10 %).
    rounding : {"floor", "trunc", "round"}
        Conversion of each coordinate to an integer pixel.

    Returns
    -------
    (4,) or (F, 4) int64
        [x1, y1, x2, y2], pixels.
    """
    k = np.asarray(kp, dtype=np.float64)
    if k.ndim not in (2, 3) or k.shape[-1] != 2 or k.shape[-2] == 0:
        raise FreshValueError(f"kp: expected (F,)N×2 with N ≥ 1, got shape {k.shape}")
    box = _grown_box(k, grow)
    if rounding == "floor":
        r = np.floor(box)
    elif rounding == "trunc":
        r = np.trunc(box)
    elif rounding == "round":
        r = np.round(box)
    else:
        raise FreshValueError(f"rounding: expected floor, trunc or round, got {rounding!r}")
    return r.astype(np.int64)


# --------------------------------------------------------------------------- periods


@dataclass
class Periods:
    """Frame ranges of the harsh-lighting and low-motion periods (the paper's Ψ).

    Attributes
    ----------
    harsh_lighting, low_motion : list of (first, last)
        Inclusive, 0-based frame index ranges.
    """

    harsh_lighting: list[tuple[int, int]] = field(default_factory=list)
    low_motion: list[tuple[int, int]] = field(default_factory=list)

    def ranges(self, kind: str) -> list[tuple[int, int]]:
        """The ranges of ``kind`` ("harsh_lighting" or "low_motion")."""
        if kind == "harsh_lighting":
            return self.harsh_lighting
        if kind == "low_motion":
            return self.low_motion
        raise FreshValueError(f"kind: expected harsh_lighting or low_motion, got {kind!r}")

    def mask(self, kind: PeriodKind, num_frames: int) -> npt.NDArray[np.bool_]:
        """(num_frames,) bool, True on the frames of ``kind`` ("psi": both kinds).

        Ranges reaching past the sequence are clipped (:func:`check` reports them).
        """
        if num_frames < 0:
            raise FreshValueError(f"num_frames: must be ≥ 0, got {num_frames}")
        out = np.zeros(num_frames, dtype=bool)
        kinds = _PERIOD_KINDS if kind == "psi" else (kind,)
        for k in kinds:
            for first, last in self.ranges(k):
                out[max(first, 0) : max(last + 1, 0)] = True
        return out

    def psi_mask(self, num_frames: int) -> npt.NDArray[np.bool_]:
        """(num_frames,) bool: the Ψ frames, the union of both kinds."""
        return self.mask("psi", num_frames)

    def is_empty(self) -> bool:
        """True when no period of either kind is given."""
        return not self.harsh_lighting and not self.low_motion


def read_periods(path: PathLike) -> Periods:
    """Reads a ``periods.json`` (schema in the module docstring).

    Raises
    ------
    DatasetError
        naming the file and the key for unknown keys, ranges that are not two integers,
        negative indices or first > last.
    """
    p = Path(path)
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise DatasetError(f"{p}: cannot read the periods file ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise DatasetError(f"{p}: not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{p}: the top level is not a JSON object")
    unknown = sorted(set(obj) - set(_PERIOD_KINDS))
    if unknown:
        raise DatasetError(f"{p}: unknown key(s) {unknown}; expected {list(_PERIOD_KINDS)}")
    out = Periods()
    for kind in _PERIOD_KINDS:
        raw = obj.get(kind, [])
        if not isinstance(raw, list):
            raise DatasetError(f"{p}: key {kind!r}: not a list of [first, last] ranges")
        for j, r in enumerate(raw):
            if not (
                isinstance(r, list)
                and len(r) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in r)
            ):
                raise DatasetError(f"{p}: key {kind!r}, range {j}: expected [first, last] integers")
            first, last = r
            if first < 0 or last < first:
                raise DatasetError(
                    f"{p}: key {kind!r}, range {j}: [{first}, {last}] needs 0 ≤ first ≤ last"
                )
            out.ranges(kind).append((first, last))
    return out


def write_periods(periods: Periods, path: PathLike) -> None:
    """Writes ``periods`` as ``periods.json``: one key per line, ranges inline, newline-terminated."""
    lines = []
    for kind in _PERIOD_KINDS:
        rs = ", ".join(f"[{a}, {b}]" for a, b in periods.ranges(kind))
        lines.append(f'  "{kind}": [{rs}]')
    Path(path).write_text("{\n" + ",\n".join(lines) + "\n}\n", encoding="utf-8")


# --------------------------------------------------------------------------- timestamps

_TS_UNITS = {"s": 1e6, "ms": 1e3, "us": 1.0, "ns": 1e-3}


def _detect_unit(values: F64, texts: list[str]) -> str:
    """Guesses s / ms / µs / ns assuming a frame rate between 1 Hz and 1 kHz."""
    if len(values) >= 2:
        steps = np.diff(values)
        steps = steps[steps > 0]
        if steps.size:
            step = float(np.median(steps))
            if step <= 1.0:
                return "s"
            if step <= 1e3:
                return "ms"
            if step <= 1e6:
                return "us"
            return "ns"
    # One frame (or no increase): fractional notation means seconds.
    return "s" if any(("." in t or "e" in t.lower()) for t in texts) else "us"


def read_timestamps(
    path: PathLike, unit: Literal["auto", "s", "ms", "us", "ns"] = "auto"
) -> tuple[list[str], I64]:
    """Reads a ``timestamps.txt``: one ``name, ts`` pair per line.

    The file's unit is not documented anywhere. With ``unit="auto"`` it is inferred
    from the median step between consecutive timestamps, assuming a frame rate between
    1 Hz and 1 kHz: step ≤ 1 → seconds, ≤ 10³ → milliseconds, ≤ 10⁶ → microseconds,
    else nanoseconds (a single line: seconds if written with a decimal point or
    exponent, else microseconds). Blank lines, ``#`` comments and a non-numeric header
    line are skipped; the separator is a comma (whitespace also accepted).

    Returns
    -------
    names : list of str
        The first column, as written.
    t_us : (F,) int64
        The timestamps in microseconds (rounded to the nearest µs).
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise DatasetError(f"{p}: cannot read the timestamps ({e.strerror or e})") from None
    names: list[str] = []
    texts: list[str] = []
    vals: list[float] = []
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [x.strip() for x in (s.split(",") if "," in s else s.split())]
        if len(parts) != 2:
            raise DatasetError(f"{p}: line {lineno}: expected 'name, ts', got {line!r}")
        try:
            v = float(parts[1])
        except ValueError:
            if not vals and not names:  # a header line
                continue
            raise DatasetError(
                f"{p}: line {lineno}: timestamp {parts[1]!r} is not a number"
            ) from None
        if not math.isfinite(v):
            raise DatasetError(f"{p}: line {lineno}: timestamp {parts[1]!r} is not finite")
        names.append(parts[0])
        texts.append(parts[1])
        vals.append(v)
    arr = np.asarray(vals, dtype=np.float64)
    u = _detect_unit(arr, texts) if unit == "auto" else unit
    if u not in _TS_UNITS:
        raise FreshValueError(f"unit: expected auto, s, ms, us or ns, got {unit!r}")
    return names, np.round(arr * _TS_UNITS[u]).astype(np.int64)


# --------------------------------------------------------------------------- sequences


class FramePaths(NamedTuple):
    """The two image files of one frame."""

    rgb: Path
    event: Path


def load_overrides(directory: PathLike, split: str = "test") -> dict[str, Path]:
    """Label overrides found under ``directory``: ``<directory>/<sequence>/<split>.json``.

    Returns
    -------
    dict
        Sequence name (e.g. ``"satty-4-far"``) → override label file.
    """
    d = Path(directory)
    if not d.is_dir():
        raise DatasetError(f"{d}: the overrides directory does not exist")
    return {
        sub.name: sub / f"{split}.json"
        for sub in sorted(d.iterdir())
        if sub.is_dir() and (sub / f"{split}.json").is_file()
    }


class Sequence:
    """One sequence folder, read lazily.

    Parameters
    ----------
    path : str or path-like
        The sequence folder (``frames/``, ``test.json``, ...).
    labels_override : path-like or Labels, optional
        Labels to use instead of the folder's own label file (the authors publish a
        corrected ``test.json`` for satty-4-far).
    split : str
        Which label file: ``"test"`` (``test.json``, the real sequences) or ``"train"``.
    labels_unit : {"auto", "mm", "m"}
        Length unit of the label file (:func:`read_labels`).

    Notes
    -----
    Frame index ``i`` is the position in the label file's ``annotations``; ``len`` and
    iteration follow the labels.
    """

    def __init__(
        self,
        path: PathLike,
        labels_override: PathLike | Labels | None = None,
        split: str = "test",
        labels_unit: LabelUnit = "auto",
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetError(f"{self.path}: not a sequence folder")
        self.split = split
        self.labels_unit = labels_unit
        self._override = labels_override
        self._labels: Labels | None = None
        self._periods: Periods | None = None

    def __repr__(self) -> str:
        return f"Sequence({str(self.path)!r})"

    @property
    def name(self) -> str:
        """The folder name, e.g. ``"satty-4-far"``."""
        return self.path.name

    @property
    def labels_path(self) -> Path:
        """The label file in use (the override's when it is a file)."""
        if self._override is not None and not isinstance(self._override, Labels):
            return Path(self._override)
        return self.path / f"{self.split}.json"

    @property
    def labels(self) -> Labels:
        """The labels (read on first use)."""
        if self._labels is None:
            self._labels = (
                self._override
                if isinstance(self._override, Labels)
                else read_labels(self.labels_path, self.labels_unit)
            )
        return self._labels

    @property
    def periods_path(self) -> Path:
        """``<sequence>/periods.json`` (may not exist)."""
        return self.path / "periods.json"

    @property
    def periods(self) -> Periods:
        """The periods of ``periods.json``; empty when the file is absent."""
        if self._periods is None:
            p = self.periods_path
            self._periods = read_periods(p) if p.is_file() else Periods()
        return self._periods

    def clean_frames(self) -> npt.NDArray[np.intp]:
        """Indices of the frames outside every period (harsh lighting, low motion): the
        clean frames that model accuracy and validation are measured on."""
        return np.flatnonzero(~self.periods.psi_mask(len(self)))

    @property
    def frames_dir(self) -> Path:
        """``<sequence>/frames``."""
        return self.path / "frames"

    def __len__(self) -> int:
        return self.labels.num_frames

    def __iter__(self) -> Iterator[int]:
        return iter(range(len(self)))

    def _index(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {n} frames")
        return i % n

    def frame_paths(self, i: int) -> FramePaths:
        """The RGB and event image paths of frame ``i``."""
        i = self._index(i)
        lab = self.labels
        return FramePaths(
            self.frames_dir / lab.filenames_rgb[i], self.frames_dir / lab.filenames_event[i]
        )

    def rgb(self, i: int) -> npt.NDArray[np.uint8]:
        """The RGB frame ``i``, H×W×3 uint8 in RGB channel order."""
        import cv2

        p = self.frame_paths(i).rgb
        if not p.is_file():  # before OpenCV, which would print a warning of its own
            raise DatasetError(f"{p}: the RGB frame {i} is missing")
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{p}: cannot read the RGB frame {i}")
        out = np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)
        return out

    def event(self, i: int) -> npt.NDArray[np.uint8]:
        """The event frame ``i``, H×W uint8 (background 127)."""
        import cv2

        p = self.frame_paths(i).event
        if not p.is_file():  # before OpenCV, which would print a warning of its own
            raise DatasetError(f"{p}: the event frame {i} is missing")
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DatasetError(f"{p}: cannot read the event frame {i}")
        out = np.asarray(img, dtype=np.uint8)
        return out

    @property
    def timestamps_path(self) -> Path:
        """``<sequence>/timestamps.txt`` (may not exist)."""
        return self.path / "timestamps.txt"

    def timestamps_us(self, unit: Literal["auto", "s", "ms", "us", "ns"] = "auto") -> I64:
        """Per-frame timestamps in microseconds, aligned with the frame indices.

        Reads ``timestamps.txt`` (see :func:`read_timestamps` for the unit detection).
        When every name carries a frame number (leading digits, e.g. ``00012`` or
        ``00012_rgb.png``) and every labelled frame's number is present, the result is
        reordered to the labels; otherwise the file must have one line per frame and is
        taken in file order.
        """
        p = self.timestamps_path
        if not p.is_file():
            raise DatasetError(f"{p}: no timestamps file")
        names, t = read_timestamps(p, unit)
        by_number: dict[int, int] = {}
        for j, nm in enumerate(names):
            m = re.match(r"\d+", Path(nm).name)
            if m is None:
                by_number = {}
                break
            by_number[int(m.group())] = j
        numbers = [_frame_number(s) for s in self.labels.filenames_rgb]
        if by_number and all(n is not None and n in by_number for n in numbers):
            return t[[by_number[n] for n in numbers if n is not None]]
        if len(t) != len(self):
            raise DatasetError(
                f"{p}: {len(t)} timestamps for {len(self)} frames and the names do not match"
            )
        return t

    @property
    def events_path(self) -> Path | None:
        """``<sequence>/events/events.txt`` if present, else None."""
        p = self.path / "events" / "events.txt"
        return p if p.is_file() else None

    def events(self) -> Any:
        """The sequence's full event stream, read with :func:`fresh.events.read`."""
        p = self.events_path
        if p is None:
            raise DatasetError(f"{self.path}: no events/events.txt")
        from fresh import events as fresh_events  # type: ignore[attr-defined,unused-ignore]

        return fresh_events.read(p)


def open_sequence(
    path: PathLike,
    overrides: PathLike | Mapping[str, PathLike] | None = None,
    split: str = "test",
) -> Sequence:
    """A :class:`Sequence`, with its label override if ``overrides`` has one.

    ``overrides`` is a directory following the ``<dir>/<sequence>/test.json``
    convention (:func:`load_overrides`) or a mapping sequence name → label file.
    """
    p = Path(path)
    table: Mapping[str, PathLike]
    if overrides is None:
        table = {}
    elif isinstance(overrides, Mapping):
        table = overrides
    else:
        table = load_overrides(overrides, split)
    return Sequence(p, labels_override=table.get(p.name), split=split)


def _frame_number(name: str) -> int | None:
    m = re.match(r"\d+", name)
    return int(m.group()) if m else None


# --------------------------------------------------------------------------- checker


@dataclass
class Problem:
    """One finding of :func:`check`.

    Attributes
    ----------
    frame : int or None
        Frame (annotation) index, None for sequence-level findings.
    kind : str
        Short machine-readable kind, e.g. ``"not_rotation"``, ``"keypoints"``.
    message : str
        Human-readable explanation.
    values : dict
        The numbers behind the finding (deviations in px, determinants, ...).
    """

    frame: int | None
    kind: str
    message: str
    values: dict[str, float] = field(default_factory=dict)

    def __str__(self) -> str:
        where = f"frame {self.frame}" if self.frame is not None else "sequence"
        return f"{where}: {self.kind}: {self.message}"


@dataclass
class CheckReport:
    """The outcome of :func:`check`.

    Attributes
    ----------
    path : Path
        What was checked.
    problems : list of Problem
    num_frames, num_landmarks : int
    max_keypoint_deviation_px : float
        Largest |keypoint − projection| over all frames and landmarks (nan if unknown).
    max_bbox_deviation_px : float
        Largest |bbox − exact 10 % box| (nan if unknown).
    max_rotation_error : float
        Largest ‖RᵀR − I‖_max (nan if unknown).
    images_checked : bool
    """

    path: Path
    problems: list[Problem] = field(default_factory=list)
    num_frames: int = 0
    num_landmarks: int = 0
    max_keypoint_deviation_px: float = math.nan
    max_bbox_deviation_px: float = math.nan
    max_rotation_error: float = math.nan
    images_checked: bool = False

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def add(self, frame: int | None, kind: str, message: str, **values: float) -> None:
        self.problems.append(Problem(frame, kind, message, dict(values)))

    def summary(self) -> str:
        """A short text: verdict, counts and the largest deviations."""
        status = "OK" if self.ok else f"INVALID ({len(self.problems)} problem(s))"
        kinds: dict[str, int] = {}
        for pr in self.problems:
            kinds[pr.kind] = kinds.get(pr.kind, 0) + 1
        lines = [
            f"{self.path}: {status}",
            f"  frames: {self.num_frames}, landmarks: {self.num_landmarks}, "
            f"images: {'checked' if self.images_checked else 'not checked'}",
            f"  max keypoint deviation: {self.max_keypoint_deviation_px:.3g} px",
            f"  max bbox deviation: {self.max_bbox_deviation_px:.3g} px",
            f"  max rotation error |RᵀR − I|: {self.max_rotation_error:.3g}",
        ]
        if kinds:
            lines.append(
                "  problems by kind: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items()))
            )
        return "\n".join(lines)


def _png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG header, None if not a PNG."""
    with path.open("rb") as fh:
        head = fh.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _image_size(path: Path) -> tuple[int, int] | None:
    size = _png_size(path)
    if size is not None:
        return size
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return None if img is None else (int(img.shape[1]), int(img.shape[0]))


def check(
    path: PathLike,
    labels_only: bool = False,
    *,
    image_size: tuple[int, int] | None = DEFAULT_IMAGE_SIZE,
    kp_tol: float = 0.01,
    bbox_tol: float = 1.0,
    rot_tol: float = 1e-5,
    grow: float = 0.1,
    labels_override: PathLike | Labels | None = None,
) -> CheckReport:
    """Checks a sequence folder or a label file against the FRESH format.

    Parameters
    ----------
    path : str or path-like
        A sequence folder, or a label file (then ``labels_only`` is implied; a
        ``periods.json`` beside it is checked too).
    labels_only : bool
        Skip the image checks.
    image_size : (width, height) or None
        Declared image size in pixels (None: any size).
    kp_tol : float
        Largest accepted |keypoint − projection| per coordinate, pixels.
    bbox_tol : float
        Largest accepted |bbox − exact grown box| per coordinate, pixels (1 px
        accepts any integer rounding of the exact box).
    rot_tol : float
        Largest accepted entry of |RᵀR − I| and |det R − 1|.
    grow : float
        The box growth fraction (10 %).
    labels_override : path-like or Labels, optional
        Labels to check instead of the folder's own.

    Returns
    -------
    CheckReport
        Problem kinds: ``labels`` (unreadable or malformed file), ``pose_bottom_row``,
        ``not_rotation``, ``behind_camera``, ``keypoints``, ``bbox``, ``filename``,
        ``missing_image``, ``image_size``, ``unreadable_image``, ``period``.
    """
    p = Path(path)
    report = CheckReport(path=p)
    if p.is_dir():
        seq: Sequence | None = Sequence(p, labels_override=labels_override)
        periods_path = p / "periods.json"
    else:
        seq = None
        labels_only = True
        periods_path = p.parent / "periods.json"
    try:
        if seq is not None:
            labels = seq.labels
        elif isinstance(labels_override, Labels):
            labels = labels_override
        else:
            labels = read_labels(labels_override if labels_override is not None else p)
    except LabelFormatError as e:
        report.add(e.index, "labels", str(e))
        return report
    except DatasetError as e:
        report.add(None, "labels", str(e))
        return report
    f, n = labels.num_frames, labels.num_landmarks
    report.num_frames, report.num_landmarks = f, n
    if f == 0:
        report.add(None, "labels", "no annotations")
        return report

    # Poses.
    T = labels.camera_from_model
    bottom = np.abs(T[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    R = labels.rotation
    orth = np.abs(np.einsum("fji,fjk->fik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    report.max_rotation_error = float(orth.max())
    for i in range(f):
        if bottom[i] > 0:
            report.add(
                i, "pose_bottom_row", f"last pose row is {T[i, 3].tolist()}, not [0, 0, 0, 1]"
            )
        if orth[i] > rot_tol or abs(det[i] - 1.0) > rot_tol:
            report.add(
                i,
                "not_rotation",
                f"pose is not a rotation: max |RᵀR − I| = {orth[i]:.3g}, det R = {det[i]:.6g} "
                f"(tolerance {rot_tol:g})",
                orthonormality_error=float(orth[i]),
                det=float(det[i]),
            )

    # Keypoints against projections.
    if n:
        cam_z = np.einsum("fj,nj->fn", R[:, 2], labels.landmarks_3d) + T[:, None, 2, 3]
        with np.errstate(divide="ignore", invalid="ignore"):  # behind_camera reports z ≤ 0
            proj = project(labels.landmarks_3d, T, labels.K)
            dev = np.abs(proj - labels.keypoints).max(axis=2)
        dev = np.where(np.isfinite(dev), dev, np.inf)
        report.max_keypoint_deviation_px = float(dev.max())
        for i in range(f):
            if (cam_z[i] <= 0).any():
                report.add(
                    i,
                    "behind_camera",
                    f"{int((cam_z[i] <= 0).sum())} landmark(s) at or behind the camera",
                    min_z_mm=float(cam_z[i].min()),
                )
            j = int(np.argmax(dev[i]))
            if dev[i, j] > kp_tol:
                report.add(
                    i,
                    "keypoints",
                    f"keypoint {j} is {dev[i, j]:.3g} px from the landmark's projection "
                    f"(tolerance {kp_tol:g} px; {int((dev[i] > kp_tol).sum())} landmark(s) off)",
                    max_deviation_px=float(dev[i, j]),
                    landmark=float(j),
                )

        # Boxes against the 10 % rule on the stored keypoints.
        exact = _grown_box(labels.keypoints, grow)
        bdev = np.abs(labels.bbox - exact).max(axis=1)
        report.max_bbox_deviation_px = float(bdev.max())
        for i in range(f):
            if bdev[i] > bbox_tol:
                report.add(
                    i,
                    "bbox",
                    f"bbox {labels.bbox[i].tolist()} is {bdev[i]:.3g} px from the 10 % rule box "
                    f"{np.round(exact[i], 2).tolist()} (tolerance {bbox_tol:g} px)",
                    max_deviation_px=float(bdev[i]),
                )

    # File names.
    for i in range(f):
        mr = FILENAME_RGB_RE.match(labels.filenames_rgb[i])
        me = FILENAME_EVENT_RE.match(labels.filenames_event[i])
        if mr is None:
            report.add(i, "filename", f"RGB name {labels.filenames_rgb[i]!r} is not NNNNN_rgb.png")
        if me is None:
            report.add(
                i, "filename", f"event name {labels.filenames_event[i]!r} is not NNNNN_event.png"
            )
        if mr is not None and me is not None and mr.group(1) != me.group(1):
            report.add(
                i,
                "filename",
                f"RGB {labels.filenames_rgb[i]!r} and event {labels.filenames_event[i]!r} "
                "have different frame numbers",
            )
    seen: dict[str, int] = {}
    for i, name in enumerate(labels.filenames_rgb):
        if name in seen:
            report.add(i, "filename", f"RGB name {name!r} already used by frame {seen[name]}")
        seen.setdefault(name, i)

    # Periods.
    if periods_path.is_file():
        try:
            periods = read_periods(periods_path)
        except DatasetError as e:
            report.add(None, "period", str(e))
        else:
            for kind in _PERIOD_KINDS:
                for first, last in periods.ranges(kind):
                    if last >= f:
                        report.add(
                            None,
                            "period",
                            f"{kind} period [{first}, {last}] reaches past the last frame {f - 1}",
                            first=float(first),
                            last=float(last),
                        )

    # Images.
    if not labels_only and seq is not None:
        report.images_checked = True
        if not seq.frames_dir.is_dir():
            report.add(
                None,
                "missing_image",
                f"frames folder {seq.frames_dir} does not exist ({2 * f} images referenced)",
            )
            return report
        for i in range(f):
            for modality, ip in zip(("RGB", "event"), seq.frame_paths(i), strict=True):
                if not ip.is_file():
                    report.add(i, "missing_image", f"{modality} image {ip} does not exist")
                    continue
                size = _image_size(ip)
                if size is None:
                    report.add(i, "unreadable_image", f"{modality} image {ip} cannot be read")
                elif image_size is not None and size != tuple(image_size):
                    report.add(
                        i,
                        "image_size",
                        f"{modality} image {ip.name} is {size[0]}×{size[1]}, "
                        f"expected {image_size[0]}×{image_size[1]}",
                        width=float(size[0]),
                        height=float(size[1]),
                    )
    return report
