"""The FRESH per-frame pipeline: detection with temporal gating, landmarks per channel,
the four synthetic-only methods of the paper and its two test-time-adapted baselines.

Per frame pair (RGB, event): the event detector gives a box, gated by the paper's Alg. 1
(:class:`fresh.geometry.BoxGate`; the RGB detector is the fallback while the event
detector is weak at the start of a sequence); the same box crops both images; each
channel's landmark network gives keypoints (and, for the uncertainty, Q Monte-Carlo
dropout samples from its MC twin); then

- ``rgb-only`` and ``event-only``: RANSAC + EPnP on one channel;
- ``ransac-fusion-prime`` (the paper's RANSAC-fusion'): RANSAC over both channels'
  correspondences concatenated against the duplicated landmarks;
- ``ransac-fusion``: the CMKD check, and the channel of lower uncertainty when the
  channels disagree (:func:`fresh.geometry.fuse`);
- ``ransac-fusion-track`` (beyond the paper, :mod:`fresh.track`; ``rgb-only-track`` and
  ``event-only-track`` the same on one channel): RANSAC-fusion's
  channel choice with a pose tracker's prior (keypoints far from where the prediction
  puts their landmark are left out; a symmetric target's relabelling closest to the
  prediction is used), its pose entering the tracker with a covariance from its inliers
  and the MC-dropout uncertainty; the record is the tracker's state, so every frame after
  the first measurement has a pose. It runs in frame order after the other methods;
- ``rgb-uda`` and ``event-zeta`` (the paper's RGB-UDA and Event-ζ baselines): ``rgb-only``
  and ``event-only`` with a landmark network adapted to the unlabelled test images
  (:data:`fresh.models.ADAPTED_METHODS`; ``PipelineModels.landmarks_rgb_uda`` and
  ``landmarks_event_zeta``, from a folder of adapted models). Run when asked for only.

:class:`MultiPipeline` runs RANSAC-fusion over any number of aligned cameras (one box,
one ``K``), each camera with its own networks (:func:`fresh.geometry.fuse_channels`);
with an RGB and an event camera it gives ``ransac-fusion``'s records.

One inference pass serves every method. Every choice of the method is an option of
:class:`PipelineOptions`: the defaults are the paper's hyperparameters with the fast
RANSAC preset; :meth:`PipelineOptions.paper` is exactly what the paper ran (OpenCV's
RANSAC included) and :meth:`PipelineOptions.authors_code` the authors' code's values.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from fresh import geometry
from fresh import track as ftrack
from fresh.exceptions import FreshValueError

if TYPE_CHECKING:
    from fresh.models import Detector, LandmarkRegressor

__all__ = [
    "ADAPTED_METHODS",
    "ALL_METHODS",
    "DEFAULT_METHODS",
    "LANDMARK_TOLERANCE_MM",
    "METHODS",
    "TRACKED",
    "TRACK_METHODS",
    "Camera",
    "Detection",
    "FrameInputs",
    "FrameRecord",
    "MultiPipeline",
    "MultiRecord",
    "Pipeline",
    "PipelineModels",
    "PipelineOptions",
    "check_adapted_models",
    "check_landmark_agreement",
]

METHODS = ("rgb-only", "event-only", "ransac-fusion-prime", "ransac-fusion")
"""The paper's four synthetic-only methods."""
TRACKED = {
    "rgb-only-track": "rgb-only",
    "event-only-track": "event-only",
    "ransac-fusion-track": "ransac-fusion",
}
"""The tracked methods (:mod:`fresh.track`) and the per-frame method each builds on."""
TRACK_METHODS = tuple(TRACKED)
ADAPTED_METHODS = ("rgb-uda", "event-zeta")
"""The paper's test-time-adapted baselines, RGB-UDA and Event-ζ: ``rgb-only`` and
``event-only`` with landmark networks fine-tuned on the unlabelled test images (they
need adapted models, :data:`fresh.models.ADAPTED_ROLES`)."""
DEFAULT_METHODS = METHODS + TRACK_METHODS
"""What runs unless told otherwise: the paper's four and the tracked ones."""
ALL_METHODS = DEFAULT_METHODS + ADAPTED_METHODS
Method = Literal[
    "rgb-only",
    "event-only",
    "ransac-fusion-prime",
    "ransac-fusion",
    "rgb-only-track",
    "event-only-track",
    "ransac-fusion-track",
    "rgb-uda",
    "event-zeta",
]
_ADAPTED = {  # method → (its network's PipelineModels field, its channel)
    "rgb-uda": ("landmarks_rgb_uda", "rgb"),
    "event-zeta": ("landmarks_event_zeta", "event"),
}
_ADAPTED_FIELDS = tuple(name for name, _ in _ADAPTED.values())


@dataclass(frozen=True)
class Detection:
    """What :meth:`Pipeline.detect` found for one frame: the raw event (and RGB)
    detections, the gated box, and the detection time."""

    event: Any
    rgb: Any
    gated: Any
    times_s: dict[str, float]


