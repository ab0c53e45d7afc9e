"""Real-time capture: events and RGB frames in, synchronised ``(τ_n, RGB, event frame)`` pairs out.

The threads run in the Rust core (``fresh_events::capture``): a bounded lock-free ring
carries the events, a latest-value slot the RGB frames, and a worker builds the event
frame of every window ``W_n = [t0_us + n·window_us, t0_us + (n+1)·window_us)`` (sensor
clock, µs) with the same histogramming as :func:`fresh.events.frames`, pairing it with
the RGB frame nearest to the window end ``τ_n``::

    with fresh.capture.Session(width=800, height=720) as s:
        s.push_events(events)          # from a camera SDK callback, any thread
        s.push_rgb(frame, t_us=33_333)
        s.close()                      # the source is finished
        for pair in s:                 # remaining windows, then the loop ends
            ...

Sources: the push API (:class:`Session`), replay of an event file or array plus RGB
frames (:meth:`Session.replay`), the seeded synthetic sensor (:meth:`Session.synthetic`)
and playback of a recording (:meth:`Session.replay_mcap`). Any session can be recorded
to MCAP (``record=PATH``; channels ``/rgb/image``, ``/events/packet``, ``/events/frame``
and ``/capture/window``, see ``docs/capture.md``).

Waiting for a pair releases the GIL; it waits in slices of 50 ms and checks for Ctrl-C
between them: a ``KeyboardInterrupt`` stops the session and joins its threads.
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fresh import _fresh
from fresh.exceptions import FreshValueError

__all__ = ["CaptureStats", "Pair", "Session", "load_rgb_folder"]

PathLike = str | os.PathLike[str]
FullPolicy = Literal["block", "drop"]
LatePolicy = Literal["fold", "drop"]


@dataclass(frozen=True)
class Pair:
    """One synchronised output: the event frame of a window and the RGB frame of its end."""

    index: int
    """Window number n."""
    t_us: int
    """τ_n, the window end, µs on the sensor clock."""
    window_us: tuple[int, int]
    """``(start_us, end_us)`` of the window (end exclusive)."""
    rgb: npt.NDArray[np.uint8] | None
    """H×W×C uint8 RGB frame nearest to τ_n among the last eight pushed before the event
    that completed the window (docs/capture.md); None without RGB."""
    rgb_t_us: int | None
    """Exposure time of :attr:`rgb` in µs (None without RGB)."""
    event_frame: npt.NDArray[Any]
    """(H, W) event frame (dtype of the mode, as :func:`fresh.events.frames`; (2, H, W)
    for ``"polarity"``)."""
    event_count: int
    """Events binned into the frame (late events folded in included)."""
    dropped: int
    """Events the ring dropped since the previous pair (``full_policy="drop"``)."""
    late: int
    """Events that arrived after their window was built (folded or dropped)."""
    late_dropped: int
    """Of :attr:`late`, those dropped by ``late_policy="drop"``."""
    latency_us: float
    """µs from the window end (wall clock, for real-time and push sources) or from the
    window's completion (as-fast-as-possible sources) to delivery."""
    latency_from_window_end: bool
    """Whether :attr:`latency_us` is measured from the wall-clock window end."""

    @classmethod
    def _from_tuple(cls, t: tuple[Any, ...]) -> Pair:
        (i, t_us, a, b, rgb, rgb_t, frame, n, dropped, late, late_dropped, lat, from_end) = t
        return cls(
            index=int(i),
            t_us=int(t_us),
            window_us=(int(a), int(b)),
            rgb=rgb,
            rgb_t_us=None if rgb_t is None else int(rgb_t),
            event_frame=frame[0],
            event_count=int(n),
            dropped=int(dropped),
            late=int(late),
            late_dropped=int(late_dropped),
            latency_us=float(lat),
            latency_from_window_end=bool(from_end),
        )


@dataclass(frozen=True)
class CaptureStats:
    """Totals of a session; exact (``produced == consumed + dropped``) once it ended."""

    produced: int
    """Events handed to the ring (accepted or dropped)."""
    consumed: int
    """Events the worker took from the ring."""
    dropped: int
    """Events the ring dropped (``full_policy="drop"``)."""
    late: int
    """Late events in delivered windows."""
    late_dropped: int
    """Late events dropped by ``late_policy="drop"``."""
    queued: int
    """Events in the ring now."""
    windows: int
    """Pairs built."""
    ring_capacity: int
    """Ring capacity in events."""


