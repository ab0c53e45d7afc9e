"""Geometry of the FRESH fusion: PnP, cross-modal RANSAC, box gating, CMKD, metrics.

All computation happens in the Rust core ``fresh-geometry`` (through the private
module ``fresh._fresh``); this module validates and coerces the inputs (any array-like
becomes a C-contiguous ``float64`` array) and wraps the results in typed objects.

Conventions
-----------
- Poses are ``camera_from_model``: ``x_cam = R @ x_model + t``, the direction OpenCV's
  ``solvePnP`` and PoseLib return. ``t`` is in the unit of the 3D points (FRESH labels
  are millimetres).
- Quaternions are scalar-first ``[w, x, y, z]``.
- 2D points are pixels; with ``distortion`` (OpenCV order ``k1, k2, p1, p2[, k3[, k4, k5, k6]]``) they
  are undistorted first and the reprojection errors are measured in undistorted pixels.

Every bad argument (wrong shape, NaN or infinite values, fewer than 4 points,
mismatched lengths, a singular ``K``) raises :class:`fresh.exceptions.FreshValueError`
(a ``ValueError``) whose message names the argument.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Literal, NamedTuple, cast

import numpy as np
import numpy.typing as npt

from fresh import _fresh
from fresh.exceptions import FreshValueError

if TYPE_CHECKING:
    from fresh._fresh import _RansacSettings

__all__ = [
    "MAX_FUSION_CHANNELS",
    "BoxGate",
    "ChannelFusionResult",
    "FusionResult",
    "GatedBox",
    "PnpResult",
    "calibrate_alpha",
    "channel_uncertainty",
    "cmkd",
    "cmkd_threshold",
    "fuse",
    "fuse_channels",
    "iou",
    "iou_metrics",
    "kelvins_score",
    "points_in_view",
    "pose_metrics",
    "quaternions_from_rotations",
    "ransac_pnp",
    "ransac_pnp_batch",
    "rotation_errors_deg",
    "solve_pnp",
    "success_rate",
    "translation_errors",
]

ArrayLike = npt.ArrayLike
Preset = Literal["fast", "paper", "fixed-10k"]

#: RANSAC presets. ``fast`` (the default): P3P samples, MSAC, local optimisation,
#: adaptive stop at 0.999 confidence (≤ 10,000 samples), an LM refit, and a success only
#: when the inliers are more than chance explains (``acceptance="a_contrario"``, see
#: :func:`ransac_pnp`). ``paper``: what the FRESH paper ran, OpenCV's ``solvePnPRansac``
#: with EPnP (samples of 5, ≤ 10,000 iterations, 20 px, adaptive at OpenCV's 0.99
#: confidence, EPnP refit, OpenCV's "at least 4 inliers" success rule, its zero pose on
#: failure). ``fixed-10k``: exactly 10,000 EPnP-5 samples with an EPnP + LM refit and
#: the a-contrario acceptance (0.2–0.6 s a problem: for comparisons).
PRESETS: dict[str, dict[str, Any]] = {
    "fast": dict(
        iterations=10_000,
        adaptive=True,
        confidence=0.999,
        min_iterations=20,
        solver="p3p",
        sample_size=5,
        local_optimisation=True,
        final_refit="lm",
        acceptance="a_contrario",
        max_nfa=1.0,
        zero_pose_on_failure=False,
    ),
    "paper": dict(
        iterations=10_000,
        adaptive=True,
        confidence=0.99,
        min_iterations=1,
        solver="epnp",
        sample_size=5,
        local_optimisation=False,
        final_refit="epnp",
        acceptance="min_inliers",
        max_nfa=1.0,
        zero_pose_on_failure=True,
    ),
    "fixed-10k": dict(
        iterations=10_000,
        adaptive=False,
        confidence=0.99,
        min_iterations=1,
        solver="epnp",
        sample_size=5,
        local_optimisation=False,
        final_refit="epnp_lm",
        acceptance="a_contrario",
        max_nfa=1.0,
        zero_pose_on_failure=False,
    ),
}

_CHANNEL_NAMES = {"rgb": 0, "event": 1}


def _array(
    name: str, value: ArrayLike, shape: tuple[int | None, ...], *, finite: bool = True
) -> np.ndarray:
    """``value`` as a C-contiguous float64 array of the given shape (``None`` = any),
    every element finite unless ``finite=False`` (keypoints a network could not place)."""
    # The checks run per call of the per-frame solvers, so the common case (a float64
    # C-contiguous array) takes no conversion and two cheap tests; the messages are
    # built only on failure.
    if type(value) is np.ndarray and value.dtype == np.float64 and value.flags.c_contiguous:
        a = value
    else:
        try:
            a = np.ascontiguousarray(value, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise FreshValueError(f"{name}: cannot be read as a float64 array ({e})") from None
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=False)
    ):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise FreshValueError(f"{name}: shape {a.shape}, expected {want}")
    if finite and not np.isfinite(a).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise FreshValueError(f"{name}: element {idx} is not finite ({a[idx]})")
    return a


def _points(points_2d: ArrayLike, points_3d: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p2 = _array("points_2d", points_2d, (None, 2))
    p3 = _array("points_3d", points_3d, (None, 3))
    if len(p2) != len(p3):
        raise FreshValueError(
            f"points_2d has {len(p2)} rows but points_3d has {len(p3)}: they must match"
        )
    if len(p2) < 4:
        raise FreshValueError(f"points_2d: {len(p2)} points given, at least 4 are needed")
    return p2, p3


def _camera(K: ArrayLike, distortion: ArrayLike | None) -> tuple[np.ndarray, np.ndarray | None]:
    k = _array("K", K, (3, 3))
    d = None
    if distortion is not None:
        d = _array("distortion", distortion, (None,))
        if len(d) > 8:
            raise FreshValueError(
                f"distortion: {len(d)} coefficients, at most 8 (OpenCV's k1, k2, p1, p2, "
                "k3, k4, k5, k6; its thin-prism and tilt terms are not supported)"
            )
    return k, d


def _channels(channels: ArrayLike | Sequence[str] | None, n: int) -> np.ndarray | None:
    if channels is None:
        return None
    if isinstance(channels, np.ndarray) and channels.dtype.kind in "iu" and channels.ndim == 1:
        arr = np.ascontiguousarray(channels, dtype=np.int64)
        if len(arr) == n and (len(arr) == 0 or arr.min() >= 0):
            return arr
    seq: Any = list(channels) if not isinstance(channels, np.ndarray) else channels  # type: ignore[arg-type]
    if len(seq) and isinstance(seq[0], str):
        names = dict(_CHANNEL_NAMES)
        ids = []
        for c in seq:
            ids.append(names.setdefault(str(c).lower(), len(names)))
        arr = np.asarray(ids, dtype=np.int64)
    else:
        arr = np.asarray(seq)
        if arr.dtype.kind not in "iub":
            raise FreshValueError(
                f"channels: dtype {arr.dtype}, expected integers or channel names"
            )
        arr = np.ascontiguousarray(arr, dtype=np.int64)
    if arr.ndim != 1 or len(arr) != n:
        raise FreshValueError(
            f"channels has shape {arr.shape} but points_2d has {n} rows: they must match"
        )
    if (arr < 0).any():
        raise FreshValueError(f"channels: ids must be ≥ 0, got {int(arr.min())}")
    return arr


def _landmark_ids(ids: ArrayLike | None, n: int) -> np.ndarray | None:
    if ids is None:
        return None
    arr = np.asarray(ids)
    if arr.dtype.kind not in "iu":
        raise FreshValueError(f"landmark_ids: dtype {arr.dtype}, expected integers")
    if arr.shape != (n,):
        raise FreshValueError(
            f"landmark_ids has shape {arr.shape} but points_2d has {n} rows: they must match"
        )
    if n and (arr.min() < 0 or arr.max() >= 2**32):
        raise FreshValueError("landmark_ids: ids must lie in [0, 2³²)")
    return np.ascontiguousarray(arr, dtype=np.int64)


@dataclass(frozen=True)
class PnpResult:
    """Outcome of :func:`solve_pnp` / :func:`ransac_pnp`.

    Attributes
    ----------
    success : bool
        ``status == "success"``. Never judge success from the pose.
    status : str
        ``"success"``, ``"too_few_inliers"``, ``"degenerate"`` or ``"unsupported"`` (the
        inliers are no more than chance explains, see :func:`ransac_pnp`).
    status_detail : str
        The status with its reason (e.g. ``"too_few_inliers: 3 inliers, 4 needed"``).
    rotation : numpy.ndarray or None
        ``R`` of ``camera_from_model`` (3×3); ``None`` on failure, or the identity when
        ``zero_pose_on_failure`` asked for OpenCV's zero pose.
    translation : numpy.ndarray or None
        ``t`` of ``camera_from_model`` (3,), in the unit of the 3D points.
    inliers : numpy.ndarray
        Boolean mask, one entry per correspondence.
    inliers_per_channel : numpy.ndarray
        Inlier count per channel id (index = id: 0 = RGB, 1 = event).
    iterations : int
        RANSAC samples drawn.
    rmse_px : float or None
        RMS reprojection error over the inliers, px; ``None`` without a pose.
    log10_nfa : float or None
        log₁₀ of the number of false alarms of the final model's inliers (RANSAC only;
        the a-contrario acceptance needs it ≤ log₁₀ ``max_nfa``).
    """

    success: bool
    status: str
    status_detail: str
    rotation: np.ndarray | None
    translation: np.ndarray | None
    inliers: np.ndarray
    inliers_per_channel: np.ndarray
    iterations: int
    rmse_px: float | None
    log10_nfa: float | None = None

    @property
    def num_inliers(self) -> int:
        """Number of inliers."""
        return int(self.inliers.sum())

    @property
    def quaternion_wxyz(self) -> np.ndarray | None:
        """The rotation as a scalar-first unit quaternion, or ``None``."""
        if self.rotation is None:
            return None
        return quaternions_from_rotations(self.rotation[None])[0]

    @classmethod
    def _from_native(cls, d: dict[str, Any]) -> PnpResult:
        return cls(success=d["status"] == "success", **d)


def solve_pnp(
    points_2d: ArrayLike,
    points_3d: ArrayLike,
    K: ArrayLike,
    *,
    distortion: ArrayLike | None = None,
    refine: bool = True,
) -> PnpResult:
    """EPnP on all correspondences, then Levenberg-Marquardt refinement.

    Parameters
    ----------
    points_2d : array_like, shape (N, 2)
        Pixels, ``N ≥ 4``.
    points_3d : array_like, shape (N, 3)
        Model points.
    K : array_like, shape (3, 3)
        Intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
    distortion : array_like, optional
        OpenCV's distortion coefficients ``k1, k2, p1, p2[, k3[, k4, k5, k6]]`` (its
        rational model included, as in the raw FRESH calibration).
    refine : bool
        Run Levenberg-Marquardt after EPnP (default ``True``).

    Returns
    -------
    PnpResult
        Every correspondence is an inlier; ``status`` is ``"degenerate"`` for collinear
        or coincident points.
    """
    p2, p3 = _points(points_2d, points_3d)
    k, d = _camera(K, distortion)
    return PnpResult._from_native(_fresh.geometry_solve_pnp(p2, p3, k, d, bool(refine)))


def _ransac_settings(
    preset: str,
    overrides: dict[str, Any],
    *,
    threshold_px: float,
    min_inliers: int,
    seed: int,
    prosac: bool = False,
) -> _RansacSettings:
    """The native functions' ``ransac`` dict: the preset's options, the overrides that are
    not ``None`` (an unknown name is an error), and the per-call values."""
    if preset not in PRESETS:
        raise FreshValueError(f"preset: {preset!r}, expected one of {sorted(PRESETS)}")
    kw = dict(PRESETS[preset])
    unknown = set(overrides) - set(kw)
    if unknown:
        raise FreshValueError(f"options: unknown {sorted(unknown)}")
    for key, value in overrides.items():
        if value is not None:
            kw[key] = value
    if kw["solver"] not in ("p3p", "epnp"):
        raise FreshValueError(f"solver: {kw['solver']!r}, expected 'p3p' or 'epnp'")
    for key in ("iterations", "min_iterations", "sample_size"):
        if int(kw[key]) < 0:
            raise FreshValueError(f"{key}: {kw[key]}, must be ≥ 0")
        kw[key] = int(kw[key])
    for key in ("adaptive", "local_optimisation", "zero_pose_on_failure"):
        kw[key] = bool(kw[key])
    if kw["acceptance"] not in ("a_contrario", "min_inliers"):
        raise FreshValueError(
            f"acceptance: {kw['acceptance']!r}, expected 'a_contrario' or 'min_inliers'"
        )
    kw["max_nfa"] = float(kw["max_nfa"])
    if not (np.isfinite(kw["max_nfa"]) and kw["max_nfa"] > 0):
        raise FreshValueError(f"max_nfa: {kw['max_nfa']}, must be finite and positive")
    kw.update(
        confidence=float(kw["confidence"]),
        threshold_px=float(threshold_px),
        min_inliers=int(min_inliers),
        seed=int(seed),
        prosac=bool(prosac),
    )
    return cast("_RansacSettings", kw)


def ransac_pnp(
    points_2d: ArrayLike,
    points_3d: ArrayLike,
    K: ArrayLike,
    *,
    channels: ArrayLike | Sequence[str] | None = None,
    landmark_ids: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
    threshold_px: float = 20.0,
    preset: Preset = "fast",
    iterations: int | None = None,
    adaptive: bool | None = None,
    confidence: float | None = None,
    min_iterations: int | None = None,
    solver: Literal["p3p", "epnp"] | None = None,
    sample_size: int | None = None,
    local_optimisation: bool | None = None,
    final_refit: Literal["none", "epnp", "epnp_lm", "lm"] | None = None,
    min_inliers: int = 4,
    acceptance: Literal["a_contrario", "min_inliers"] | None = None,
    max_nfa: float | None = None,
    seed: int = 0,
    point_confidence: ArrayLike | None = None,
    zero_pose_on_failure: bool | None = None,
) -> PnpResult:
    """RANSAC PnP over concatenated correspondences tagged by channel and landmark.

    Rows with the same ``landmark_ids`` entry (or, without ids, with 3D points equal to
    within 10⁻⁶ of the largest coordinate) are one landmark seen in several channels;
    samples always hold distinct landmarks.

    A success means a pose the data support. With ``acceptance="a_contrario"`` (the
    ``fast`` and ``fixed-10k`` presets) the inliers must be more than chance explains:
    with ``L`` distinct landmarks each seen at most ``c`` times, the 2D points spread
    over a bounding box of area ``A`` px² and the threshold ``r``, a landmark is a
    chance inlier with probability ``q = 1 − (1 − min(1, π r² / A))^c``, and inliers
    holding ``k`` distinct landmarks have ``NFA = (L − 3) · C(L, k) · C(k, 3) ·
    q^(k − 3)`` false alarms; a success needs ``NFA ≤ max_nfa`` (default 1). On 1,000
    problems of 36 correspondences with no true match it fails 999 times, where
    OpenCV's rule (``acceptance="min_inliers"``: at least ``min_inliers`` inliers, the
    ``paper`` preset's counting) succeeds on all of them; it keeps every accurate pose of
    300 problems with 0–70 % outliers (``crates/fresh-geometry/tests/pnp.rs``). Its price:
    a true pose whose inliers hold very few distinct landmarks is rejected too (at 70 %
    outliers, 1 of 195 accurate poses, with 7 distinct landmarks; ``benches/README.md``).

    Parameters
    ----------
    points_2d, points_3d, K, distortion
        As in :func:`solve_pnp`; here the rows of all channels are concatenated
        (e.g. ``[rgb; event]`` against ``[landmarks; landmarks]``).
    channels : array_like of int or of str, shape (N,), optional
        Channel of each row (``0``/``"rgb"``, ``1``/``"event"``, or any ids ≥ 0).
    landmark_ids : array_like of int, shape (N,), optional
        Landmark of each row (e.g. ``[0..Z, 0..Z]`` for two channels). Rows of one id
        must hold the same 3D point.
    threshold_px : float
        Inlier threshold on the reprojection error, px (paper: 20).
    preset : {"fast", "paper", "fixed-10k"}
        Starting values of the options below (see :data:`PRESETS`); any option given
        explicitly overrides the preset.
    iterations : int
        The sample count (``adaptive=False``) or its maximum (``adaptive=True``).
    adaptive, confidence, min_iterations
        Adaptive termination at the given confidence.
    solver, sample_size
        Minimal solver: ``"p3p"`` or ``"epnp"`` on ``sample_size`` points.
    local_optimisation : bool
        LO-RANSAC: Levenberg-Marquardt on the inliers of each new best model.
    final_refit : {"none", "epnp", "epnp_lm", "lm"}
        Refit on the final inliers: EPnP, EPnP then Levenberg-Marquardt (the better of
        that and LM from the best hypothesis), or LM from the best hypothesis alone.
    min_inliers : int
        Fewest inliers for a success (≥ 4).
    acceptance : {"a_contrario", "min_inliers"}
        What a success must show besides ``min_inliers`` (above).
    max_nfa : float
        The largest number of false alarms the a-contrario acceptance takes.
    seed : int
        Seed of the sampler.
    point_confidence : array_like, shape (N,), optional
        Per-row confidence: samples follow PROSAC's order (highest first).
    zero_pose_on_failure : bool
        Report OpenCV's zero pose (identity, zero translation) on failure, as the paper's
        evaluation counted; ``success`` stays ``False``.

    Returns
    -------
    PnpResult
    """
    p2, p3 = _points(points_2d, points_3d)
    k, d = _camera(K, distortion)
    ch = _channels(channels, len(p2))
    ids = _landmark_ids(landmark_ids, len(p2))
    pc = None
    if point_confidence is not None:
        pc = _array("point_confidence", point_confidence, (len(p2),))
    settings = _ransac_settings(
        preset,
        dict(
            iterations=iterations,
            adaptive=adaptive,
            confidence=confidence,
            min_iterations=min_iterations,
            solver=solver,
            sample_size=sample_size,
            local_optimisation=local_optimisation,
            final_refit=final_refit,
            acceptance=acceptance,
            max_nfa=max_nfa,
            zero_pose_on_failure=zero_pose_on_failure,
        ),
        threshold_px=threshold_px,
        min_inliers=min_inliers,
        seed=seed,
        prosac=pc is not None,
    )
    native = _fresh.geometry_ransac_pnp(p2, p3, k, d, ch, ids, pc, settings)
    return PnpResult._from_native(native)


def ransac_pnp_batch(
    points_2d: ArrayLike,
    points_3d: ArrayLike,
    K: ArrayLike,
    *,
    channels: ArrayLike | Sequence[str] | None = None,
    landmark_ids: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
    threshold_px: float = 20.0,
    preset: Preset = "fast",
    min_inliers: int = 4,
    seed: int = 0,
    **options: Any,
) -> list[PnpResult]:
    """:func:`ransac_pnp` on ``F`` frames in one call, in parallel on all cores.

    Parameters
    ----------
    points_2d : array_like, shape (F, N, 2)
    points_3d : array_like, shape (N, 3) or (F, N, 3)
        Shared landmarks or one set per frame.
    options
        The other keyword options of :func:`ransac_pnp` (``iterations``, ``solver``, …).
        Frame ``i`` is seeded with ``seed + i``.
    """
    p2 = _array("points_2d", points_2d, (None, None, 2))
    f, n = p2.shape[:2]
    p3 = np.asarray(points_3d, dtype=np.float64)
    if p3.ndim == 2:
        p3 = _array("points_3d", p3, (n, 3))
        p3 = np.ascontiguousarray(np.broadcast_to(p3, (f, n, 3)))
    else:
        p3 = _array("points_3d", p3, (f, n, 3))
    if n < 4:
        raise FreshValueError(f"points_2d: {n} points per frame given, at least 4 are needed")
    k, d = _camera(K, distortion)
    ch = _channels(channels, n)
    ids = _landmark_ids(landmark_ids, n)
    settings = _ransac_settings(
        preset, options, threshold_px=threshold_px, min_inliers=min_inliers, seed=seed
    )
    out = _fresh.geometry_ransac_pnp_batch(p2, p3, k, d, ch, ids, settings)
    return [PnpResult._from_native(r) for r in out]


# --- boxes and Alg. 1 ---------------------------------------------------------------


def iou(boxes_a: ArrayLike, boxes_b: ArrayLike) -> np.ndarray | float:
    """Intersection over union of ``[x1, y1, x2, y2]`` boxes, row by row.

    Accepts two boxes of shape (4,) (returns a float) or two arrays of shape (N, 4).
    """
    a = np.asarray(boxes_a, dtype=np.float64)
    single = a.ndim == 1
    a = _array("boxes_a", np.atleast_2d(a), (None, 4))
    b = _array("boxes_b", np.atleast_2d(np.asarray(boxes_b, dtype=np.float64)), (len(a), 4))
    out = _fresh.geometry_iou(a, b)
    return float(out[0]) if single else out


class GatedBox(NamedTuple):
    """A gated detection: the box, its score, and ``source`` (``"initial"``,
    ``"accepted"``, ``"reused"`` or ``"fallback"``)."""

    bbox: np.ndarray
    score: float
    source: str


class BoxGate:
    """The FRESH paper's Alg. 1 as a state machine.

    A detection is kept when ``score > score_threshold`` and its IoU with the last good
    box ``> iou_threshold``; otherwise the last good box and score are reused. The first
    frame initialises the last good box. With a fallback detection (the RGB detector),
    the gate uses it while the event detector has not yet produced a strong detection and
    scores below it.

    Parameters
    ----------
    score_threshold : float
        Paper: 0.98.
    iou_threshold : float
        Paper: 0.6.
    """

    def __init__(self, score_threshold: float = 0.98, iou_threshold: float = 0.6) -> None:
        self._gate = _fresh.BoxGate(float(score_threshold), float(iou_threshold))

    def update(
        self,
        bbox: ArrayLike,
        score: float,
        fallback_bbox: ArrayLike | None = None,
        fallback_score: float | None = None,
    ) -> GatedBox:
        """Gates one frame's detection and returns the box to use."""
        b = _array("bbox", bbox, (4,))
        fb = None if fallback_bbox is None else _array("fallback_bbox", fallback_bbox, (4,))
        if (fb is None) != (fallback_score is None):
            raise FreshValueError("fallback_bbox and fallback_score must be given together")
        box, s, source = self._gate.update(
            b, float(score), fb, None if fallback_score is None else float(fallback_score)
        )
        return GatedBox(box, s, source)

    def run(self, boxes: ArrayLike, scores: ArrayLike) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Gates a whole sequence (``F×4`` boxes, ``F`` scores) from a fresh state."""
        b = _array("boxes", boxes, (None, 4))
        s = _array("scores", scores, (len(b),))
        self.reset()
        out = [self.update(bi, float(si)) for bi, si in zip(b, s, strict=False)]
        return (
            np.array([o.bbox for o in out]).reshape(-1, 4),
            np.array([o.score for o in out]),
            [o.source for o in out],
        )

    def reset(self) -> None:
        """Forgets the history (a new sequence)."""
        self._gate.reset()

    @property
    def last_good(self) -> tuple[np.ndarray, float] | None:
        """``(bbox, score)`` of the last good detection, or ``None``."""
        return self._gate.last_good


# --- CMKD and uncertainty -----------------------------------------------------------


def cmkd(keypoints_rgb: ArrayLike, keypoints_event: ArrayLike) -> float:
    """Cross-modal keypoint distance, px: the median over landmarks of
    ``‖m_rgb − m_event‖₂`` (NumPy's median for an even count)."""
    a = _array("keypoints_rgb", keypoints_rgb, (None, 2))
    b = _array("keypoints_event", keypoints_event, (len(a), 2))
    return float(_fresh.geometry_cmkd(a, b))


def cmkd_threshold(bbox: ArrayLike, alpha: float = 0.2) -> float:
    """The CMKD threshold ``α × ‖diagonal(bbox)‖₂``, px (paper: α = 0.2)."""
    return float(_fresh.geometry_cmkd_threshold(_array("bbox", bbox, (4,)), float(alpha)))


def calibrate_alpha(keypoints: ArrayLike, boxes: ArrayLike) -> float:
    """The paper's α from synthetic labels: the mean over frames of the largest
    nearest-neighbour distance between a keypoint and the frame's other keypoints,
    divided by the frame's box diagonal.

    Parameters
    ----------
    keypoints : array_like, shape (F, Z, 2)
    boxes : array_like, shape (F, 4)
    """
    kp = _array("keypoints", keypoints, (None, None, 2))
    b = _array("boxes", boxes, (len(kp), 4))
    return float(_fresh.geometry_calibrate_alpha(kp, b))


def channel_uncertainty(
    samples: ArrayLike,
    *,
    k_sigma: float = 3.0,
    aggregation: Literal["mean", "median"] = "mean",
    ddof: int = 0,
) -> float:
    """One channel's uncertainty, px, from ``Q`` Monte-Carlo dropout samples.

    Per landmark ``U_z = k_sigma × (std_x + std_y) / 2`` over the samples, pooled over
    landmarks.

    Parameters
    ----------
    samples : array_like, shape (Q, Z, 2)
    k_sigma : float
        Paper: 3; the authors' code: 2.
    aggregation : {"mean", "median"}
        Pooling over landmarks (the authors' code: median).
    ddof : int
        Delta degrees of freedom of the standard deviation (NumPy's default 0).
    """
    s = _array("samples", samples, (None, None, 2))
    if aggregation not in ("mean", "median"):
        raise FreshValueError(f"aggregation: {aggregation!r}, expected 'mean' or 'median'")
    return float(_fresh.geometry_channel_uncertainty(s, float(k_sigma), aggregation, int(ddof)))


@dataclass(frozen=True)
class FusionResult:
    """Outcome of :func:`fuse`.

    Attributes
    ----------
    branch : str
        ``"both"`` (cross-modal RANSAC), ``"rgb"`` or ``"event"``.
    reason : str
        Why that branch ran (the CMKD, threshold and uncertainties).
    cmkd_px, threshold_px : float
    uncertainty_rgb_px, uncertainty_event_px : float or None
    pnp : PnpResult
        RANSAC over ``[rgb; event]`` (2Z rows, channel 0 = RGB, 1 = event); in a
        single-channel branch the other channel's inlier flags are ``False``.
    """

    branch: str
    reason: str
    cmkd_px: float
    threshold_px: float
    uncertainty_rgb_px: float | None
    uncertainty_event_px: float | None
    pnp: PnpResult

    @property
    def success(self) -> bool:
        """Whether the RANSAC of the chosen branch succeeded."""
        return self.pnp.success


def fuse(
    landmarks_3d: ArrayLike,
    keypoints_rgb: ArrayLike,
    keypoints_event: ArrayLike,
    bbox: ArrayLike,
    K: ArrayLike,
    *,
    samples_rgb: ArrayLike | None = None,
    samples_event: ArrayLike | None = None,
    uncertainty_rgb: float | None = None,
    uncertainty_event: float | None = None,
    alpha: float = 0.2,
    k_sigma: float = 3.0,
    aggregation: Literal["mean", "median"] = "mean",
    distortion: ArrayLike | None = None,
    threshold_px: float = 20.0,
    preset: Preset = "fast",
    min_inliers: int = 4,
    seed: int = 0,
    **options: Any,
) -> FusionResult:
    """The FRESH decision for one frame.

    If ``CMKD ≤ alpha × diagonal(bbox)``, RANSAC on both channels against the duplicated
    landmarks; otherwise RANSAC on the channel with the lower uncertainty (RGB only when
    strictly lower). Uncertainties come from ``samples_*`` (shape (Q, Z, 2), see
    :func:`channel_uncertainty`) or are given directly; they are needed only when the
    channels disagree.

    Parameters
    ----------
    landmarks_3d : array_like, shape (Z, 3)
    keypoints_rgb, keypoints_event : array_like, shape (Z, 2)
    bbox : array_like, shape (4,)
        The detected box ``[x1, y1, x2, y2]``.
    K : array_like, shape (3, 3)
    options
        Further RANSAC options of :func:`ransac_pnp`.
    """
    l3 = _array("landmarks_3d", landmarks_3d, (None, 3))
    kr = _array("keypoints_rgb", keypoints_rgb, (len(l3), 2))
    ke = _array("keypoints_event", keypoints_event, (len(l3), 2))
    if len(l3) < 4:
        raise FreshValueError(f"landmarks_3d: {len(l3)} points given, at least 4 are needed")
    b = _array("bbox", bbox, (4,))
    k, d = _camera(K, distortion)
    ur = uncertainty_rgb
    ue = uncertainty_event
    if ur is None and samples_rgb is not None:
        ur = channel_uncertainty(samples_rgb, k_sigma=k_sigma, aggregation=aggregation)
    if ue is None and samples_event is not None:
        ue = channel_uncertainty(samples_event, k_sigma=k_sigma, aggregation=aggregation)
    settings = _ransac_settings(
        preset, options, threshold_px=threshold_px, min_inliers=min_inliers, seed=seed
    )
    r = _fresh.geometry_fuse(
        l3,
        kr,
        ke,
        b,
        None if ur is None else float(ur),
        None if ue is None else float(ue),
        k,
        d,
        float(alpha),
        settings,
    )
    pnp = PnpResult._from_native(r.pop("pnp"))
    return FusionResult(pnp=pnp, **r)


#: The most channels :func:`fuse_channels` takes (the candidate groups are enumerated).
MAX_FUSION_CHANNELS = 16


@dataclass(frozen=True)
class ChannelFusionResult:
    """Outcome of :func:`fuse_channels`.

    Attributes
    ----------
    group : tuple of int
        The channels whose correspondences the RANSAC used, ascending.
    reason : str
        Why that group (the pairwise CMKDs, the threshold, the uncertainties compared).
    cmkd_px : numpy.ndarray
        N×N matrix of the pairwise CMKDs, px (symmetric, zero diagonal).
    threshold_px : float
        ``alpha × diagonal(box)``, px: channels ``i`` and ``j`` agree when
        ``cmkd_px[i, j] ≤ threshold_px``.
    uncertainties : tuple of (float or None)
        Each channel's uncertainty U, px, as given or computed from its samples.
    groups : tuple of tuple of int
        The candidate groups: every maximal set of mutually agreeing channels, largest
        first (then by ascending channel ids).
    pnp : PnpResult
        RANSAC over the group's correspondences. ``inliers`` has ``N·Z`` entries in
        channel order (channel ``i``'s landmarks at ``i·Z … (i+1)·Z − 1``), ``False``
        for the channels outside the group; ``inliers_per_channel`` has ``N`` entries,
        0 for those channels.
    """

    group: tuple[int, ...]
    reason: str
    cmkd_px: np.ndarray
    threshold_px: float
    uncertainties: tuple[float | None, ...]
    groups: tuple[tuple[int, ...], ...]
    pnp: PnpResult

    @property
    def success(self) -> bool:
        """Whether the RANSAC of the chosen group succeeded."""
        return self.pnp.success

    @property
    def agree(self) -> np.ndarray:
        """N×N boolean matrix: which channels agree (``cmkd_px ≤ threshold_px``)."""
        return np.asarray(self.cmkd_px <= self.threshold_px)

    @property
    def inliers_by_channel(self) -> np.ndarray:
        """The inlier flags as an N×Z matrix (row ``i``: channel ``i``'s landmarks)."""
        return self.pnp.inliers.reshape(len(self.uncertainties), -1)


def _maximal_cliques(adjacent: list[int], n: int) -> list[tuple[int, ...]]:
    """Every maximal clique of the graph on ``n`` vertices whose neighbours are the bit
    masks ``adjacent`` (Bron–Kerbosch with a pivot), as ascending vertex tuples."""
    out: list[tuple[int, ...]] = []

    def bits(mask: int) -> list[int]:
        return [i for i in range(n) if mask >> i & 1]

    def expand(r: int, p: int, x: int) -> None:
        if not p and not x:
            out.append(tuple(bits(r)))
            return
        pivot = max(bits(p | x), key=lambda u: bin(p & adjacent[u]).count("1"))
        for v in bits(p & ~adjacent[pivot]):
            expand(r | 1 << v, p & adjacent[v], x & adjacent[v])
            p &= ~(1 << v)
            x |= 1 << v

    expand(0, (1 << n) - 1, 0)
    return out


def fuse_channels(
    landmarks_3d: ArrayLike,
    keypoints: Sequence[ArrayLike],
    box: ArrayLike,
    K: ArrayLike,
    *,
    uncertainties: Sequence[float | None] | None = None,
    samples: Sequence[ArrayLike | None] | None = None,
    alpha: float = 0.2,
    k_sigma: float = 3.0,
    aggregation: Literal["mean", "median"] = "mean",
    distortion: ArrayLike | None = None,
    threshold_px: float = 20.0,
    preset: Preset = "fast",
    min_inliers: int = 4,
    seed: int = 0,
    names: Sequence[str] | None = None,
    **options: Any,
) -> ChannelFusionResult:
    """The FRESH decision over any number of channels (cameras) for one frame.

    Channels ``i`` and ``j`` agree when ``cmkd(keypoints[i], keypoints[j]) ≤ alpha ×
    diagonal(box)``. The candidate groups are the maximal sets of mutually agreeing
    channels; the largest one is used. Among several of that size, the one with the
    lowest mean uncertainty U; among equal means, the one whose smallest channel id is
    the largest (then the next smallest id, and so on): later channels win ties. RANSAC
    then runs over the group's correspondences, concatenated in channel order, tagged with
    their channel ids and landmark ids.

    With two channels, channel 0 the RGB one and 1 the event one, this is :func:`fuse`
    exactly: both when they agree, else the one with the lower U, RGB only when strictly
    lower.

    Parameters
    ----------
    landmarks_3d : array_like, shape (Z, 3)
        ``Z ≥ 4``.
    keypoints : sequence of N array_like, shape (Z, 2)
        Channel ``i``'s keypoints at position ``i``; ``1 ≤ N ≤ 16``.
    box : array_like, shape (4,)
        The detected box ``[x1, y1, x2, y2]`` (one box for all channels, as the
        aligned cameras share it).
    K : array_like, shape (3, 3)
        The intrinsics all channels share after alignment.
    uncertainties : sequence of N (float or None), optional
        Each channel's U, px.
    samples : sequence of N (array_like of shape (Q, Z, 2) or None), optional
        Monte-Carlo samples, for the channels whose U is not given
        (:func:`channel_uncertainty` with ``k_sigma`` and ``aggregation``).
        An uncertainty is needed only where several largest groups are left to choose
        from, and only for their channels; a missing one raises.
    alpha, k_sigma, aggregation, distortion, threshold_px, preset, min_inliers, seed
        As for :func:`fuse`.
    names : sequence of N str, optional
        Channel names for the reason and the messages (default: the ids).
    options
        Further RANSAC options of :func:`ransac_pnp`.
    """
    l3 = _array("landmarks_3d", landmarks_3d, (None, 3))
    z = len(l3)
    if z < 4:
        raise FreshValueError(f"landmarks_3d: {z} points given, at least 4 are needed")
    if isinstance(keypoints, (str, bytes)) or not isinstance(keypoints, (Sequence, np.ndarray)):
        raise FreshValueError(
            "keypoints: a sequence of (Z, 2) arrays, one per channel, got "
            f"{type(keypoints).__name__}"
        )
    if isinstance(keypoints, np.ndarray) and keypoints.ndim != 3:
        raise FreshValueError(
            f"keypoints: a sequence of (Z, 2) arrays, one per channel (or an (N, Z, 2) "
            f"array), got an array of shape {keypoints.shape}"
        )
    n = len(keypoints)
    if n < 1:
        raise FreshValueError("keypoints: no channel given, at least 1 is needed")
    if n > MAX_FUSION_CHANNELS:
        raise FreshValueError(
            f"keypoints: {n} channels given, at most {MAX_FUSION_CHANNELS} are supported "
            "(the candidate groups are enumerated)"
        )
    kps = [_array(f"keypoints[{i}]", kp, (z, 2)) for i, kp in enumerate(keypoints)]
    if names is None:
        labels = [str(i) for i in range(n)]
    else:
        if isinstance(names, str) or len(names) != n:
            raise FreshValueError(f"names: {names!r}, expected {n} channel names")
        labels = [str(nm) for nm in names]
    b = _array("box", box, (4,))
    k, d = _camera(K, distortion)
    if aggregation not in ("mean", "median"):
        raise FreshValueError(f"aggregation: {aggregation!r}, expected 'mean' or 'median'")
    for name, value in (("uncertainties", uncertainties), ("samples", samples)):
        if value is not None and (isinstance(value, (str, bytes)) or len(value) != n):
            have = len(value) if not isinstance(value, (str, bytes)) else repr(value)
            raise FreshValueError(f"{name}: {have} entries, expected one per channel ({n})")
    us: list[float | None] = []
    for i in range(n):
        u: Any = None if uncertainties is None else uncertainties[i]
        if u is not None:
            try:
                u = float(u)
            except (TypeError, ValueError):
                raise FreshValueError(
                    f"uncertainties[{i}]: {u!r}, expected a number or None"
                ) from None
            if not np.isfinite(u):
                raise FreshValueError(f"uncertainties[{i}]: {u}, must be finite")
        elif samples is not None and (si := samples[i]) is not None:
            s = _array(f"samples[{i}]", si, (None, z, 2))
            u = channel_uncertainty(s, k_sigma=k_sigma, aggregation=aggregation)
        us.append(u)
    # every option is checked before the decision, whichever group runs
    _ransac_settings(preset, options, threshold_px=threshold_px, min_inliers=min_inliers, seed=seed)

    thr = cmkd_threshold(b, alpha)
    dist = np.zeros((n, n))
    adjacent = [0] * n
    for i in range(n):
        for j in range(i + 1, n):
            dist[i, j] = dist[j, i] = cmkd(kps[i], kps[j])
            if dist[i, j] <= thr:
                adjacent[i] |= 1 << j
                adjacent[j] |= 1 << i
    groups = sorted(_maximal_cliques(adjacent, n), key=lambda c: (-len(c), c))

    def label(group: tuple[int, ...]) -> str:
        return "(" + ", ".join(labels[i] for i in group) + ")"

    pairs = ", ".join(
        f"{labels[i]}–{labels[j]} {dist[i, j]:.2f} px {'≤' if dist[i, j] <= thr else '>'}"
        for i in range(n)
        for j in range(i + 1, n)
    )
    why = f"CMKD {pairs} threshold {thr:.2f} px" if n > 1 else "one channel"
    size = len(groups[0])
    best = [c for c in groups if len(c) == size]
    if len(best) == 1:
        group = best[0]
        if n == 1:
            decision = f"channel {labels[0]} alone"
        elif size == n:
            decision = "all channels agree"
        else:
            decision = f"the largest agreeing group is {label(group)}"
    else:
        channels = sorted({i for c in best for i in c})
        missing = [i for i in channels if us[i] is None]
        if missing:
            which = ", ".join(labels[i] for i in missing)
            which = f"channel {which} has" if len(missing) == 1 else f"channels {which} have"
            raise FreshValueError(
                f"uncertainties: {which} none, and U is needed to choose among the "
                "largest agreeing groups " + ", ".join(label(c) for c in best) + f" ({why})"
            )
        mean = {c: sum(cast("float", us[i]) for i in c) / len(c) for c in best}
        group = min(best, key=lambda c: (mean[c], tuple(-i for i in c)))
        tied = [c for c in best if mean[c] == mean[group]]
        means = ", ".join(f"{label(c)} {mean[c]:.3f}" for c in best)
        decision = f"{'U' if size == 1 else 'mean U'} {means} px: {label(group)} "
        decision += "the lowest" if len(tied) == 1 else "by the tie rule (later channels win)"
    reason = f"{why}: {decision}"

    p2 = np.concatenate([kps[i] for i in group])
    p3 = np.concatenate([l3] * len(group))
    ch = np.repeat(np.asarray(group, dtype=np.int64), z)
    ids = np.tile(np.arange(z, dtype=np.int64), len(group))
    r = ransac_pnp(
        p2,
        p3,
        k,
        channels=ch,
        landmark_ids=ids,
        distortion=d,
        threshold_px=threshold_px,
        preset=preset,
        min_inliers=min_inliers,
        seed=seed,
        **options,
    )
    # the N·Z layout: channel i's flags at i·Z … (i+1)·Z − 1, False outside the group
    mask = np.zeros(n * z, dtype=bool)
    for pos, i in enumerate(group):
        mask[i * z : (i + 1) * z] = r.inliers[pos * z : (pos + 1) * z]
    per = np.zeros(n, dtype=np.asarray(r.inliers_per_channel).dtype)
    got = np.asarray(r.inliers_per_channel)[:n]
    per[: len(got)] = got
    pnp = replace(r, inliers=mask, inliers_per_channel=per)
    return ChannelFusionResult(
        group=group,
        reason=reason,
        cmkd_px=dist,
        threshold_px=thr,
        uncertainties=tuple(us),
        groups=tuple(groups),
        pnp=pnp,
    )


# --- metrics ------------------------------------------------------------------------


def _valid(valid: ArrayLike | None, n: int) -> np.ndarray | None:
    if valid is None:
        return None
    v = np.ascontiguousarray(valid, dtype=bool)
    if v.shape != (n,):
        raise FreshValueError(f"valid: shape {v.shape}, expected ({n},)")
    return v


def quaternions_from_rotations(rotations: ArrayLike) -> np.ndarray:
    """Rotation matrices (F, 3, 3) → scalar-first unit quaternions (F, 4) with w ≥ 0."""
    r = _array("rotations", rotations, (None, 3, 3))
    return _fresh.geometry_quaternions_from_rotations(r)


def points_in_view(
    points_3d: ArrayLike,
    vertices: ArrayLike,
    faces: Sequence[ArrayLike],
    camera_from_model: ArrayLike,
    tolerance: float | None = None,
) -> np.ndarray:
    """Which model points each camera sees past the target's own surface.

    A point is in view when it is in front of the camera (``z > 0``) and no face of the
    surface crosses the line of sight from the camera centre to it, except within
    ``tolerance`` of the point (points on the surface are not hidden by the faces they
    lie on). Use it to split landmark errors into the landmarks in view and those the
    body hides, which a regressor has to infer from the rest.

    Parameters
    ----------
    points_3d : (N, 3)
        Model points (e.g. ``Labels.landmarks_3d``).
    vertices : (M, 3)
        The surface's vertices in model coordinates (``Labels.wireframe_points``).
    faces : sequence of (k,) integer arrays, k ≥ 3
        Planar convex polygons as vertex indices (``Labels.wireframe_faces``).
    camera_from_model : (4, 4) or (F, 4, 4)
        Poses (``x_cam = R x_model + t``); ``R`` is taken as given.
    tolerance : float, optional
        In model units (FRESH: mm); default 0.1 % of the diagonal of the vertices'
        bounding box.

    Returns
    -------
    (N,) or (F, N) bool
    """
    p = _array("points_3d", points_3d, (None, 3))
    v = _array("vertices", vertices, (None, 3))
    t = np.asarray(camera_from_model, dtype=np.float64)
    single = t.ndim == 2
    t = _array("camera_from_model", t[None] if single else t, (None, 4, 4))
    fs: list[list[int]] = []
    for k, f in enumerate(faces):
        a = np.asarray(f)
        if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer) or (a < 0).any():
            raise FreshValueError(f"faces: face {k} is not a list of vertex indices ({f!r})")
        fs.append([int(i) for i in a])
    if tolerance is None:
        ext = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0
        tolerance = 1e-3 * ext
    seen = _fresh.geometry_points_in_view(p, v, fs, t, float(tolerance))
    return seen[0] if single else seen