@dataclass(frozen=True)
class PipelineOptions:
    """Every choice of the method: the paper's hyperparameters by default, with the fast
    RANSAC preset (:meth:`paper` sets the paper's RANSAC too).

    Attributes
    ----------
    alpha : float
        CMKD threshold factor: the channels disagree when CMKD > alpha × box diagonal.
    k_sigma : float
        Uncertainty = k_sigma × std of the MC samples (paper 3, authors' code 2).
    aggregation : {"mean", "median"}
        Pooling of the per-landmark uncertainties (paper: mean of x and y per landmark,
        then mean; authors' code: median).
    mc_samples : int
        Q, the MC-dropout samples per channel and frame (paper 32).
    mc : {"always", "on_disagreement"}
        Sample every frame (the uncertainty curves of the paper's plots), or only when
        CMKD says the channels disagree (faster; the decision is the same).
    score_threshold, iou_threshold : float
        Alg. 1 (0.98, 0.6).
    rgb_fallback : bool
        Use the RGB detector while the event detector has had no strong detection.
    rgb_only_box : {"gated", "rgb"}
        The box ``rgb-only`` crops with: the event-gated one, as in the paper (one box
        serves both channels), or the RGB detector's own (an RGB-only system).
    threshold_px : float
        RANSAC reprojection threshold (20 px).
    preset : {"fast", "paper", "fixed-10k"}
        RANSAC preset of :func:`fresh.geometry.ransac_pnp` (``"paper"``: OpenCV's
        ``solvePnPRansac`` with EPnP and its success rule, as the paper ran it;
        ``"fast"``: P3P + LO, adaptive, successes only beyond chance).
    seed : int
        RANSAC seed.
    mc_seed : int or None
        Seed of the MC-dropout masks: frame ``i``'s masks of each channel are drawn from
        ``(mc_seed, i, channel)``, so the same inputs, models and seed give the same
        records whatever the worker count; ``None``: unseeded masks (no session per
        frame, a few tens of ms faster per MC frame).
    track : fresh.track.TrackerOptions
        The tracker of the tracked methods (``*-track``).
    track_n_sigma : float
        Its prior keeps a keypoint within ``threshold_px + track_n_sigma · σ`` of where
        the prediction projects the landmark (σ the projection's standard deviation).
    frame_interval_us : int
        Time between frames that carry no time of their own (a dataset sequence; the
        capture path gives τ_n), µs: 33,333 (30 Hz).
    """

    alpha: float = 0.2
    k_sigma: float = 3.0
    aggregation: Literal["mean", "median"] = "mean"
    mc_samples: int = 32
    mc: Literal["always", "on_disagreement"] = "always"
    score_threshold: float = 0.98
    iou_threshold: float = 0.6
    rgb_fallback: bool = True
    rgb_only_box: Literal["gated", "rgb"] = "gated"
    threshold_px: float = 20.0
    preset: str = "fast"
    seed: int = 0
    mc_seed: int | None = 0
    track: ftrack.TrackerOptions = field(default_factory=ftrack.TrackerOptions)
    track_n_sigma: float = 3.0
    frame_interval_us: int = 33_333

    def __post_init__(self) -> None:
        checks: list[tuple[str, Any, tuple[Any, ...]]] = [
            ("aggregation", self.aggregation, ("mean", "median")),
            ("mc", self.mc, ("always", "on_disagreement")),
            ("rgb_only_box", self.rgb_only_box, ("gated", "rgb")),
            ("preset", self.preset, tuple(geometry.PRESETS)),
        ]
        for name, value, allowed in checks:
            if value not in allowed:
                raise FreshValueError(f"{name}: {value!r}, expected one of {list(allowed)}")
        if self.mc_samples < 2:
            raise FreshValueError(f"mc_samples: {self.mc_samples}, must be ≥ 2")
        if self.frame_interval_us <= 0:
            raise FreshValueError(f"frame_interval_us: {self.frame_interval_us}, must be > 0")
        for name in ("alpha", "k_sigma", "threshold_px", "track_n_sigma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise FreshValueError(f"{name}: {v}, must be finite and positive")

    @classmethod
    def paper(cls, **overrides: Any) -> PipelineOptions:
        """Exactly what the paper ran: its hyperparameters (α 0.2, k 3, mean, Q 32,
        Alg. 1 at 0.98 / 0.6 with the RGB fallback, one event-gated box for both
        channels) and OpenCV's RANSAC with its success rule (preset ``paper``)."""
        return replace(cls(preset="paper"), **overrides)

    @classmethod
    def authors_code(cls, **overrides: Any) -> PipelineOptions:
        """The values of the authors' public code (k = 2, median)."""
        return replace(cls(k_sigma=2.0, aggregation="median"), **overrides)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PipelineModels:
    """The networks of one target. ``detector_rgb`` (fallback, Table 1), the MC twins
    (``ransac-fusion``) and the adapted landmark networks (``rgb-uda``, ``event-zeta``;
    :meth:`with_adapted`) are optional."""

    detector_event: Any
    landmarks_rgb: Any
    landmarks_event: Any
    detector_rgb: Any | None = None
    landmarks_rgb_mc: Any | None = None
    landmarks_event_mc: Any | None = None
    landmarks_rgb_uda: Any | None = None
    """``rgb-uda``'s RGB landmark network, adapted to the test images."""
    landmarks_event_zeta: Any | None = None
    """``event-zeta``'s event landmark network, adapted to the test images."""

    @classmethod
    def default(
        cls, target: str, *, threads: int | None = None, mc_dropout: str = "head"
    ) -> PipelineModels:
        """The models shipped with fresh for ``target``; ``mc_dropout`` chooses the MC
        twins (:data:`fresh.models.MC_DROPOUT_CHOICES`: ``"head"``, dropout on the head's
        input, by default; ``"trained"``, the masks where the nets were trained with
        dropout, as the paper samples)."""
        from fresh import models

        def load(channel: str, kind: str, mc: bool = False) -> Any:
            return models.load_default(
                target,
                channel,  # type: ignore[arg-type]
                kind,  # type: ignore[arg-type]
                mc,
                threads=threads,
                mc_dropout=mc_dropout,  # type: ignore[arg-type]
            )

        def optional(channel: str, kind: str, mc: bool = False) -> Any | None:
            try:
                return load(channel, kind, mc)
            except FreshValueError:
                return None

        return cls(
            detector_event=load("event", "detector"),
            landmarks_rgb=load("rgb", "landmarks"),
            landmarks_event=load("event", "landmarks"),
            detector_rgb=optional("rgb", "detector"),
            landmarks_rgb_mc=optional("rgb", "landmarks", True),
            landmarks_event_mc=optional("event", "landmarks", True),
        )

    @classmethod
    def from_dir(
        cls, directory: Any, target: str, *, threads: int | None = None, mc_dropout: str = "head"
    ) -> PipelineModels:
        """The models of ``target`` in a folder laid out like the shipped one (an
        ``index.json`` listing ONNX files and their metadata); ``mc_dropout`` as for
        :meth:`default`."""
        from pathlib import Path

        from fresh import models

        infos = models.list_models(Path(directory))
        roles = models.model_roles(infos, target, mc_dropout, where=str(directory))
        loaded: dict[str, Any] = {}
        for role, info in roles.items():
            assert info.path is not None  # model_roles keeps files only
            net = models.Detector if info.kind == "detector" else models.LandmarkRegressor
            loaded[role] = net(info.path, threads=threads)
        return cls(**loaded)

    @classmethod
    def load(
        cls,
        directory: Any | None,
        target: str,
        *,
        threads: int | None = None,
        mc_dropout: str = "head",
        adapted: Any | None = None,
    ) -> PipelineModels:
        """:meth:`from_dir` of ``directory``, or :meth:`default` when it is ``None``;
        with ``adapted``, a folder of adapted models, :meth:`with_adapted` of it."""
        if directory is None:
            models = cls.default(target, threads=threads, mc_dropout=mc_dropout)
        else:
            models = cls.from_dir(directory, target, threads=threads, mc_dropout=mc_dropout)
        if adapted is not None:
            models = models.with_adapted(adapted, target, threads=threads)
        return models

    def with_adapted(
        self, directory: Any, target: str, *, threads: int | None = None
    ) -> PipelineModels:
        """These models with the adapted landmark networks of ``target`` found in
        ``directory`` (a models folder with an ``index.json``;
        :func:`fresh.models.adapted_roles`): ``landmarks_rgb_uda`` and
        ``landmarks_event_zeta``, each where the folder has one. Raises naming the
        folder, the target and what it has when it has none."""
        from pathlib import Path

        from fresh import models

        infos = models.list_models(Path(directory))
        roles = models.adapted_roles(infos, target, where=str(directory))
        loaded: dict[str, Any] = {}
        for role, info in roles.items():
            assert info.path is not None  # adapted_roles keeps files only
            loaded[role] = models.LandmarkRegressor(info.path, threads=threads)
        return replace(self, **loaded)

    def describe(self) -> dict[str, str | None]:
        """Model paths for a run manifest (the adapted networks where there are some)."""
        return {
            k: (None if v is None else str(getattr(v, "path", v)))
            for k, v in vars(self).items()
            if v is not None or k not in _ADAPTED_FIELDS
        }


@dataclass(frozen=True)
class FrameInputs:
    """One frame pair: RGB (H×W×3 uint8, RGB order) and event frame (H×W uint8)."""

    rgb: npt.NDArray[np.uint8]
    event: npt.NDArray[np.uint8]
    index: int = 0
    t_us: int | None = None

    @classmethod
    def from_pair(cls, pair: Any) -> FrameInputs:
        """The inputs of a :class:`fresh.capture.Pair` (index = window number, t_us =
        τ_n). The session must make uint8 event frames (mode ``fresh`` or ``folded``, as
        the models expect) and carry RGB."""
        if pair.rgb is None:
            raise FreshValueError(
                f"pair {pair.index} (t = {pair.t_us} µs) has no RGB frame: attach an RGB "
                "source, or skip the windows before the first frame"
            )
        ev = np.asarray(pair.event_frame)
        if ev.dtype != np.uint8 or ev.ndim != 2:
            raise FreshValueError(
                f"pair {pair.index}: the pipeline needs (H, W) uint8 event frames (capture "
                f'mode "fresh" or "folded"), got {ev.dtype} {ev.shape}'
            )
        rgb = np.asarray(pair.rgb)
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        return cls(rgb, ev, index=int(pair.index), t_us=int(pair.t_us))


@dataclass
class FrameRecord:
    """What one method made of one frame (one line of ``predictions.jsonl``)."""

    frame: int
    method: str
    success: bool
    status: str
    rotation: list[float] | None
    translation: list[float] | None
    inliers_rgb: int
    inliers_event: int
    rmse_px: float | None
    bbox: list[float]
    score: float
    box_source: str
    branch: str
    reason: str = ""
    cmkd_px: float | None = None
    cmkd_threshold_px: float | None = None
    u_rgb: float | None = None
    u_event: float | None = None
    event_bbox_raw: list[float] | None = None
    event_score_raw: float | None = None
    rgb_bbox: list[float] | None = None
    rgb_score: float | None = None
    keypoints_rgb: list[float] | None = None
    keypoints_event: list[float] | None = None
    t_us: int | None = None
    times_s: dict[str, float] = field(default_factory=dict)
    """Seconds per stage of the frame: ``detection``, ``landmarks`` (both nets; with
    :attr:`Pipeline.one_pass`, the twins' runs that also draw the MC samples),
    ``mc_sampling`` (the MC runs not done with the landmarks, and the uncertainties),
    ``fusion`` (this method's RANSAC), ``tracking`` (a tracked method's filter step)."""
    track_event: str | None = None
    """A tracked method (``*-track``): what the tracker did (:data:`fresh.track.TrackEvent`)."""
    track_covariance: list[float] | None = None
    """A tracked method (``*-track``): the pose's 6×6 covariance over ``[δθ rad, δt mm]``,
    row-major."""
    track_mahalanobis2: float | None = None
    """A tracked method (``*-track``): squared Mahalanobis distance of the frame's measurement to
    the prediction."""
    track_measured: bool | None = None
    """A tracked method (``*-track``): whether the frame's prior-filtered RANSAC gave a pose."""
    track_relabelling: int | None = None
    """A tracked method (``*-track``): the symmetric relabelling used (0 the identity)."""
    track_confirmed: bool | None = None
    """A tracked method (``*-track``): whether the track is confirmed after the frame
    (:attr:`fresh.track.TrackerOptions.confirm_after`); a tentative track's prediction
    is not the next frame's prior."""
    track_smoothed: bool | None = None
    """A tracked method (``*-track``): the pose is the offline smoother's (``fresh run
    --smooth``), not the causal filter's."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _f(v: Any) -> float | None:
    return None if v is None else float(v)


def _has_area(box: Any) -> bool:
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    return bool(len(b) == 4 and b[2] > b[0] and b[3] > b[1])


def _l(v: Any) -> list[float] | None:
    return None if v is None else [float(x) for x in np.asarray(v).reshape(-1)]


def check_adapted_models(methods: Iterable[str], models: Any) -> None:
    """Raises :class:`FreshValueError` when one of ``methods`` is an adapted method
    (:data:`ADAPTED_METHODS`) whose network ``models`` lacks (a
    :class:`PipelineModels`, or a mapping of role to model or path), saying how to get
    one."""
    have = models if isinstance(models, Mapping) else vars(models)
    missing = [m for m in ADAPTED_METHODS if m in methods and have.get(_ADAPTED[m][0]) is None]
    if not missing:
        return
    what = "; ".join(
        f"{m} needs an {_ADAPTED[m][1]} landmark network adapted to the test images "
        f"(PipelineModels.{_ADAPTED[m][0]})"
        for m in missing
    )
    how = " and ".join(f"`fresh adapt {m} ...`" for m in missing)
    raise FreshValueError(
        f"{what}. Adapt one with {how}, then pass the folder of adapted models: "
        "fresh run --models-adapted DIR (PipelineModels.load(..., adapted=DIR), "
        "PipelineModels.with_adapted)"
    )


LANDMARK_TOLERANCE_MM = 1.0
"""Largest difference (mm) between a landmark model's ``landmarks_3d`` and the
sequence's that :class:`Pipeline` accepts."""


def check_landmark_agreement(
    info: Any,
    landmarks_3d: npt.ArrayLike,
    *,
    tolerance_mm: float = LANDMARK_TOLERANCE_MM,
    what: str = "model",
) -> float | None:
    """Checks that a landmark model was trained for these landmarks.

    ``info`` is the model's :class:`fresh.models.ModelInfo` (or ``None``); its metadata
    key ``fresh.landmarks_3d`` lists the (Z, 3) model points it predicts, in mm. Returns
    the largest difference (mm), or ``None`` when the model declares no landmarks (it
    cannot be checked). Raises :class:`FreshValueError` naming the target, the largest
    difference and the landmark when it exceeds ``tolerance_mm``: keypoints of other
    points fed to PnP give wrong poses without a sign."""
    if info is None:
        return None
    raw = getattr(info, "extra", {}).get("landmarks_3d")
    if raw in (None, "", "[]"):
        return None
    try:
        declared = np.asarray(json.loads(raw) if isinstance(raw, str) else raw, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise FreshValueError(f"{what}: unreadable fresh.landmarks_3d metadata ({e})") from None
    ours = np.asarray(landmarks_3d, dtype=np.float64)
    target = getattr(info, "target", "?")
    if declared.shape != ours.shape:
        raise FreshValueError(
            f"{what} (target {target!r}) was trained for {declared.shape[0]} landmarks, "
            f"the sequence's labels have {ours.shape[0]}"
        )
    diff = np.linalg.norm(declared - ours, axis=1)
    worst = int(np.argmax(diff))
    if diff[worst] > tolerance_mm:
        names = getattr(info, "landmark_names", ()) or ()
        label = f"{worst} ({names[worst]})" if worst < len(names) else str(worst)
        raise FreshValueError(
            f"{what} (target {target!r}) was trained for other landmarks than the "
            f"sequence's labels: landmark {label} differs by {diff[worst]:.1f} mm "
            f"(tolerance {tolerance_mm:g} mm; model {np.round(declared[worst], 2).tolist()}, "
            f"labels {np.round(ours[worst], 2).tolist()}). Use models trained for this "
            "target, or override the check explicitly (fresh run --allow-landmark-mismatch, "
            "Pipeline(check_landmarks=False))"
        )
    return float(diff[worst])


class Pipeline:
    """The per-frame pipeline for one target; keeps the box gate's state across frames.

    Parameters
    ----------
    models : PipelineModels
    landmarks_3d : array_like, shape (Z, 3)
        The landmarks of the target's model frame, in the labels' unit (mm).
    K : array_like, shape (3, 3)
        Intrinsics of the aligned frames.
    options : PipelineOptions, optional
    methods : sequence of str, optional
        Which of :data:`ALL_METHODS` to run (default :data:`DEFAULT_METHODS`: the paper's
        four and the tracked ones; the adapted ones, :data:`ADAPTED_METHODS`, need the
        adapted networks in ``models``).
    check_landmarks : bool
        Refuse models whose ``landmarks_3d`` (the points they were trained to find)
        differ from ``landmarks_3d`` by more than ``landmark_tolerance_mm``
        (:func:`check_landmark_agreement`); ``False`` skips the check.
    landmark_tolerance_mm : float
        Default :data:`LANDMARK_TOLERANCE_MM` (1 mm).
    symmetries : sequence of permutations
        The target's landmark relabellings (:attr:`fresh.targets.Target.symmetries`), for
        the tracked methods' tie-breaker.
    keep_track_log : bool
        Keep each tracked method's measurements, for :meth:`smoothed` (offline; the log
        grows with the sequence).
    """

    def __init__(
        self,
        models: PipelineModels,
        landmarks_3d: npt.ArrayLike,
        K: npt.ArrayLike,
        *,
        options: PipelineOptions | None = None,
        methods: Sequence[str] | None = None,
        check_landmarks: bool = True,
        landmark_tolerance_mm: float = LANDMARK_TOLERANCE_MM,
        symmetries: Sequence[Sequence[int]] = (),
        keep_track_log: bool = False,
    ) -> None:
        self.models = models
        self.landmarks_3d = np.ascontiguousarray(landmarks_3d, dtype=np.float64)
        if self.landmarks_3d.ndim != 2 or self.landmarks_3d.shape[1] != 3:
            raise FreshValueError(
                f"landmarks_3d must have shape (Z, 3), got {self.landmarks_3d.shape}"
            )
        self.K = np.ascontiguousarray(K, dtype=np.float64)
        self.options = options or PipelineOptions()
        self.methods = tuple(DEFAULT_METHODS if methods is None else methods)
        unknown = [m for m in self.methods if m not in ALL_METHODS]
        if unknown:
            raise FreshValueError(f"unknown methods {unknown}; expected some of {ALL_METHODS}")
        # the per-frame methods, with those the tracked ones build on
        frame_methods = [m for m in self.methods if m not in TRACK_METHODS]
        for m in self.methods:
            if m in TRACKED and TRACKED[m] not in frame_methods:
                frame_methods.append(TRACKED[m])
        self._frame_methods = tuple(frame_methods)
        self.symmetries = tuple(tuple(int(i) for i in p) for p in symmetries)
        #: One tracker per tracked method asked for.
        self.trackers = {
            m: ftrack.PoseTracker(self.options.track) for m in self.methods if m in TRACKED
        }
        #: With ``keep_track_log``: each tracked method's ``(t_us, candidates)`` per frame.
        self.track_log: dict[str, list[tuple[int, list[ftrack.Measurement]]]] | None = (
            {m: [] for m in self.trackers} if keep_track_log else None
        )
        check_adapted_models(self._frame_methods, models)
        z = len(self.landmarks_3d)
        for name in ("landmarks_rgb", "landmarks_event", *_ADAPTED_FIELDS):
            net = getattr(models, name)
            n = getattr(getattr(net, "info", None), "num_landmarks", z)
            if n != z:
                raise FreshValueError(f"{name} predicts {n} landmarks but landmarks_3d has {z}")
        for name, channel in _ADAPTED.values():
            got = getattr(getattr(getattr(models, name), "info", None), "channel", channel)
            if got != channel:
                raise FreshValueError(f"{name} must be an {channel} model, got a {got} one")
        if check_landmarks:
            for name in (
                "landmarks_rgb",
                "landmarks_event",
                "landmarks_rgb_mc",
                "landmarks_event_mc",
                *_ADAPTED_FIELDS,
            ):
                check_landmark_agreement(
                    getattr(getattr(models, name), "info", None),
                    self.landmarks_3d,
                    tolerance_mm=landmark_tolerance_mm,
                    what=name,
                )
        if "ransac-fusion" in self._frame_methods and (
            models.landmarks_rgb_mc is None or models.landmarks_event_mc is None
        ):
            raise FreshValueError(
                "ransac-fusion needs the MC-dropout twins of both landmark networks"
            )
        #: Per channel (rgb, event): whether its keypoints and MC samples come from one
        #: run of the MC twin (a mask of ones, then the Q masks) instead of a run of each
        #: net: when MC is sampled on every frame and the twin is the deterministic net
        #: with a mask input (:meth:`fresh.models.LandmarkRegressor.is_mask_input_twin_of`,
        #: checked here on a probe crop). The records are the same either way.
        self.one_pass = (False, False)
        if "ransac-fusion" in self._frame_methods and self.options.mc == "always":
            self.one_pass = tuple(  # type: ignore[assignment]
                _one_pass(getattr(models, f"landmarks_{c}_mc"), getattr(models, f"landmarks_{c}"))
                for c in ("rgb", "event")
            )
        self.gate = geometry.BoxGate(self.options.score_threshold, self.options.iou_threshold)
        self._strong_event_seen = False

    def reset(self) -> None:
        """Starts a new sequence (forgets the gate's and the tracker's history)."""
        self.gate.reset()
        self._strong_event_seen = False
        for tracker in self.trackers.values():
            tracker.reset()
        if self.track_log is not None:
            for log in self.track_log.values():
                log.clear()

    def _ransac(
        self,
        points_2d: npt.NDArray[np.float64],
        channels: Any = None,
        ids: npt.NDArray[np.int64] | None = None,
    ) -> Any:
        if ids is None:
            ids = np.arange(len(self.landmarks_3d))
            if channels is not None:
                ids = np.concatenate([ids, ids])
        l3 = self.landmarks_3d[ids]
        o = self.options
        return geometry.ransac_pnp(
            points_2d,
            l3,
            self.K,
            channels=channels,
            landmark_ids=ids,
            threshold_px=o.threshold_px,
            preset=o.preset,  # type: ignore[arg-type]
            seed=o.seed,
        )

    def process(self, frame: FrameInputs) -> dict[str, FrameRecord]:
        """Runs every method on one frame pair; returns a record per method. Call in
        frame order (the gate and the tracker carry state across frames)."""
        return self.track(self.estimate(frame, self.detect(frame)))

    def detect(self, frame: FrameInputs) -> Detection:
        """The sequential stage of a frame: detection and the temporal box gate (Alg. 1),
        which depends on the frames before. Call in frame order."""
        o = self.options
        m = self.models
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        det_e = m.detector_event.detect(frame.event)
        det_r = m.detector_rgb.detect(frame.rgb) if m.detector_rgb is not None else None
        times["detection"] = time.perf_counter() - t0
        ev_box = det_e.box if det_e.box is not None else np.zeros(4)
        ev_score = det_e.score
        fb_box = fb_score = None
        if (
            o.rgb_fallback
            and det_r is not None
            and det_r.box is not None
            and not self._strong_event_seen
        ):
            fb_box, fb_score = det_r.box, det_r.score
        gated = self.gate.update(ev_box, ev_score, fb_box, fb_score)
        if ev_score > o.score_threshold:
            self._strong_event_seen = True
        return Detection(det_e, det_r, gated, times)

    def estimate(self, frame: FrameInputs, detection: Detection) -> dict[str, FrameRecord]:
        """The independent stage of a frame, once :meth:`detect` gave its box: landmarks,
        MC sampling and every method's fusion. Frames may run in any order and on any
        thread (ONNX Runtime and the geometry core release the GIL)."""
        o = self.options
        m = self.models
        det_e, det_r, gated = detection.event, detection.rgb, detection.gated
        times = dict(detection.times_s)
        box = gated.bbox
        if not _has_area(box):
            return self._no_detection(frame, detection)

        t0 = time.perf_counter()
        # one pass of the MC twin per channel where it is the deterministic net
        # (self.one_pass): the keypoints and the MC samples together
        one_r, one_e = self.one_pass
        s_r = s_e = None
        if one_r:
            assert m.landmarks_rgb_mc is not None  # one_pass checked it
            lm_r, mc_r = m.landmarks_rgb_mc.predict_with_mc(
                frame.rgb, box, o.mc_samples, seed=self._mc_seed(frame.index, 0)
            )
            s_r = mc_r.samples
        else:
            lm_r = m.landmarks_rgb.predict(frame.rgb, box)
        if one_e:
            assert m.landmarks_event_mc is not None
            lm_e, mc_e = m.landmarks_event_mc.predict_with_mc(
                frame.event, box, o.mc_samples, seed=self._mc_seed(frame.index, 1)
            )
            s_e = mc_e.samples
        else:
            lm_e = m.landmarks_event.predict(frame.event, box)
        kp_r, kp_e = lm_r.keypoints, lm_e.keypoints
        # rgb-only (and rgb-uda) on the RGB detector's own box (an RGB-only system),
        # when asked for
        rgb_only_box = box
        if (
            o.rgb_only_box == "rgb"
            and det_r is not None
            and det_r.box is not None
            and _has_area(det_r.box)
        ):
            rgb_only_box = det_r.box
        kp_r_only = kp_r
        if rgb_only_box is not box and "rgb-only" in self._frame_methods:
            kp_r_only = m.landmarks_rgb.predict(frame.rgb, rgb_only_box).keypoints
        # the adapted networks' keypoints: rgb-uda on rgb-only's box, event-zeta on the
        # gated one
        kp_uda: Any = None
        kp_zeta: Any = None
        uda, zeta = m.landmarks_rgb_uda, m.landmarks_event_zeta
        if "rgb-uda" in self._frame_methods:
            assert uda is not None  # __init__ checked that the adapted nets are there
            kp_uda = uda.predict(frame.rgb, rgb_only_box).keypoints
        if "event-zeta" in self._frame_methods:
            assert zeta is not None
            kp_zeta = zeta.predict(frame.event, box).keypoints
        times["landmarks"] = time.perf_counter() - t0

        cmkd = geometry.cmkd(kp_r, kp_e)
        thr = geometry.cmkd_threshold(box, o.alpha)
        u_r = u_e = None
        t0 = time.perf_counter()
        if "ransac-fusion" in self._frame_methods and (o.mc == "always" or cmkd > thr):
            assert m.landmarks_rgb_mc is not None and m.landmarks_event_mc is not None
            if s_r is None:
                s_r = m.landmarks_rgb_mc.predict_mc(
                    frame.rgb, box, o.mc_samples, seed=self._mc_seed(frame.index, 0)
                ).samples
            if s_e is None:
                s_e = m.landmarks_event_mc.predict_mc(
                    frame.event, box, o.mc_samples, seed=self._mc_seed(frame.index, 1)
                ).samples
            u_r = geometry.channel_uncertainty(s_r, k_sigma=o.k_sigma, aggregation=o.aggregation)
            u_e = geometry.channel_uncertainty(s_e, k_sigma=o.k_sigma, aggregation=o.aggregation)
        times["mc_sampling"] = time.perf_counter() - t0

        common = {
            "frame": frame.index,
            "bbox": _l(box) or [],
            "score": float(gated.score),
            "box_source": gated.source,
            "cmkd_px": float(cmkd),
            "cmkd_threshold_px": float(thr),
            "u_rgb": _f(u_r),
            "u_event": _f(u_e),
            "event_bbox_raw": _l(det_e.box),
            "event_score_raw": float(det_e.score),
            "rgb_bbox": None if det_r is None else _l(det_r.box),
            "rgb_score": None if det_r is None else float(det_r.score),
            "keypoints_rgb": _l(kp_r),
            "keypoints_event": _l(kp_e),
            "t_us": frame.t_us,
        }
        out: dict[str, FrameRecord] = {}
        for method in self._frame_methods:
            t0 = time.perf_counter()
            reason = ""
            if method == "rgb-only":
                r, branch = self._ransac(kp_r_only), "rgb"
            elif method == "event-only":
                r, branch = self._ransac(kp_e), "event"
            elif method == "rgb-uda":
                r, branch = self._ransac(kp_uda), "rgb"
            elif method == "event-zeta":
                r, branch = self._ransac(kp_zeta), "event"
            elif method == "ransac-fusion-prime":
                r = self._ransac(np.concatenate([kp_r, kp_e]), [0] * len(kp_r) + [1] * len(kp_e))
                branch = "both"
            else:
                f = geometry.fuse(
                    self.landmarks_3d,
                    kp_r,
                    kp_e,
                    box,
                    self.K,
                    uncertainty_rgb=u_r,
                    uncertainty_event=u_e,
                    alpha=o.alpha,
                    k_sigma=o.k_sigma,
                    aggregation=o.aggregation,
                    threshold_px=o.threshold_px,
                    preset=o.preset,  # type: ignore[arg-type]
                    seed=o.seed,
                )
                r, branch, reason = f.pnp, f.branch, f.reason
            ipc = np.asarray(r.inliers_per_channel)
            n_rgb = int(ipc[0]) if len(ipc) > 0 else 0
            n_event = int(ipc[1]) if len(ipc) > 1 else 0
            if method in ("event-only", "event-zeta"):  # one channel: id 0 is the event one
                n_rgb, n_event = 0, n_rgb
            rec_times = dict(times, fusion=time.perf_counter() - t0)
            own = common
            if method in ("rgb-only", "rgb-uda"):
                kp = kp_r_only if method == "rgb-only" else kp_uda
                own = dict(common, keypoints_rgb=_l(kp))
                if rgb_only_box is not box:
                    own.update(bbox=_l(rgb_only_box), box_source="rgb-detector")
            elif method == "event-zeta":
                own = dict(common, keypoints_event=_l(kp_zeta))
            out[method] = FrameRecord(
                method=method,
                success=bool(r.success),
                status=str(r.status),
                rotation=_l(r.rotation) if r.success else None,
                translation=_l(r.translation) if r.success else None,
                inliers_rgb=n_rgb,
                inliers_event=n_event,
                rmse_px=_f(r.rmse_px),
                branch=branch,
                reason=reason,
                times_s=rec_times,
                **own,  # type: ignore[arg-type]
            )
        return out

    def _mc_seed(self, frame_index: int, channel: int) -> int | None:
        """The MC-mask seed of one frame and channel (0 RGB, 1 event), or ``None``."""
        return _mc_mask_seed(self.options.mc_seed, frame_index, channel)

    def _no_detection(self, frame: FrameInputs, detection: Detection) -> dict[str, FrameRecord]:
        """Failed records for a frame without a box to crop (no detector has found the
        target yet): status ``no_detection``, no pose, no keypoints."""
        det_e, det_r = detection.event, detection.rgb
        return {
            method: FrameRecord(
                frame=frame.index,
                method=method,
                success=False,
                status="no_detection",
                rotation=None,
                translation=None,
                inliers_rgb=0,
                inliers_event=0,
                rmse_px=None,
                bbox=[],
                score=float(detection.gated.score),
                box_source=detection.gated.source,
                branch="",
                reason="no detector has found the target yet: no box to crop",
                event_bbox_raw=_l(det_e.box),
                event_score_raw=float(det_e.score),
                rgb_bbox=None if det_r is None else _l(det_r.box),
                rgb_score=None if det_r is None else float(det_r.score),
                t_us=frame.t_us,
                times_s=dict(detection.times_s),
            )
            for method in self._frame_methods
        }

    def track(self, records: dict[str, FrameRecord]) -> dict[str, FrameRecord]:
        """The sequential stage after :meth:`estimate`: each method of
        :data:`TRACK_METHODS` asked for, from its per-frame method's record (the channels
        it used, their keypoints and uncertainties) and its tracker's prediction; returns
        the records of the methods asked for. Call in frame order."""
        if not self.trackers:
            return records
        out = {m: records[m] for m in self.methods if m in records}
        for method, tracker in self.trackers.items():
            out[method] = self._track_one(method, tracker, records[TRACKED[method]])
        return {m: out[m] for m in self.methods}

    def _track_one(self, method: str, tracker: ftrack.PoseTracker, fr: FrameRecord) -> FrameRecord:
        """One tracked record: the prior-filtered RANSAC over the channels ``fr`` used,
        its pose and covariance into ``tracker``, the filter's state out."""
        o = self.options
        t0 = time.perf_counter()
        t_us = fr.t_us if fr.t_us is not None else fr.frame * o.frame_interval_us
        # a tentative track's prediction rests on one pose, maybe a wrong one: it gates
        # the measurement (in the tracker) but is no prior for this frame's RANSAC yet
        prior = tracker.predict(t_us) if tracker.confirmed else None
        cands: list[ftrack.Measurement] = []
        r = None
        relabelling = None
        z = len(self.landmarks_3d)
        used = {"rgb": (0,), "event": (1,), "both": (0, 1)}.get(fr.branch, ())
        kp: dict[int, npt.NDArray[np.float64]] = {}
        for c, key in ((0, fr.keypoints_rgb), (1, fr.keypoints_event)):
            if c in used and key is not None:
                kp[c] = np.reshape(np.asarray(key, dtype=np.float64), (z, 2))
        if kp:
            keep = {c: np.ones(z, dtype=bool) for c in kp}
            projected = None
            if prior is not None:
                try:
                    projected = ftrack.project_with_covariance(
                        prior.rotation,
                        prior.translation,
                        prior.pose_covariance,
                        self.K,
                        self.landmarks_3d,
                    )
                except FreshValueError:
                    # the prediction puts landmarks behind the camera (a track coasting
                    # on a wrong velocity): no track, and no prior for this frame
                    tracker.reset()
                    projected = None
            if projected is not None:
                uv, cov = projected
                for c in kp:
                    if self.symmetries:
                        kp[c], relabelling = ftrack.closest_relabelling(kp[c], uv, self.symmetries)
                    keep[c] = ftrack.prior_keypoint_mask(
                        kp[c], uv, cov, threshold_px=o.threshold_px, n_sigma=o.track_n_sigma
                    )
                # a prior that leaves too few landmarks is no help: RANSAC sees them all
                if np.logical_or.reduce([keep[c] for c in kp]).sum() < 6:
                    keep = {c: np.ones(z, dtype=bool) for c in kp}
            ids = np.concatenate([np.flatnonzero(keep[c]) for c in kp])
            pts = np.concatenate([kp[c][keep[c]] for c in kp])
            chans = np.concatenate([np.full(int(keep[c].sum()), c) for c in kp])
            r = self._ransac(pts, chans if len(kp) > 1 else None, ids)
            if r.success:
                n_in = int(np.count_nonzero(r.inliers))
                us = [u for c, u in ((0, fr.u_rgb), (1, fr.u_event)) if c in kp]
                u = max((x for x in us if x is not None), default=None)
                sigma = ftrack.measurement_sigma_px(r.rmse_px, n_in, u, k_sigma=o.k_sigma)
                inlier_ids = np.unique(ids[np.asarray(r.inliers, dtype=bool)])
                try:
                    cov6 = ftrack.pose_covariance(
                        r.rotation, r.translation, self.K, self.landmarks_3d[inlier_ids], sigma
                    )
                    cands.append(ftrack.Measurement(r.rotation, r.translation, cov6))
                except FreshValueError:
                    pass  # inliers that do not constrain the pose: no measurement
        step = tracker.step(t_us, cands)
        if self.track_log is not None:
            self.track_log[method].append((t_us, cands))
        s = step.state
        counts = {0: 0, 1: 0}
        if r is not None:
            ipc = [int(v) for v in np.asarray(r.inliers_per_channel)]
            if len(kp) > 1:  # tagged by channel id
                counts.update(enumerate(ipc[:2]))
            else:  # one untagged channel: its count comes first
                counts[next(iter(kp))] = ipc[0] if ipc else 0
        return replace(
            fr,
            method=method,
            success=s is not None,
            # without a track, the per-frame record's failure says why (no_detection, ...)
            status=step.event if s is not None or fr.success else fr.status,
            rotation=None if s is None else _l(s.rotation),
            translation=None if s is None else _l(s.translation),
            inliers_rgb=counts[0],
            inliers_event=counts[1],
            rmse_px=None if r is None else _f(r.rmse_px),
            reason="" if s is not None else "no measurement has started the track yet",
            times_s=dict(fr.times_s, tracking=time.perf_counter() - t0),
            track_event=step.event,
            track_covariance=None if s is None else _l(s.pose_covariance),
            track_mahalanobis2=step.mahalanobis2,
            track_measured=bool(cands),
            track_relabelling=relabelling,
            track_confirmed=step.confirmed,
        )

    def smoothed(self, method: str) -> list[ftrack.TrackStep]:
        """The fixed-interval smoother (:func:`fresh.track.smooth`) over the frames a
        tracked method has seen since the last :meth:`reset`; needs ``keep_track_log``."""
        if self.track_log is None:
            raise FreshValueError("smoothed() needs a Pipeline made with keep_track_log=True")
        if method not in self.track_log:
            raise FreshValueError(f"{method!r} is not a tracked method of this pipeline")
        return ftrack.smooth(self.track_log[method], self.options.track)

    def run_live(
        self, session: Iterable[Any], *, workers: int = 1, skip_without_rgb: bool = True
    ) -> Iterator[dict[str, FrameRecord]]:
        """Runs on the pairs of a :class:`fresh.capture.Session` as they arrive (live
        push, replay or synthetic); records carry the window number as ``frame`` and τ_n
        as ``t_us``. Windows before the first RGB frame are skipped (or an error with
        ``skip_without_rgb=False``)."""
        pairs = (p for p in session if p.rgb is not None or not skip_without_rgb)
        yield from self.run((FrameInputs.from_pair(p) for p in pairs), workers=workers)

    def run(
        self, frames: Iterable[FrameInputs], *, workers: int = 1
    ) -> Iterator[dict[str, FrameRecord]]:
        """Processes frames in order (a sequence, or pairs from a capture session) and
        yields their records in order.

        ``workers`` > 1: detection and gating run in the calling thread, frame after
        frame; the rest of each frame (:meth:`estimate`) runs on a pool of that many
        threads, at most ``2 × workers`` frames ahead of the consumer. Give the models
        one ONNX Runtime thread each then (``PipelineModels.default(..., threads=1)``),
        or the pool and ONNX Runtime's own threads fight for the cores.
        """
        if workers < 1:
            raise FreshValueError(f"workers must be >= 1, got {workers}")
        if workers == 1:
            for f in frames:
                yield self.process(f)
            return
        from collections import deque
        from concurrent.futures import Future, ThreadPoolExecutor

        with ThreadPoolExecutor(workers, thread_name_prefix="fresh-pipeline") as pool:
            pending: deque[Future[dict[str, FrameRecord]]] = deque()
            try:
                for f in frames:
                    pending.append(pool.submit(self.estimate, f, self.detect(f)))
                    while len(pending) >= 2 * workers:
                        yield self.track(pending.popleft().result())
                while pending:
                    yield self.track(pending.popleft().result())
            finally:
                for fut in pending:
                    fut.cancel()


# --- any number of aligned cameras ---------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """One camera of a :class:`MultiPipeline`.

    Attributes
    ----------
    name : str
        How the images, the records and the fusion's reasons call it (unique).
    kind : {"rgb", "event"}
        What it gives: H×W×3 RGB frames or H×W event frames; its models must read that.
    landmarks : fresh.models.LandmarkRegressor
        Its landmark network (the keypoints).
    landmarks_mc : fresh.models.LandmarkRegressor, optional
        The network's MC-dropout twin (the uncertainty U); needed with two cameras or
        more.
    """

    name: str
    kind: Literal["rgb", "event"]
    landmarks: LandmarkRegressor
    landmarks_mc: LandmarkRegressor | None = None


@dataclass
class MultiRecord:
    """What :class:`MultiPipeline` made of one frame (the cameras' images at one time).

    ``keypoints`` (Z·2 values, row-major), ``uncertainties`` and ``inliers`` are keyed by
    camera name; ``cmkd_px`` is the N×N matrix of pairwise CMKDs in the order of
    ``cameras``; ``group`` names the cameras whose correspondences gave the pose."""

    frame: int
    t_us: int | None
    cameras: list[str]
    success: bool
    status: str
    rotation: list[float] | None
    translation: list[float] | None
    rmse_px: float | None
    group: list[str]
    reason: str
    bbox: list[float]
    score: float
    box_source: str
    detector_bbox_raw: list[float] | None = None
    detector_score_raw: float | None = None
    fallback_bbox: list[float] | None = None
    fallback_score: float | None = None
    keypoints: dict[str, list[float]] = field(default_factory=dict)
    uncertainties: dict[str, float | None] = field(default_factory=dict)
    cmkd_px: list[list[float]] = field(default_factory=list)
    cmkd_threshold_px: float | None = None
    inliers: dict[str, int] = field(default_factory=dict)
    times_s: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _one_pass(mc: Any, det: Any) -> bool:
    """Whether ``mc`` gives ``det``'s keypoints with its samples in one run."""
    from fresh.models import LandmarkRegressor as Regressor

    if not (isinstance(mc, Regressor) and isinstance(det, Regressor)):
        return False
    return mc.is_mask_input_twin_of(det)


def _mc_mask_seed(mc_seed: int | None, frame_index: int, channel: int) -> int | None:
    """The MC-mask seed of one frame and channel, drawn from ``(mc_seed, frame,
    channel)``, or ``None`` for unseeded masks."""
    if mc_seed is None:
        return None
    seq = np.random.SeedSequence([int(mc_seed), int(frame_index), int(channel)])
    return int(seq.generate_state(1)[0])


class MultiPipeline:
    """RANSAC-fusion over any number of aligned cameras, each with its own models.

    The cameras share the intrinsics ``K`` after alignment and one gated box, as the
    paper's two aligned cameras do. Per frame: ``detector`` reads ``detector_camera``'s
    image, gated by Alg. 1 (:class:`fresh.geometry.BoxGate`), with ``fallback_detector``
    on ``fallback_camera``'s image while the detector has not yet been strong (as the
    RGB fallback of :meth:`Pipeline.detect`; ``options.rgb_fallback`` switches it); every
    camera's landmark network reads its own image in that box; the MC-dropout twins give
    each camera's U when ``options.mc == "always"`` or some pair of cameras disagrees
    (frame ``i``'s masks of camera ``c``, its position in ``cameras``, drawn from
    ``(options.mc_seed, i, c)``); then :func:`fresh.geometry.fuse_channels` with the
    cameras as channels in their order. With the cameras ``[rgb, event]`` and the event
    detector (RGB fallback) this is :class:`Pipeline`'s ``ransac-fusion``.

    Parameters
    ----------
    cameras : sequence of Camera
        1 to 16, with unique names; their order is the channel order (later cameras win
        ties of the fusion, see :func:`fresh.geometry.fuse_channels`).
    landmarks_3d : array_like, shape (Z, 3)
    K : array_like, shape (3, 3)
    detector : fresh.models.Detector
    detector_camera : str
        The camera whose image ``detector`` reads (its kind must be the detector's).
    fallback_detector : fresh.models.Detector, optional
    fallback_camera : str, optional
        Given together with ``fallback_detector``.
    options : PipelineOptions, optional
        ``alpha``, ``k_sigma``, ``aggregation``, ``mc_samples``, ``mc``, the gate's
        thresholds, ``rgb_fallback``, ``threshold_px``, ``preset``, ``seed``, ``mc_seed``.
    check_landmarks, landmark_tolerance_mm
        As for :class:`Pipeline`, on every camera's networks.
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        landmarks_3d: npt.ArrayLike,
        K: npt.ArrayLike,
        *,
        detector: Detector,
        detector_camera: str,
        fallback_detector: Detector | None = None,
        fallback_camera: str | None = None,
        options: PipelineOptions | None = None,
        check_landmarks: bool = True,
        landmark_tolerance_mm: float = LANDMARK_TOLERANCE_MM,
    ) -> None:
        self.cameras = tuple(cameras)
        n = len(self.cameras)
        if n < 1:
            raise FreshValueError("cameras: none given, at least 1 is needed")
        if n > geometry.MAX_FUSION_CHANNELS:
            raise FreshValueError(
                f"cameras: {n} given, at most {geometry.MAX_FUSION_CHANNELS} are supported"
            )
        for i, cam in enumerate(self.cameras):
            if not isinstance(cam, Camera):
                raise FreshValueError(f"cameras[{i}]: expected a Camera, got {type(cam).__name__}")
            if not isinstance(cam.name, str) or not cam.name:
                raise FreshValueError(f"cameras[{i}]: the name must be a non-empty string")
            if cam.kind not in ("rgb", "event"):
                raise FreshValueError(
                    f"camera {cam.name!r}: kind {cam.kind!r}, expected 'rgb' or 'event'"
                )
        names = [c.name for c in self.cameras]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise FreshValueError(f"cameras: the names must be unique, {dup} repeat")
        self.names = tuple(names)
        self._by_name = {c.name: c for c in self.cameras}
        self.landmarks_3d = np.ascontiguousarray(landmarks_3d, dtype=np.float64)
        if self.landmarks_3d.ndim != 2 or self.landmarks_3d.shape[1] != 3:
            raise FreshValueError(
                f"landmarks_3d must have shape (Z, 3), got {self.landmarks_3d.shape}"
            )
        z = len(self.landmarks_3d)
        if z < 4:
            raise FreshValueError(f"landmarks_3d: {z} points given, at least 4 are needed")
        self.K = np.ascontiguousarray(K, dtype=np.float64)
        if self.K.shape != (3, 3):
            raise FreshValueError(f"K must have shape (3, 3), got {self.K.shape}")
        self.options = options or PipelineOptions()
        for cam in self.cameras:
            for role in ("landmarks", "landmarks_mc"):
                net = getattr(cam, role)
                if net is None:
                    if role == "landmarks":
                        raise FreshValueError(f"camera {cam.name!r}: no landmark network")
                    if n > 1:
                        raise FreshValueError(
                            f"camera {cam.name!r}: no landmarks_mc; the fusion of several "
                            "cameras needs each camera's MC-dropout twin (its uncertainty U)"
                        )
                    continue
                what = f"camera {cam.name!r} {role}"
                info = getattr(net, "info", None)
                channel = getattr(info, "channel", cam.kind)
                if channel != cam.kind:
                    raise FreshValueError(
                        f"{what} is an {channel} model, but the camera is an {cam.kind} one"
                    )
                got = getattr(info, "num_landmarks", z)
                if got != z:
                    raise FreshValueError(
                        f"{what} predicts {got} landmarks but landmarks_3d has {z}"
                    )
                if role == "landmarks_mc" and not getattr(info, "mc_dropout", True):
                    raise FreshValueError(f"{what} carries no MC dropout: load the MC twin")
                if check_landmarks:
                    check_landmark_agreement(
                        info, self.landmarks_3d, tolerance_mm=landmark_tolerance_mm, what=what
                    )
        if (fallback_detector is None) != (fallback_camera is None):
            raise FreshValueError("fallback_detector and fallback_camera must be given together")
        self.detector = detector
        self.detector_camera = self._camera_of("detector_camera", detector_camera, detector)
        self.fallback_detector = fallback_detector
        self.fallback_camera = (
            None
            if fallback_camera is None
            else self._camera_of("fallback_camera", fallback_camera, fallback_detector)
        )
        #: Per camera: whether its keypoints and MC samples come from one run of its MC
        #: twin (as :attr:`Pipeline.one_pass`: MC on every frame, a mask-input twin of
        #: the deterministic net).
        self.one_pass = tuple(
            self.options.mc == "always" and _one_pass(cam.landmarks_mc, cam.landmarks)
            for cam in self.cameras
        )
        self.gate = geometry.BoxGate(self.options.score_threshold, self.options.iou_threshold)
        self._strong_seen = False

    def _camera_of(self, argument: str, name: Any, detector: Any) -> str:
        """``name`` checked: a camera of this pipeline whose kind is the detector's."""
        if name not in self._by_name:
            raise FreshValueError(
                f"{argument}: {name!r} is not one of the cameras {list(self.names)}"
            )
        kind = self._by_name[name].kind
        channel = getattr(getattr(detector, "info", None), "channel", kind)
        if channel != kind:
            raise FreshValueError(
                f"{argument}: camera {name!r} is an {kind} camera, but the detector reads "
                f"{channel} images"
            )
        return str(name)

    def reset(self) -> None:
        """Starts a new sequence (forgets the gate's history)."""
        self.gate.reset()
        self._strong_seen = False

    def run(
        self, frames: Iterable[Mapping[str, npt.NDArray[np.uint8]]], *, start: int = 0
    ) -> Iterator[MultiRecord]:
        """:meth:`process` on each frame's images in order, frame ``start`` first."""
        for i, images in enumerate(frames, start):
            yield self.process(images, i)

    def process(
        self,
        images: Mapping[str, npt.NDArray[np.uint8]],
        index: int = 0,
        t_us: int | None = None,
    ) -> MultiRecord:
        """One frame: ``images`` maps every camera's name to its image (H×W×3 RGB uint8
        or H×W event uint8). Call in frame order (the gate carries state)."""
        if not isinstance(images, Mapping):
            raise FreshValueError(
                f"images: expected a mapping of camera name to image, got {type(images).__name__}"
            )
        unknown = [k for k in images if k not in self._by_name]
        if unknown:
            raise FreshValueError(
                f"images: unknown cameras {unknown}; the cameras are {list(self.names)}"
            )
        missing = [k for k in self.names if k not in images]
        if missing:
            raise FreshValueError(f"images: no image for the cameras {missing}")
        o = self.options
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        det = self.detector.detect(images[self.detector_camera])
        det_f = None
        if (
            self.fallback_detector is not None
            and self.fallback_camera is not None
            and o.rgb_fallback
            and not self._strong_seen
        ):
            det_f = self.fallback_detector.detect(images[self.fallback_camera])
        times["detection"] = time.perf_counter() - t0
        fb_box = fb_score = None
        if det_f is not None and det_f.box is not None:
            fb_box, fb_score = det_f.box, det_f.score
        gated = self.gate.update(
            det.box if det.box is not None else np.zeros(4), det.score, fb_box, fb_score
        )
        if det.score > o.score_threshold:
            self._strong_seen = True
        box = gated.bbox
        head: dict[str, Any] = dict(
            frame=int(index),
            t_us=t_us,
            cameras=list(self.names),
            bbox=_l(box) or [],
            score=float(gated.score),
            box_source=gated.source,
            detector_bbox_raw=_l(det.box),
            detector_score_raw=float(det.score),
            fallback_bbox=None if det_f is None else _l(det_f.box),
            fallback_score=None if det_f is None else float(det_f.score),
        )
        if not _has_area(box):
            return MultiRecord(
                success=False,
                status="no_detection",
                rotation=None,
                translation=None,
                rmse_px=None,
                group=[],
                reason="no detector has found the target yet: no box to crop",
                bbox=[],
                times_s=times,
                **{k: v for k, v in head.items() if k != "bbox"},
            )

        t0 = time.perf_counter()
        kps: list[npt.NDArray[np.float64]] = []
        samples: list[npt.NDArray[np.float64] | None] = []
        for c, cam in enumerate(self.cameras):
            if self.one_pass[c]:
                lm, mc = cam.landmarks_mc.predict_with_mc(  # type: ignore[union-attr]
                    images[cam.name], box, o.mc_samples, seed=_mc_mask_seed(o.mc_seed, index, c)
                )
                kps.append(lm.keypoints)
                samples.append(mc.samples)
            else:
                kps.append(cam.landmarks.predict(images[cam.name], box).keypoints)
                samples.append(None)
        times["landmarks"] = time.perf_counter() - t0

        thr = geometry.cmkd_threshold(box, o.alpha)
        n = len(kps)
        disagree = any(
            geometry.cmkd(kps[i], kps[j]) > thr for i in range(n) for j in range(i + 1, n)
        )
        us: list[float | None] = [None] * n
        t0 = time.perf_counter()
        if o.mc == "always" or disagree:
            for c, cam in enumerate(self.cameras):
                if cam.landmarks_mc is None:
                    continue
                s = samples[c]
                if s is None:
                    s = cam.landmarks_mc.predict_mc(
                        images[cam.name],
                        box,
                        o.mc_samples,
                        seed=_mc_mask_seed(o.mc_seed, index, c),
                    ).samples
                us[c] = geometry.channel_uncertainty(
                    s, k_sigma=o.k_sigma, aggregation=o.aggregation
                )
        times["mc_sampling"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        f = geometry.fuse_channels(
            self.landmarks_3d,
            kps,
            box,
            self.K,
            uncertainties=us,
            alpha=o.alpha,
            k_sigma=o.k_sigma,
            aggregation=o.aggregation,
            threshold_px=o.threshold_px,
            preset=o.preset,  # type: ignore[arg-type]
            seed=o.seed,
            names=self.names,
        )
        times["fusion"] = time.perf_counter() - t0
        r = f.pnp
        ipc = np.asarray(r.inliers_per_channel)
        return MultiRecord(
            success=bool(r.success),
            status=str(r.status),
            rotation=_l(r.rotation) if r.success else None,
            translation=_l(r.translation) if r.success else None,
            rmse_px=_f(r.rmse_px),
            group=[self.names[i] for i in f.group],
            reason=f.reason,
            keypoints={cam.name: _l(kp) or [] for cam, kp in zip(self.cameras, kps, strict=True)},
            uncertainties={name: _f(u) for name, u in zip(self.names, us, strict=True)},
            cmkd_px=[[float(x) for x in row] for row in f.cmkd_px],
            cmkd_threshold_px=float(f.threshold_px),
            inliers={name: int(ipc[i]) for i, name in enumerate(self.names)},
            times_s=times,
            **head,
        )