def _settings(
    *,
    width: int,
    height: int,
    window_us: int,
    t0_us: int,
    mode: str,
    contrast: int,
    percentile: float | None,
    full_policy: FullPolicy,
    late_policy: LatePolicy,
    capacity: int,
    pair_queue: int,
    record: PathLike | None,
    calibration: Any,
    warp: npt.ArrayLike | None,
    frame_size: tuple[int, int] | None,
) -> _fresh.CaptureSettings:
    warp6: list[float] | None = None
    if calibration is not None:
        from fresh import calibration as calib

        cal = calibration if isinstance(calibration, calib.Calibration) else calib.load(calibration)
        if warp is None:
            warp = cal.event_to_rgb_warp
        if frame_size is None:
            frame_size = cal.rgb_size
    if warp is not None:
        w = np.asarray(warp, dtype=np.float64)
        if w.shape != (2, 3):
            raise FreshValueError(f"warp: expected a 2×3 matrix, got shape {w.shape}")
        warp6 = [float(v) for v in w.ravel()]
    fw, fh = frame_size if frame_size is not None else (None, None)
    return _fresh.CaptureSettings(
        width=width,
        height=height,
        window_us=window_us,
        t0_us=t0_us,
        mode=mode,
        contrast=contrast,
        percentile=percentile,
        frame_width=fw,
        frame_height=fh,
        warp=warp6,
        full_policy=full_policy,
        late_policy=late_policy,
        capacity=capacity,
        pair_queue=pair_queue,
        record=None if record is None else os.fspath(record),
    )


def load_rgb_folder(path: PathLike) -> tuple[list[npt.NDArray[np.uint8]], list[int]]:
    """Loads the RGB frames of a FRESH-layout folder with their timestamps.

    ``path`` is a sequence folder (``frames/NNNNN_rgb.png`` and ``timestamps.txt``) or its
    ``frames`` folder. Timestamps are read by :func:`fresh.dataset.read_timestamps`
    (unit detected); frame ``i`` is the file named in the timestamps' first column, or
    ``NNNNN_rgb.png`` with ``NNNNN`` = ``i``.

    Returns
    -------
    frames : list of (H, W, 3) uint8
        RGB channel order.
    t_us : list of int
        Exposure times in µs.
    """
    import cv2

    from fresh.dataset import DatasetError, read_timestamps

    root = Path(path)
    frames_dir = root / "frames" if (root / "frames").is_dir() else root
    ts = next(
        (p for p in (root / "timestamps.txt", frames_dir.parent / "timestamps.txt") if p.is_file()),
        None,
    )
    if ts is None:
        raise DatasetError(f"{root}: no timestamps.txt next to the RGB frames")
    names, t_us = read_timestamps(ts)
    frames: list[npt.NDArray[np.uint8]] = []
    for i, name in enumerate(names):
        stem = Path(name).stem
        candidates = [
            frames_dir / name,
            frames_dir / f"{stem}_rgb.png",
            frames_dir / f"{i:05d}_rgb.png",
        ]
        p = next((c for c in candidates if c.is_file()), None)
        if p is None:
            raise DatasetError(f"{frames_dir}: no RGB frame for timestamp line {i} ({name!r})")
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{p}: cannot read the RGB frame")
        frames.append(np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8))
    return frames, [int(t) for t in t_us]


#: File name endings read as videos by :func:`load_rgb`.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg")