def _quaternions(name: str, value: ArrayLike, valid: np.ndarray | None = None) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 3 and a.shape[1:] == (3, 3):
        if valid is not None:
            a = np.where(valid[:, None, None], a, np.eye(3))
        return quaternions_from_rotations(a)
    if valid is not None and a.ndim == 2 and a.shape[1] == 4:
        a = np.where(valid[:, None], a, np.array([1.0, 0.0, 0.0, 0.0]))
    return _array(name, a, (None, 4))


def translation_errors(
    t_true: ArrayLike, t_est: ArrayLike, valid: ArrayLike | None = None
) -> np.ndarray:
    """ω = ‖t − t̂‖₂ per frame, in the labels' unit (FRESH: mm); ``inf`` where ``valid``
    is ``False`` (no estimate)."""
    tt = _array("t_true", t_true, (None, 3))
    v = _valid(valid, len(tt))
    te = np.asarray(t_est, dtype=np.float64)
    if v is not None and te.shape == tt.shape:
        te = np.where(v[:, None], te, 0.0)
    te = _array("t_est", te, (len(tt), 3))
    return _fresh.geometry_translation_errors(tt, te, v)


def rotation_errors_deg(
    rot_true: ArrayLike, rot_est: ArrayLike, valid: ArrayLike | None = None
) -> np.ndarray:
    """θ = 2·arccos|⟨q, q̂⟩| per frame in degrees (argument clipped to 1), from rotation
    matrices (F, 3, 3) or scalar-first quaternions (F, 4); ``inf`` where not ``valid``."""
    qt = _quaternions("rot_true", rot_true)
    v = _valid(valid, len(qt))
    qe = _quaternions("rot_est", rot_est, v)
    if len(qe) != len(qt):
        raise FreshValueError(
            f"rot_true has {len(qt)} rows but rot_est has {len(qe)}: they must match"
        )
    return _fresh.geometry_rotation_errors_deg(qt, qe, v)


