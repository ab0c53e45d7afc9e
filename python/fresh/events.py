"""Event files and event frames.

Events are NumPy structured arrays of :data:`EVENT_DTYPE`: fields ``t`` (int64,
microseconds on the sensor clock), ``x`` and ``y`` (uint16 pixels), ``p`` (uint8,
1 = brighter), aligned to 16 bytes per event so that the Rust core reads them without a
copy. Functions that take events also take the columns separately (``t=, x=, y=, p=``).
:func:`frames` reads any other layout in place, without a conversion in NumPy: a
structured array of any field order, widths and padding (packed 13-byte records, faery's
and dv-processing's arrays; field names in :data:`FIELD_NAMES`), a strided view, or
separate columns of any integer type (bool for ``p``).

Formats (detected from the file's first bytes): Prophesee EVT3 and EVT2 ``.raw``, DAT,
iniVation AEDAT4, CSV ``t,x,y,p`` (the FRESH dataset's ``events/events.txt``) and NumPy
``.npy``/``.npz``. Writers: EVT3, EVT2, CSV, NPY.

Event frames are built per window on an external clock, never anchored to the first
event: window ``n`` is ``[t0_us + n*window_us, t0_us + (n+1)*window_us)``, or
``[tau_n - window_us, tau_n)`` for explicit frame times ``tau_n`` (``timestamps_us=``),
the paper's W_n = [tau_n - dtau, tau_n). Modes:

- ``"count"``: events per pixel (uint16, saturating); ``"count32"``: uint32;
- ``"fresh"``: FRESH-dataset 8-bit frames: grey 127, and for a pixel with ``n_on`` ON and
  ``n_off`` OFF events ``clip(127 + contrast*(n_on - n_off), 0, 255)``;
- ``"folded"``: the paper's IgnorePolarity: ``clip(127 + contrast*|n_on - n_off|, 127, 255)``;
- ``"normalized"``: float32 counts in [0, 1] (divided by the frame maximum, or clipped at a
  ``percentile`` of the non-zero counts);
- ``"polarity"``: two uint16 channels per frame, OFF then ON.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fresh import _fresh
from fresh.exceptions import FreshValueError

__all__ = [
    "DEFAULT_WINDOW_US",
    "EVENT_DTYPE",
    "FIELD_NAMES",
    "MODES",
    "TRIGGER_DTYPE",
    "Chunk",
    "EventFrames",
    "FileInfo",
    "Recording",
    "detect_format",
    "frames",
    "info",
    "iter_chunks",
    "make_events",
    "read",
    "save_frames",
    "write",
]

EVENT_DTYPE: np.dtype[Any] = _fresh.EVENT_DTYPE
"""Structured dtype of one event: t int64 µs, x uint16, y uint16, p uint8 (16 bytes)."""

TRIGGER_DTYPE: np.dtype[Any] = _fresh.TRIGGER_DTYPE
"""Structured dtype of one external trigger edge: t int64 µs, id uint8, value uint8."""

DEFAULT_WINDOW_US = 33_333
"""One RGB frame period at 30 fps, in microseconds (the paper's Δτ)."""

MODES = ("count", "count32", "fresh", "folded", "normalized", "polarity")

FIELD_NAMES: dict[str, tuple[str, ...]] = {
    "t": ("t", "timestamp"),
    "x": ("x",),
    "y": ("y",),
    "p": ("p", "on", "polarity"),
}
"""Field names of a structured event array that :func:`frames` reads as t, x, y and p,
first match first: fresh, tonic and expelliarmus use ``t, x, y, p``, faery ``t, x, y, on``
(``on`` a bool), dv-processing ``timestamp, x, y, polarity``. Times are microseconds."""

#: The largest frame stack :func:`frames` makes unless told otherwise, bytes.
MAX_OUTPUT_BYTES = 4e9
_BYTES_PER_PIXEL = {
    "fresh": 1,
    "folded": 1,
    "count": 2,
    "count32": 4,
    "normalized": 4,
    "polarity": 4,
}

PathLike = str | os.PathLike[str]
_EXT_FORMATS = {".raw": "evt3", ".csv": "csv", ".txt": "csv", ".npy": "npy"}


def _size(width: int | None, height: int | None) -> dict[str, int | None]:
    return {"width": width, "height": height}


@dataclass(frozen=True)
class Recording:
    """A decoded event file."""

    events: npt.NDArray[Any]
    """Events, :data:`EVENT_DTYPE`."""
    triggers: npt.NDArray[Any]
    """External trigger edges, :data:`TRIGGER_DTYPE`."""
    width: int | None
    """Sensor width in pixels (None if the file does not say and none was given)."""
    height: int | None
    """Sensor height in pixels."""
    format: str
    """Format name (``evt3``, ``evt2``, ``dat``, ``aedat4``, ``csv``, ``npy``, ``npz``)."""

    @property
    def sensor_size(self) -> tuple[int, int] | None:
        """``(width, height)`` in pixels, or None."""
        if self.width is None or self.height is None:
            return None
        return (self.width, self.height)

    def __len__(self) -> int:
        return len(self.events)


@dataclass(frozen=True)
class Chunk:
    """A stretch of an event stream from :func:`iter_chunks`."""

    events: npt.NDArray[Any]
    triggers: npt.NDArray[Any]
    t_start_us: int
    """Start of the chunk's window (inclusive), or its first event's time."""
    t_end_us: int
    """End of the chunk's window (exclusive), or its last event's time + 1."""


@dataclass(frozen=True)
class FileInfo:
    """What :func:`info` reports about an event file."""

    format: str
    width: int | None
    height: int | None
    event_count: int
    trigger_count: int
    positive_count: int
    t_first_us: int | None
    t_last_us: int | None
    duration_us: int
    rate_per_s: float
    file_bytes: int

    @property
    def positive_fraction(self) -> float:
        """Fraction of events with p = 1."""
        return self.positive_count / self.event_count if self.event_count else 0.0


def read(path: PathLike, *, width: int | None = None, height: int | None = None) -> Recording:
    """Reads a whole event file.

    Parameters
    ----------
    path:
        The file; its format is detected from its first bytes.
    width, height:
        Sensor size in pixels for files that do not declare one (CSV, NPY), or to
        override the header. Events outside the sensor raise :class:`EventFileError`.
    """
    events, triggers, w, h, fmt = _fresh.read_events(os.fspath(path), **_size(width, height))
    return Recording(events, triggers, w, h, fmt)


def iter_chunks(
    path: PathLike,
    *,
    chunk_size: int | None = None,
    window_us: int | None = None,
    t0_us: int | None = None,
    width: int | None = None,
    height: int | None = None,
) -> Iterator[Chunk]:
    """Streams a file in bounded memory.

    Give ``chunk_size`` for chunks of at most that many events, or ``window_us`` for one
    chunk per window ``[t0_us + n*window_us, t0_us + (n+1)*window_us)`` (empty windows
    give empty chunks; events before ``t0_us`` come first in a chunk of their own).
    Without ``t0_us`` the windows start at the clock window (a multiple of
    ``window_us`` from time 0) of the file's first event, so that a file with Unix-epoch
    times does not begin with millions of empty chunks. The default is chunks of 2**20
    events.
    """
    if window_us is not None and t0_us is None:
        t0_us = 0
        if window_us > 0:
            first = _fresh.ChunkReader(
                os.fspath(path),
                chunk_size=1,
                window_us=None,
                t0_us=0,
                **_size(width, height),
            )
            for events, _triggers, _t0, _t1 in first:
                if len(events):
                    t0_us = int(events["t"][0]) // window_us * window_us
                    break
    reader = _fresh.ChunkReader(
        os.fspath(path),
        chunk_size=chunk_size,
        window_us=window_us,
        t0_us=0 if t0_us is None else t0_us,
        **_size(width, height),
    )
    for events, triggers, t_start, t_end in reader:
        yield Chunk(events, triggers, t_start, t_end)


def info(path: PathLike, *, width: int | None = None, height: int | None = None) -> FileInfo:
    """Format, sensor size, event count, time span and rate of a file, in bounded memory."""
    return FileInfo(**_fresh.file_info(os.fspath(path), **_size(width, height)))


def detect_format(path: PathLike) -> str:
    """The format of a file, from its first bytes."""
    return str(_fresh.detect_format(os.fspath(path)))


def make_events(
    t: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, p: npt.ArrayLike
) -> npt.NDArray[Any]:
    """Builds an :data:`EVENT_DTYPE` array from columns (t in µs; p 0/1, or -1/1)."""
    t_arr = np.asarray(t)
    cols = [np.asarray(c) for c in (x, y, p)]
    n = t_arr.shape
    if t_arr.ndim != 1 or any(c.shape != n for c in cols):
        raise FreshValueError(
            "t, x, y and p must be 1-D and of one length, got shapes "
            f"{t_arr.shape}, {cols[0].shape}, {cols[1].shape}, {cols[2].shape}"
        )
    for name, c, hi in (("x", cols[0], 65535), ("y", cols[1], 65535)):
        if c.size and (c.min() < 0 or c.max() > hi):
            raise FreshValueError(f"{name} must lie in [0, {hi}], got [{c.min()}, {c.max()}]")
    out = np.zeros(t_arr.shape[0], dtype=EVENT_DTYPE)
    out["t"] = t_arr
    out["x"] = cols[0]
    out["y"] = cols[1]
    out["p"] = cols[2] > 0
    return out


def _as_events(
    events: npt.ArrayLike | None,
    t: npt.ArrayLike | None,
    x: npt.ArrayLike | None,
    y: npt.ArrayLike | None,
    p: npt.ArrayLike | None,
) -> npt.NDArray[Any]:
    if events is None:
        if t is None or x is None or y is None or p is None:
            raise FreshValueError("pass events, or all four columns t=, x=, y=, p=")
        return make_events(t, x, y, p)
    if t is not None or x is not None or y is not None or p is not None:
        raise FreshValueError("pass either events or the columns t=, x=, y=, p=, not both")
    arr = np.asarray(events)
    if arr.dtype == EVENT_DTYPE:
        return np.ascontiguousarray(arr)
    names = arr.dtype.names or ()
    if not {"t", "x", "y", "p"} <= set(names):
        raise FreshValueError(
            f"events must be a structured array with fields t, x, y, p; got dtype {arr.dtype}"
        )
    return make_events(arr["t"], arr["x"], arr["y"], arr["p"])


def _column(name: str, c: npt.ArrayLike) -> npt.NDArray[Any]:
    """A column as a NumPy array for the Rust reader (native byte order; no copy else)."""
    a = np.asarray(c)
    if a.ndim != 1:
        raise FreshValueError(f"{name} must be 1-D, got shape {a.shape}")
    if a.dtype.kind in "iub" and not a.dtype.isnative:
        a = a.astype(a.dtype.newbyteorder("="))
    if a.dtype.kind not in "iub" or (a.dtype.kind == "b" and name != "p"):
        raise FreshValueError(
            f"{name} must be integers{' (or bool)' if name == 'p' else ''}, got dtype {a.dtype}"
        )
    return a


def _frame_input(
    events: npt.ArrayLike | None,
    t: npt.ArrayLike | None,
    x: npt.ArrayLike | None,
    y: npt.ArrayLike | None,
    p: npt.ArrayLike | None,
) -> tuple[npt.NDArray[Any] | None, tuple[npt.NDArray[Any], ...]]:
    """What :func:`frames` hands to Rust: a contiguous :data:`EVENT_DTYPE` array (read in
    place), or else the four columns t, x, y, p (read in place, any type and stride)."""
    if events is None:
        if t is None or x is None or y is None or p is None:
            raise FreshValueError("pass events, or all four columns t=, x=, y=, p=")
        cols: tuple[npt.ArrayLike, ...] = (t, x, y, p)
    else:
        if t is not None or x is not None or y is not None or p is not None:
            raise FreshValueError("pass either events or the columns t=, x=, y=, p=, not both")
        arr = np.asarray(events)
        if arr.dtype == EVENT_DTYPE and arr.ndim == 1 and arr.flags.c_contiguous:
            return arr, ()
        fields: Any = arr.dtype.fields or {}
        found = [next((n for n in FIELD_NAMES[k] if n in fields), None) for k in "txyp"]
        if None in found:
            wanted = ", ".join("/".join(FIELD_NAMES[k]) for k in "txyp")
            raise FreshValueError(
                f"events must be a structured array with fields t, x, y, p ({wanted}); "
                f"got dtype {arr.dtype}"
            )
        cols = tuple(arr[n] for n in found)
    return None, tuple(_column(k, c) for k, c in zip("txyp", cols, strict=True))


def write(
    path: PathLike,
    events: npt.ArrayLike | None = None,
    *,
    t: npt.ArrayLike | None = None,
    x: npt.ArrayLike | None = None,
    y: npt.ArrayLike | None = None,
    p: npt.ArrayLike | None = None,
    format: str | None = None,
    triggers: npt.ArrayLike | None = None,
    width: int | None = None,
    height: int | None = None,
    header: bool = True,
) -> None:
    """Writes events to ``path``.

    ``format`` is one of ``evt3``, ``evt2``, ``csv``, ``npy``; by default it follows the
    extension (``.raw`` → EVT3). EVT2/EVT3 need the sensor size for their header.
    ``header=False`` leaves out the ``t,x,y,p`` first line of a text file: the FRESH
    dataset's ``events/events.txt`` layout (other formats ignore it).
    """
    ev = _as_events(events, t, x, y, p)
    if format is None:
        ext = Path(path).suffix.lower()
        if ext not in _EXT_FORMATS:
            raise FreshValueError(
                f"cannot tell the format from the extension {ext!r}; pass format="
            )
        format = _EXT_FORMATS[ext]
    trig = None if triggers is None else np.ascontiguousarray(triggers, dtype=TRIGGER_DTYPE)
    _fresh.write_events(
        os.fspath(path), ev, format=format, triggers=trig, header=header, **_size(width, height)
    )


@dataclass(frozen=True)
class EventFrames:
    """Event frames and the windows they cover."""

    frames: npt.NDArray[Any]
    """``(n, height, width)``, or ``(n, 2, height, width)`` for the polarity mode."""
    windows_us: npt.NDArray[np.int64]
    """``(n, 2)`` window bounds ``[start, end)`` in µs."""
    events_per_frame: npt.NDArray[np.uint64]
    """Events that fell in each window."""
    dropped_outside: int
    """Events that the warp moved outside the frame."""

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def frames(
    events: npt.ArrayLike | None = None,
    *,
    t: npt.ArrayLike | None = None,
    x: npt.ArrayLike | None = None,
    y: npt.ArrayLike | None = None,
    p: npt.ArrayLike | None = None,
    width: int,
    height: int,
    mode: str = "fresh",
    t0_us: int | None = None,
    window_us: int = DEFAULT_WINDOW_US,
    count: int | None = None,
    timestamps_us: npt.ArrayLike | None = None,
    contrast: int = 127,
    percentile: float | None = None,
    warp: npt.ArrayLike | None = None,
    max_output_bytes: float = MAX_OUTPUT_BYTES,
) -> EventFrames:
    """Turns events (sorted by ``t``) into one frame per window.

    Parameters
    ----------
    events:
        :data:`EVENT_DTYPE` array, or any structured array with the fields of
        :data:`FIELD_NAMES` (any layout, integer widths and strides), or pass the columns
        ``t=, x=, y=, p=`` (1-D integers of any width, ``p`` also bool; ``p > 0`` is ON).
        Other layouts are read in place by Rust (no conversion in NumPy); their rates
        against :data:`EVENT_DTYPE` are in ``benches/README.md``.
    width, height:
        Frame size in pixels. Without a warp, events outside it raise an error.
    mode:
        One of :data:`MODES` (see the module documentation).
    t0_us, window_us, count:
        Regular windows ``[t0_us + n*window_us, t0_us + (n+1)*window_us)``, ``count`` of
        them (default: up to the last event). Without ``t0_us``: the clock window (a
        multiple of ``window_us`` from time 0) of the first event, so that Unix-epoch
        times do not give millions of empty leading frames.
    timestamps_us:
        Frame times instead: window ``n`` is ``[timestamps_us[n] - window_us,
        timestamps_us[n])``.
    contrast:
        Grey-level step per net event in the ``fresh`` and ``folded`` modes.
    percentile:
        ``normalized`` mode: clip at this percentile of the non-zero counts.
    warp:
        2×3 affine event → frame map (the event → RGB alignment), applied before binning.
    max_output_bytes:
        Largest frame stack made (default 4 GB: frames × width × height × bytes per
        pixel); a larger request is refused with the numbers before any memory is taken.
    """
    if mode not in MODES:
        raise FreshValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not 0 <= contrast <= 255:
        raise FreshValueError(f"contrast must be in [0, 255], got {contrast}")
    ev, cols = _frame_input(events, t, x, y, p)
    t_col = ev["t"] if ev is not None else cols[0]
    ends = None
    if timestamps_us is not None:
        ends = np.ascontiguousarray(timestamps_us, dtype=np.int64)
        if ends.ndim != 1:
            raise FreshValueError(f"timestamps_us must be 1-D, got shape {ends.shape}")
    if window_us <= 0:
        raise FreshValueError(f"window_us must be positive, got {window_us}")
    if t0_us is None:
        t0_us = int(t_col[0]) // window_us * window_us if len(t_col) and ends is None else 0
    if ends is not None:
        n_frames = len(ends)
    elif count is not None:
        n_frames = int(count)
    else:
        n_frames = (int(t_col[-1]) - t0_us) // window_us + 1 if len(t_col) else 0
    bpp = _BYTES_PER_PIXEL.get(mode, 4)
    total = max(n_frames, 0) * int(width) * int(height) * bpp
    if total > max_output_bytes:
        raise FreshValueError(
            f"the frames would hold {n_frames} windows, {total / 1e9:.2f} GB, more than "
            f"max_output_bytes = {max_output_bytes / 1e9:.2f} GB: check window_us and t0_us "
            "(or timestamps_us), or raise the limit"
        )
    warp6 = None
    if warp is not None:
        w = np.asarray(warp, dtype=np.float64)
        if w.shape not in ((2, 3), (6,)):
            raise FreshValueError(f"warp must be 2x3 (or 6 numbers), got shape {w.shape}")
        warp6 = [float(v) for v in w.reshape(6)]
    ct, cx, cy, cp = cols if cols else (None, None, None, None)
    arr, windows, per_frame, dropped = _fresh.event_frames(
        ev,
        t=ct,
        x=cx,
        y=cy,
        p=cp,
        width=width,
        height=height,
        mode=mode,
        t0_us=t0_us,
        window_us=window_us,
        count=count,
        ends_us=ends,
        contrast=contrast,
        percentile=percentile,
        warp=warp6,
    )
    return EventFrames(arr, windows, per_frame, int(dropped))


def save_frames(out: PathLike, frames: EventFrames, *, first_index: int = 0) -> None:
    """Writes frames to a folder (FRESH-layout ``frames/NNNNN_event.png`` and
    ``event_windows.csv``), to ``FILE.npy``, or to ``FILE.mcap`` (``foxglove.RawImage``
    messages, log time = window end)."""
    _fresh.save_frames(
        os.fspath(out),
        np.ascontiguousarray(frames.frames),
        np.ascontiguousarray(frames.windows_us, dtype=np.int64),
        np.ascontiguousarray(frames.events_per_frame, dtype=np.uint64),
        first_index,
    )
