"""Foxglove messages in MCAP files written from Python: the JSON schemas of the Foxglove
types fresh uses, builders for their messages, and a small writer.

Foxglove's JSON encoding (message encoding ``json``, schema encoding ``jsonschema``):
times are objects ``{"sec", "nsec"}`` (non-negative integers, ``nsec`` < 10⁹), byte
fields are base64 strings, enums are their integer values, lengths are in metres. The
field names are those of Foxglove's published schemas (``foxglove.CompressedImage``,
``foxglove.ImageAnnotations``, ``foxglove.FrameTransform``, ``foxglove.CameraCalibration``; the JSON Schema files of
github.com/foxglove/schemas, ``schemas/jsonschema``). The schemas written here carry the
fields and types, not Foxglove's descriptions. The native MCAP writers of
``fresh.events`` and ``fresh.capture`` (``foxglove.RawImage``) keep their own schema in
the Rust crate.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from fresh.exceptions import FreshValueError

__all__ = [
    "LINE_LIST",
    "LINE_LOOP",
    "LINE_STRIP",
    "POINTS",
    "SCHEMAS",
    "McapJsonWriter",
    "camera_calibration",
    "color",
    "compressed_image",
    "frame_transform",
    "image_annotations",
    "points_annotation",
    "time_json",
]

#: ``foxglove.PointsAnnotationType`` values.
POINTS = 1
LINE_LOOP = 2
LINE_STRIP = 3
LINE_LIST = 4

_NUMBER = {"type": "number"}
_STRING = {"type": "string"}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}


def _object(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties}


def _numbers(title: str, keys: str) -> dict[str, Any]:
    return _object(title, {k: _NUMBER for k in keys})


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_POINT2 = _numbers("foxglove.Point2", "xy")
_COLOR = _numbers("foxglove.Color", "rgba")
_VECTOR3 = _numbers("foxglove.Vector3", "xyz")
_QUATERNION = _numbers("foxglove.Quaternion", "xyzw")
_POINTS_TYPE = {
    "title": "foxglove.PointsAnnotationType",
    "oneOf": [
        {"title": name, "const": value}
        for name, value in (
            ("UNKNOWN", 0),
            ("POINTS", POINTS),
            ("LINE_LOOP", LINE_LOOP),
            ("LINE_STRIP", LINE_STRIP),
            ("LINE_LIST", LINE_LIST),
        )
    ],
}

#: JSON schemas (``jsonschema`` encoding) of the Foxglove types fresh writes, by name.
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": _object(
        "foxglove.CompressedImage",
        {
            "timestamp": _TIME,
            "frame_id": _STRING,
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": _STRING,
        },
    ),
    "foxglove.ImageAnnotations": _object(
        "foxglove.ImageAnnotations",
        {
            "circles": _array(
                _object(
                    "foxglove.CircleAnnotation",
                    {
                        "timestamp": _TIME,
                        "position": _POINT2,
                        "diameter": _NUMBER,
                        "thickness": _NUMBER,
                        "fill_color": _COLOR,
                        "outline_color": _COLOR,
                    },
                )
            ),
            "points": _array(
                _object(
                    "foxglove.PointsAnnotation",
                    {
                        "timestamp": _TIME,
                        "type": _POINTS_TYPE,
                        "points": _array(_POINT2),
                        "outline_color": _COLOR,
                        "outline_colors": _array(_COLOR),
                        "fill_color": _COLOR,
                        "thickness": _NUMBER,
                    },
                )
            ),
            "texts": _array(
                _object(
                    "foxglove.TextAnnotation",
                    {
                        "timestamp": _TIME,
                        "position": _POINT2,
                        "text": _STRING,
                        "font_size": _NUMBER,
                        "text_color": _COLOR,
                        "background_color": _COLOR,
                    },
                )
            ),
        },
    ),
    "foxglove.CameraCalibration": _object(
        "foxglove.CameraCalibration",
        {
            "timestamp": _TIME,
            "frame_id": _STRING,
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "distortion_model": _STRING,
            "D": _array(_NUMBER),
            "K": {**_array(_NUMBER), "minItems": 9, "maxItems": 9},
            "R": {**_array(_NUMBER), "minItems": 9, "maxItems": 9},
            "P": {**_array(_NUMBER), "minItems": 12, "maxItems": 12},
        },
    ),
    "foxglove.FrameTransform": _object(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": _STRING,
            "child_frame_id": _STRING,
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
    ),
}


def time_json(t_ns: int) -> dict[str, int]:
    """A Foxglove time ``{"sec", "nsec"}`` from nanoseconds (≥ 0)."""
    t = int(t_ns)
    if t < 0:
        raise FreshValueError(f"Foxglove times are non-negative, got {t} ns")
    return {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    """A ``foxglove.Color`` (components between 0 and 1)."""
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def compressed_image(t_ns: int, frame_id: str, data: bytes, fmt: str) -> dict[str, Any]:
    """A ``foxglove.CompressedImage``: ``data`` the encoded file (``fmt`` ``png``,
    ``jpeg`` or ``webp``), base64 in JSON."""
    return {
        "timestamp": time_json(t_ns),
        "frame_id": frame_id,
        "data": base64.b64encode(data).decode("ascii"),
        "format": fmt,
    }


def points_annotation(
    t_ns: int,
    kind: int,
    points_px: Iterable[Sequence[float]],
    outline: dict[str, float],
    thickness_px: float,
) -> dict[str, Any]:
    """A ``foxglove.PointsAnnotation`` (``kind`` :data:`POINTS`, :data:`LINE_LOOP`, ...);
    points in pixels, origin at the top-left corner of the top-left pixel."""
    return {
        "timestamp": time_json(t_ns),
        "type": int(kind),
        "points": [{"x": float(x), "y": float(y)} for x, y in points_px],
        "outline_color": outline,
        "outline_colors": [],
        "fill_color": color(0, 0, 0, 0),
        "thickness": float(thickness_px),
    }


def image_annotations(
    points: Sequence[dict[str, Any]] = (),
    circles: Sequence[dict[str, Any]] = (),
    texts: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    """A ``foxglove.ImageAnnotations``."""
    return {"circles": list(circles), "points": list(points), "texts": list(texts)}


def camera_calibration(
    t_ns: int,
    frame_id: str,
    width_px: int,
    height_px: int,
    K: npt.ArrayLike,
    distortion: npt.ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
) -> dict[str, Any]:
    """A ``foxglove.CameraCalibration`` of a pinhole camera: ``K`` the 3×3 intrinsics
    (pixels), ``distortion`` OpenCV's coefficients (k1, k2, p1, p2, k3: ``plumb_bob``; 8
    of them: ``rational_polynomial``); R the identity and P = [K | 0] (a monocular
    camera). With it, Foxglove's 3D panel draws the image and the frame transforms in one
    view."""
    k = np.asarray(K, dtype=np.float64).reshape(3, 3)
    d = [float(v) for v in np.asarray(distortion, dtype=np.float64).reshape(-1)]
    if len(d) not in (5, 8):
        raise FreshValueError(f"distortion needs 5 or 8 coefficients, got {len(d)}")
    p = np.concatenate([k, np.zeros((3, 1))], axis=1)
    return {
        "timestamp": time_json(t_ns),
        "frame_id": frame_id,
        "width": int(width_px),
        "height": int(height_px),
        "distortion_model": "plumb_bob" if len(d) == 5 else "rational_polynomial",
        "D": d,
        "K": [float(v) for v in k.reshape(9)],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [float(v) for v in p.reshape(12)],
    }


def frame_transform(
    t_ns: int,
    parent: str,
    child: str,
    translation_m: npt.ArrayLike,
    quaternion_wxyz: npt.ArrayLike,
) -> dict[str, Any]:
    """A ``foxglove.FrameTransform``: the pose of ``child`` in ``parent`` (points of the
    child frame map to the parent by p_parent = R·p_child + t), ``translation_m`` in
    metres, the rotation a unit quaternion given scalar first."""
    w, x, y, z = (float(v) for v in np.asarray(quaternion_wxyz, dtype=np.float64).reshape(4))
    tx, ty, tz = (float(v) for v in np.asarray(translation_m, dtype=np.float64).reshape(3))
    return {
        "timestamp": time_json(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": tx, "y": ty, "z": tz},
        "rotation": {"x": x, "y": y, "z": z, "w": w},
    }


def _finite(v: Any) -> Any:
    """``v`` with non-finite floats as ``None``: JSON has no NaN or infinity."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