def _subset(subset: ArrayLike | None, n: int) -> np.ndarray | None:
    if subset is None:
        return None
    s = np.asarray(subset)
    if s.dtype == bool:
        if s.shape != (n,):
            raise FreshValueError(f"subset: boolean mask of shape {s.shape}, expected ({n},)")
        return np.flatnonzero(s).astype(np.int64)
    if s.dtype.kind not in "iu":
        raise FreshValueError(f"subset: dtype {s.dtype}, expected a boolean mask or frame indices")
    return np.ascontiguousarray(s.ravel(), dtype=np.int64)


def success_rate(errors: ArrayLike, threshold: float, subset: ArrayLike | None = None) -> float:
    """Fraction of frames whose error is strictly below ``threshold`` (Ω with ρ = 10 mm,
    Θ with σ = 10°), over all frames or over ``subset`` (a boolean mask or frame indices,
    e.g. the paper's Ψ periods). ``inf``/``nan`` errors count as failures."""
    e = np.ascontiguousarray(errors, dtype=np.float64)
    if e.ndim != 1:
        raise FreshValueError(f"errors: shape {e.shape}, expected (F,)")
    return float(_fresh.geometry_success_rate(e, float(threshold), _subset(subset, len(e))))


def pose_metrics(
    t_true: ArrayLike,
    t_est: ArrayLike,
    rot_true: ArrayLike,
    rot_est: ArrayLike,
    *,
    valid: ArrayLike | None = None,
    rho: float = 10.0,
    sigma_deg: float = 10.0,
    subset: ArrayLike | None = None,
) -> dict[str, Any]:
    """The paper's pose metrics for one sequence.

    Returns a dict with per-frame ``omega`` (translation error, labels' unit) and
    ``theta_deg``, the success rates ``Omega`` (ω < ρ, default 10 mm) and ``Theta``
    (θ < σ, default 10°) over all frames, and ``Omega_subset``/``Theta_subset`` over
    ``subset`` when given.
    """
    omega = translation_errors(t_true, t_est, valid)
    theta = rotation_errors_deg(rot_true, rot_est, valid)
    out: dict[str, Any] = {
        "omega": omega,
        "theta_deg": theta,
        "Omega": success_rate(omega, rho),
        "Theta": success_rate(theta, sigma_deg),
    }
    if subset is not None:
        out["Omega_subset"] = success_rate(omega, rho, subset)
        out["Theta_subset"] = success_rate(theta, sigma_deg, subset)
    return out