def load_rgb_video(
    path: PathLike, t_us: Sequence[int] | None = None
) -> tuple[list[npt.NDArray[np.uint8]], list[int]]:
    """Loads the frames of a video file (OpenCV's FFmpeg backend) with their times.

    Times come from ``t_us`` if given (one per frame), else from a ``timestamps.txt``
    (or ``<video stem>.txt``) beside the video, else from the container's presentation
    times (``CAP_PROP_POS_MSEC``) on a clock starting at 0.

    Returns
    -------
    frames : list of (H, W, 3) uint8
        RGB channel order.
    t_us : list of int
        Frame times in µs.
    """
    import cv2

    from fresh.dataset import DatasetError, read_timestamps

    p = Path(path)
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise DatasetError(f"{p}: cannot open the video")
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    frames: list[npt.NDArray[np.uint8]] = []
    pts_us: list[int] = []
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            pts_us.append(round(cap.get(cv2.CAP_PROP_POS_MSEC) * 1000.0))
            frames.append(np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))
    finally:
        cap.release()
    if not frames:
        raise DatasetError(f"{p}: the video has no frames that OpenCV can decode")
    if t_us is None:
        side = next(
            (q for q in (p.with_suffix(".txt"), p.parent / "timestamps.txt") if q.is_file()),
            None,
        )
        if side is not None:
            t_us = [int(t) for t in read_timestamps(side)[1]]
            source = str(side)
        elif len(pts_us) > 1 and all(b > a for a, b in itertools.pairwise(pts_us)):
            # Presentation times, on a clock that starts at the first frame.
            t_us = [t - pts_us[0] for t in pts_us]
            source = "the container"
        else:
            # No usable presentation times: the nominal frame rate.
            t_us = [round(i * 1e6 / fps) for i in range(len(frames))]
            source = "the frame rate"
    else:
        source = "t_us"
    times = [int(t) for t in t_us]
    if len(times) != len(frames):
        raise DatasetError(f"{p}: {len(frames)} frames but {len(times)} timestamps (from {source})")
    return frames, times


def load_rgb(
    path: PathLike, t_us: Sequence[int] | None = None
) -> tuple[list[npt.NDArray[np.uint8]], list[int]]:
    """RGB frames and times from a FRESH-layout folder (:func:`load_rgb_folder`) or a
    video file (:func:`load_rgb_video`)."""
    p = Path(path)
    if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
        return load_rgb_video(p, t_us)
    if t_us is not None:
        raise FreshValueError("rgb_t_us applies to a video; a folder has its timestamps.txt")
    return load_rgb_folder(p)