class McapJsonWriter:
    """An MCAP file of JSON messages: one schema per type, one channel per topic, both
    registered on first use (zstd-compressed chunks, with the summary and indexes
    Foxglove uses to seek).

    ``write(topic, schema_name, t_ns, message)``: ``schema_name`` is one of
    :data:`SCHEMAS` or a name given with its schema to :meth:`add_schema`; log and
    publish time are ``t_ns``.
    """

    def __init__(self, path: Path, *, metadata: dict[str, dict[str, str]] | None = None) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        self._file = open(self.path, "wb")  # closed by close()
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="fresh")
        for name, record in (metadata or {}).items():
            self._writer.add_metadata(name, dict(record))
        self._schemas: dict[str, dict[str, Any]] = dict(SCHEMAS)
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[str, int] = {}
        self._closed = False

    def add_schema(self, name: str, schema: dict[str, Any]) -> None:
        """Makes a schema of this project's own (``fresh.…``) known by ``name``."""
        self._schemas[name] = schema

    def _channel(self, topic: str, schema_name: str) -> int:
        if topic in self._channels:
            cid, known = self._channels[topic]
            if known != schema_name:
                raise FreshValueError(
                    f"{topic}: already written with schema {known}, not {schema_name}"
                )
            return cid
        if schema_name not in self._schemas:
            raise FreshValueError(f"unknown schema {schema_name!r}: add it with add_schema")
        if schema_name not in self._schema_ids:
            self._schema_ids[schema_name] = self._writer.register_schema(
                name=schema_name,
                encoding="jsonschema",
                data=json.dumps(self._schemas[schema_name], separators=(",", ":")).encode(),
            )
        cid = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=self._schema_ids[schema_name]
        )
        self._channels[topic] = (cid, schema_name)
        return cid

    def write(self, topic: str, schema_name: str, t_ns: int, message: dict[str, Any]) -> None:
        """One message on ``topic`` at ``t_ns`` (log and publish time)."""
        cid = self._channel(topic, schema_name)
        t = time_json(t_ns)  # refuses negative times
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        data = json.dumps(_finite(message), separators=(",", ":"), allow_nan=False).encode()
        log_time = t["sec"] * 1_000_000_000 + t["nsec"]
        self._writer.add_message(
            channel_id=cid, log_time=log_time, data=data, publish_time=log_time, sequence=seq
        )

    def close(self) -> None:
        """Writes the summary and closes the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> McapJsonWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