def iou_metrics(
    boxes_true: ArrayLike, boxes_est: ArrayLike, lam: float = 0.5
) -> tuple[float, float]:
    """Mean IoU ξ̄ and IoU success Ξ (fraction of frames with IoU > λ, default 0.5)."""
    a = _array("boxes_true", boxes_true, (None, 4))
    b = _array("boxes_est", boxes_est, (len(a), 4))
    if len(a) == 0:
        raise FreshValueError("boxes_true: needs at least one frame")
    v = _fresh.geometry_iou(a, b)
    return float(v.mean()), float((v > lam).mean())


def kelvins_score(
    q_true: ArrayLike,
    t_true: ArrayLike,
    q_est: ArrayLike,
    t_est: ArrayLike,
    *,
    valid: ArrayLike | None = None,
    spec2021: bool = False,
) -> tuple[float, np.ndarray]:
    """ESA Kelvins / SPEED+ score: ``e_q`` (rad) + ``‖t − t̂‖ / ‖t‖`` per frame and its
    mean. Rotations as matrices (F, 3, 3) or scalar-first quaternions (F, 4). With
    ``spec2021`` the SPEC2021 floor zeroes ``e_q < 0.169°`` and ``e_t < 2.173e-3``.
    Frames not ``valid`` score ``inf``."""
    qt = _quaternions("q_true", q_true)
    tt = _array("t_true", t_true, (len(qt), 3))
    v = _valid(valid, len(qt))
    qe = _quaternions("q_est", q_est, v)
    te = np.asarray(t_est, dtype=np.float64)
    if v is not None and te.shape == tt.shape:
        te = np.where(v[:, None], te, 0.0)
    te = _array("t_est", te, (len(qt), 3))
    s = _fresh.geometry_kelvins_scores(qt, tt, qe, te, v, bool(spec2021))
    return float(s.mean()), s