class Session:
    """A capture session; iterate over it to get :class:`Pair` objects.

    Parameters
    ----------
    width, height : int
        Event sensor size in pixels; pushed events outside it are rejected.
    window_us : int
        Window length Δτ in µs (default one 30 fps frame period).
    t0_us : int
        Start of window 0 in µs on the sensor clock.
    mode : str
        Event-frame mode, as :func:`fresh.events.frames` (``"fresh"``, ``"count"``, ...).
    contrast : int
        Grey-level step per net event of the 8-bit modes.
    percentile : float, optional
        Clip percentile of ``"normalized"`` frames.
    full_policy : {"block", "drop"}
        When the ring is full: block the producer, or drop the newest events (counted).
    late_policy : {"fold", "drop"}
        Events earlier than the current window: fold into it (time clamped), or drop.
    capacity : int
        Ring capacity in events (rounded up to a power of two).
    pair_queue : int
        Pairs built ahead of the consumer.
    record : path, optional
        Record the session to this MCAP file.
    calibration : path or fresh.calibration.Calibration, optional
        Applies its event → RGB warp when binning, frames of the RGB size.
    warp : (2, 3) array, optional
        Event → frame affine warp (overrides the calibration's).
    frame_size : (width, height), optional
        Event-frame size (default the sensor size, or the calibration's RGB size).
    """

    def __init__(
        self,
        width: int,
        height: int,
        window_us: int = 33_333,
        t0_us: int = 0,
        mode: str = "fresh",
        *,
        contrast: int = 127,
        percentile: float | None = None,
        full_policy: FullPolicy = "block",
        late_policy: LatePolicy = "fold",
        capacity: int = 1 << 22,
        pair_queue: int = 4,
        record: PathLike | None = None,
        calibration: Any = None,
        warp: npt.ArrayLike | None = None,
        frame_size: tuple[int, int] | None = None,
        _native: _fresh.CaptureSession | None = None,
        _playback: list[Pair] | None = None,
    ) -> None:
        self.width = width
        self.height = height
        self.window_us = window_us
        self._playback = _playback
        self._native: _fresh.CaptureSession | None
        if _playback is not None:
            self._native = None
            return
        if _native is None:
            settings = _settings(
                width=width,
                height=height,
                window_us=window_us,
                t0_us=t0_us,
                mode=mode,
                contrast=contrast,
                percentile=percentile,
                full_policy=full_policy,
                late_policy=late_policy,
                capacity=capacity,
                pair_queue=pair_queue,
                record=record,
                calibration=calibration,
                warp=warp,
                frame_size=frame_size,
            )
            _native = _fresh.CaptureSession(settings)
        self._native = _native

    # ------------------------------------------------------------------ constructors

    @classmethod
    def replay(
        cls,
        events: PathLike | npt.ArrayLike,
        rgb_dir: PathLike | None = None,
        *,
        rgb_frames: Sequence[npt.ArrayLike] | None = None,
        rgb_t_us: Sequence[int] | None = None,
        realtime: bool = False,
        speed: float = 1.0,
        width: int | None = None,
        height: int | None = None,
        **kwargs: Any,
    ) -> Session:
        """Replays an event file (any format of :func:`fresh.events.read`) or array.

        Parameters
        ----------
        events : path or EVENT_DTYPE array
            The events, sorted or nearly so.
        rgb_dir : path, optional
            A FRESH-layout folder of RGB frames, or a video file (:func:`load_rgb`).
        rgb_frames, rgb_t_us : optional
            RGB frames (H×W×3 uint8) and their exposure times in µs, instead of a folder.
            With a video, ``rgb_t_us`` alone gives its frame times.
        realtime : bool
            Pace the events on the wall clock (``speed`` sensor seconds per second);
            otherwise as fast as the ring takes them.
        width, height : int, optional
            Sensor size (default the file's, else the events' extent).
        **kwargs
            The settings of :class:`Session`.
        """
        from fresh import events as fev

        if isinstance(events, (str, os.PathLike)):
            rec = fev.read(events, width=width, height=height)
            arr = rec.events
            width = width if width is not None else rec.width
            height = height if height is not None else rec.height
        else:
            arr = fev._as_events(events, None, None, None, None)
        if width is None or height is None:
            if len(arr) == 0:
                raise FreshValueError("width and height are needed for an empty event stream")
            width = int(arr["x"].max()) + 1 if width is None else width
            height = int(arr["y"].max()) + 1 if height is None else height
        frames: list[npt.ArrayLike] = []
        times: list[int] = []
        if rgb_dir is not None:
            if rgb_frames is not None:
                raise FreshValueError("pass rgb_dir or rgb_frames, not both")
            f, t = load_rgb(rgb_dir, rgb_t_us)
            frames, times = list(f), t
        elif rgb_frames is not None:
            if rgb_t_us is None:
                raise FreshValueError("rgb_frames need rgb_t_us")
            frames = [np.ascontiguousarray(f, dtype=np.uint8) for f in rgb_frames]
            times = [int(t) for t in rgb_t_us]
        settings = _settings(width=width, height=height, **_settings_kwargs(kwargs))
        native = _fresh.CaptureSession.replay(
            settings, arr, frames, times, speed=speed if realtime else None
        )
        return cls(width, height, kwargs.get("window_us", 33_333), _native=native)

    @classmethod
    def synthetic(
        cls,
        width: int,
        height: int,
        *,
        rate_hz: int,
        duration_us: int,
        seed: int = 0,
        t_start_us: int = 0,
        bar_speed_px_per_s: float | None = None,
        bar_width_px: int | None = None,
        rgb_period_us: int | None = None,
        rgb_channels: int = 3,
        realtime: bool = False,
        speed: float = 1.0,
        **kwargs: Any,
    ) -> Session:
        """A session fed by the seeded synthetic sensor of the Rust core.

        Events at ``rate_hz`` per second of sensor time for ``duration_us`` µs from
        ``t_start_us``: a vertical bar (``bar_width_px`` wide, moving at
        ``bar_speed_px_per_s``) sweeps the sensor; optional grey RGB frames every
        ``rgb_period_us`` µs. Same seed, same stream.
        """
        settings = _settings(width=width, height=height, **_settings_kwargs(kwargs))
        native = _fresh.CaptureSession.synthetic(
            settings,
            rate_hz=rate_hz,
            duration_us=duration_us,
            seed=seed,
            t_start_us=t_start_us,
            bar_speed_px_per_s=bar_speed_px_per_s,
            bar_width_px=bar_width_px,
            rgb_period_us=rgb_period_us,
            rgb_channels=rgb_channels,
            speed=speed if realtime else None,
        )
        return cls(width, height, kwargs.get("window_us", 33_333), _native=native)

    @classmethod
    def replay_mcap(cls, path: PathLike) -> Session:
        """Plays back a recording (``record=``): the very pairs that were delivered.

        Pairs come out bit-exact (event frames, RGB frames, window statistics). The
        recorded events are in :attr:`recorded_events`, the settings in
        :attr:`recorded_config`.
        """
        config_json, events, pairs = _fresh.read_capture_recording(os.fspath(path))
        config: dict[str, Any] = json.loads(config_json) if config_json else {}
        s = cls(
            int(config.get("sensor_width", 0)),
            int(config.get("sensor_height", 0)),
            int(config.get("window_us", 33_333)),
            _playback=[Pair._from_tuple(t) for t in pairs],
        )
        s.recorded_events = events
        s.recorded_config = config
        return s

    recorded_events: npt.NDArray[Any] | None = None
    """Events of a played-back recording (EVENT_DTYPE), else None."""
    recorded_config: dict[str, Any] | None = None
    """Settings of a played-back recording, else None."""

    # ------------------------------------------------------------------ producer side

    def _live(self) -> _fresh.CaptureSession:
        if self._native is None:
            raise FreshValueError("a played-back recording accepts no pushes")
        return self._native

    def push_events(
        self,
        events: npt.ArrayLike | None = None,
        *,
        t: npt.ArrayLike | None = None,
        x: npt.ArrayLike | None = None,
        y: npt.ArrayLike | None = None,
        p: npt.ArrayLike | None = None,
    ) -> tuple[int, int]:
        """Pushes a batch of events in arrival order (EVENT_DTYPE arrays are borrowed).

        Returns ``(accepted, dropped)``; with ``full_policy="block"`` this waits while
        the ring is full — except when this thread is the one that collects the pairs
        and the worker is waiting for it: then it raises
        :class:`fresh.exceptions.CaptureWouldBlockError` (its ``accepted`` events went
        in; collect pairs, then push the rest) instead of hanging. Events outside the
        sensor reject the whole batch.
        """
        from fresh.events import _as_events

        arr = _as_events(events, t, x, y, p)
        return self._live().push_events(arr)

    def push_rgb(self, frame: npt.ArrayLike, t_us: int) -> None:
        """Publishes an RGB frame (H×W×3 uint8, copied) exposed at ``t_us`` µs."""
        arr = np.ascontiguousarray(frame)
        if arr.dtype != np.uint8:
            raise FreshValueError(f"rgb frame must be uint8, got {arr.dtype}")
        self._live().push_rgb(arr, int(t_us))

    def close(self) -> None:
        """The source is finished: remaining windows are delivered, then iteration ends."""
        if self._native is not None:
            self._native.close()

    def stop(self) -> None:
        """Stops at once, discarding undelivered windows, and joins the threads."""
        if self._native is not None:
            self._native.stop()
        elif self._playback is not None:
            self._playback.clear()

    # ------------------------------------------------------------------ consumer side

    def next_pair(self, timeout_s: float | None = None) -> Pair | None:
        """The next pair, or None once the source ended and all windows were delivered.

        Raises ``TimeoutError`` if ``timeout_s`` seconds pass without a pair.
        """
        if self._native is None:
            return self._playback.pop(0) if self._playback else None
        t = self._native.next_pair(timeout_s)
        return None if t is None else Pair._from_tuple(t)

    def __iter__(self) -> Iterator[Pair]:
        while True:
            p = self.next_pair()
            if p is None:
                return
            yield p

    def stats(self) -> CaptureStats:
        """Totals so far (see :class:`CaptureStats`)."""
        if self._native is None:
            return CaptureStats(0, 0, 0, 0, 0, 0, 0, 0)
        return CaptureStats(**self._native.stats())

    def __enter__(self) -> Session:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Undelivered windows are discarded; a recording holds the delivered pairs.
        self.close()
        self.stop()


_SETTING_DEFAULTS: dict[str, Any] = {
    "window_us": 33_333,
    "t0_us": 0,
    "mode": "fresh",
    "contrast": 127,
    "percentile": None,
    "full_policy": "block",
    "late_policy": "fold",
    "capacity": 1 << 22,
    "pair_queue": 4,
    "record": None,
    "calibration": None,
    "warp": None,
    "frame_size": None,
}


def _settings_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    unknown = set(kwargs) - set(_SETTING_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown session settings: {', '.join(sorted(unknown))}")
    return {**_SETTING_DEFAULTS, **kwargs}
