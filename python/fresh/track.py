"""Pose tracking over the per-frame measurements: the sequential layer on top of the
paper's per-frame methods.

:class:`PoseTracker` is an error-state Kalman filter on SO(3) × R³ with a constant-
velocity model (Rust core ``fresh_geometry::track``): each frame's RANSAC pose enters
with a covariance derived from its inliers (:func:`pose_covariance`, with the pixel noise
from the inliers' reprojection error and the MC-dropout uncertainty,
:func:`measurement_sigma_px`); a measurement whose squared Mahalanobis distance to the
prediction exceeds χ²₆ at 0.999 is rejected; frames without a usable measurement get the
prediction, with its covariance growing; after ``max_coast_s`` without an accepted
measurement the track is lost and restarts from the next one.

It feeds back (:func:`prior_keypoint_mask`, :func:`closest_relabelling`): the prediction
says where each landmark should appear (:func:`project_with_covariance`), so keypoints
far outside that region are left out of the next RANSAC, and for a symmetric target the
relabelling of the landmarks closest to the prediction is used. The method that does all
this in the pipeline is ``ransac-fusion-track`` (:mod:`fresh.pipeline`). For offline
evaluation, :func:`smooth` runs the filter forward and a Rauch-Tung-Striebel pass
backward (``fresh run --smooth``).

Units: rotations as ``camera_from_model`` matrices, translations in mm, times in µs,
covariances over ``[δθ (rad), δt (mm)]`` with the rotation error left-multiplied
(``R = exp([δθ]×) R̂``), the velocities' blocks after them (rad/s, mm/s).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fresh import _fresh
from fresh.exceptions import FreshValueError
from fresh.geometry import _array

__all__ = [
    "Measurement",
    "PoseTracker",
    "TrackEvent",
    "TrackState",
    "TrackStep",
    "TrackerOptions",
    "closest_relabelling",
    "measurement_sigma_px",
    "pose_covariance",
    "prior_keypoint_mask",
    "project_with_covariance",
    "smooth",
]

F64 = npt.NDArray[np.float64]
TrackEvent = Literal[
    "uninitialised", "initialised", "updated", "rejected", "coasted", "reinitialised"
]


@dataclass(frozen=True)
class TrackerOptions:
    """Settings of a :class:`PoseTracker` (the core's defaults)."""

    angular_noise_rad2_s3: float = 0.5
    """Spectral density of the white angular acceleration, rad²/s³."""
    linear_noise_mm2_s3: float = 2.0e3
    """Spectral density of the white linear acceleration, mm²/s³."""
    initial_angular_speed_sigma_rad_s: float = 0.5
    """Standard deviation of the angular velocity at initialisation, rad/s."""
    initial_linear_speed_sigma_mm_s: float = 100.0
    """Standard deviation of the linear velocity at initialisation, mm/s."""
    gate_chi2: float = 22.46
    """Gate on the squared Mahalanobis distance (χ²₆ at 0.999)."""
    max_coast_s: float = 2.0
    """Time without an accepted measurement after which the track is lost, s."""
    reinit_after_rejections: int = 5
    """Consecutive rejections after which the filter restarts from the latest (0: never)."""
    confirm_after: int = 2
    """Measurements that must pass the gate after a (re)start before the track is
    confirmed (0: at once). A tentative track restarts from the first measurement it
    rejects (one wrong first pose does not hold the right ones off), and its prediction
    is not fed back (:attr:`PoseTracker.confirmed`)."""


@dataclass(frozen=True)
class Measurement:
    """A measured pose (``camera_from_model``) and its 6×6 covariance."""

    rotation: F64
    translation: F64
    covariance: F64


@dataclass(frozen=True)
class TrackState:
    """The filter's state at one time."""

    t_us: int
    rotation: F64
    """``R`` of ``camera_from_model``."""
    translation: F64
    """``t``, mm."""
    angular_velocity_rad_s: F64
    linear_velocity_mm_s: F64
    covariance: F64
    """12×12 over ``[δθ, δt, δω, δv]``."""

    @property
    def pose_covariance(self) -> F64:
        """6×6 over ``[δθ (rad), δt (mm)]``."""
        return np.asarray(self.covariance[:6, :6])

    @property
    def sigma_rotation_deg(self) -> float:
        """Standard deviation of the rotation error along its worst axis, degrees."""
        return float(np.degrees(np.sqrt(np.linalg.eigvalsh(self.covariance[:3, :3]).max())))

    @property
    def sigma_translation_mm(self) -> float:
        """Standard deviation of the translation error along its worst axis, mm."""
        return float(np.sqrt(np.linalg.eigvalsh(self.covariance[3:6, 3:6]).max()))


@dataclass(frozen=True)
class TrackStep:
    """What :meth:`PoseTracker.step` did with one frame."""

    event: TrackEvent
    state: TrackState | None
    """The state after the step (``None`` without a live track)."""
    mahalanobis2: float | None
    """Squared Mahalanobis distance of the measurement used (or the closest rejected)."""
    candidate: int | None
    """Index of the candidate used (or the closest rejected)."""
    confirmed: bool = False
    """Whether the track is confirmed after the step (:attr:`TrackerOptions.confirm_after`)."""


def _state(raw: Any) -> TrackState | None:
    if raw is None:
        return None
    t, r, tr, w, v, c = raw
    return TrackState(int(t), r, tr, w, v, c)


def _stack(candidates: Sequence[Measurement]) -> tuple[F64, F64, F64]:
    """Candidates as the core takes them: rotations (C×3×3), translations (C×3),
    covariances (C×6×6)."""
    n = len(candidates)
    r, t, c = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 6, 6))
    for i, m in enumerate(candidates):
        r[i] = _array("rotation", m.rotation, (3, 3))
        t[i] = _array("translation", m.translation, (3,)).reshape(3)
        c[i] = _array("covariance", m.covariance, (6, 6))
    return r, t, c


def _step(raw: Any) -> TrackStep:
    event, state, d2, cand, confirmed = raw
    return TrackStep(event, _state(state), d2, cand, bool(confirmed))


def _option_values(
    o: TrackerOptions,
) -> tuple[float, float, float, float, float, float, int, int]:
    return (
        float(o.angular_noise_rad2_s3),
        float(o.linear_noise_mm2_s3),
        float(o.initial_angular_speed_sigma_rad_s),
        float(o.initial_linear_speed_sigma_mm_s),
        float(o.gate_chi2),
        float(o.max_coast_s),
        int(o.reinit_after_rejections),
        int(o.confirm_after),
    )


class PoseTracker:
    """The tracker: :meth:`step` once per frame, in time order."""

    def __init__(self, options: TrackerOptions | None = None) -> None:
        self.options = options or TrackerOptions()
        self._core = _fresh.PoseTracker(*_option_values(self.options))

    def step(self, t_us: int, candidates: Sequence[Measurement] = ()) -> TrackStep:
        """One frame at ``t_us`` with its candidate measurements: none (the frame gave no
        pose), one, or alternatives of which the one closest to the prediction is used."""
        return _step(self._core.step(int(t_us), *_stack(candidates)))

    def predict(self, t_us: int) -> TrackState | None:
        """The state predicted at ``t_us`` (the prior of that frame), or ``None``."""
        return _state(self._core.predict(int(t_us)))

    def reset(self) -> None:
        """Forgets the track (a new sequence)."""
        self._core.reset()

    @property
    def confirmed(self) -> bool:
        """Whether the track is confirmed: ``confirm_after`` measurements passed its gate
        since it (re)started. Before that its prediction rests on one pose, which may be
        wrong, and the pipeline does not use it as the next frame's prior."""
        return bool(self._core.confirmed)


def smooth(
    frames: Sequence[tuple[int, Sequence[Measurement]]],
    options: TrackerOptions | None = None,
) -> list[TrackStep]:
    """The fixed-interval smoother for offline evaluation: the tracker run forward over
    ``frames`` (``(t_us, candidates)`` in time order, as for :meth:`PoseTracker.step`),
    then a Rauch-Tung-Striebel pass backward over each stretch of the track (never across
    a start or re-initialisation), so that every state also uses the frames after it.
    Returns one step per frame: the forward pass's events, the smoothed states. Its
    latency is the whole sequence."""
    o = options or TrackerOptions()
    raw = _fresh.geometry_track_smooth(
        *_option_values(o), [(int(t), *_stack(c)) for t, c in frames]
    )
    return [_step(r) for r in raw]


def pose_covariance(
    rotation: npt.ArrayLike,
    translation: npt.ArrayLike,
    K: npt.ArrayLike,
    points_3d: npt.ArrayLike,
    sigma_px: float,
    distortion: npt.ArrayLike | None = None,
) -> F64:
    """The covariance of a PnP pose from its inliers: ``σ² (JᵀJ)⁻¹`` (6×6 over
    ``[δθ rad, δt mm]``), ``J`` the Jacobian of the inliers' pixel projections at the
    pose, ``σ`` the keypoints' pixel noise per coordinate."""
    d = None if distortion is None else np.ascontiguousarray(distortion, dtype=np.float64)
    out: F64 = _fresh.geometry_pose_covariance(
        _array("rotation", rotation, (3, 3)),
        _array("translation", translation, (3,)),
        _array("K", K, (3, 3)),
        _array("points_3d", points_3d, (None, 3)),
        float(sigma_px),
        d,
    )
    return out


def project_with_covariance(
    rotation: npt.ArrayLike,
    translation: npt.ArrayLike,
    pose_cov: npt.ArrayLike,
    K: npt.ArrayLike,
    points_3d: npt.ArrayLike,
    distortion: npt.ArrayLike | None = None,
) -> tuple[F64, F64]:
    """Where an uncertain pose puts model points: undistorted pixels (N×2) and each
    projection's covariance (N×2×2, px², first order)."""
    d = None if distortion is None else np.ascontiguousarray(distortion, dtype=np.float64)
    uv, cov = _fresh.geometry_project_with_covariance(
        _array("rotation", rotation, (3, 3)),
        _array("translation", translation, (3,)),
        _array("pose_cov", pose_cov, (6, 6)),
        _array("K", K, (3, 3)),
        _array("points_3d", points_3d, (None, 3)),
        d,
    )
    return uv, cov


def measurement_sigma_px(
    rmse_px: float | None,
    inliers: int,
    uncertainty_px: float | None = None,
    *,
    k_sigma: float = 3.0,
    floor_px: float = 1.0,
) -> float:
    """The keypoints' pixel noise (per coordinate) behind a PnP pose: the largest of the
    inliers' reprojection RMS corrected for the six fitted parameters
    (``rmse · √(2n / (2n − 6))``), the MC-dropout uncertainty brought back to one
    standard deviation (``U / k_sigma``, since ``U = k_sigma · (std_x + std_y) / 2``) and
    ``floor_px`` (keypoints are never better than a pixel)."""
    sigma = float(floor_px)
    if rmse_px is not None and np.isfinite(rmse_px) and inliers > 3:
        sigma = max(sigma, float(rmse_px) * float(np.sqrt(2 * inliers / (2 * inliers - 6))))
    if uncertainty_px is not None and np.isfinite(uncertainty_px) and k_sigma > 0:
        sigma = max(sigma, float(uncertainty_px) / float(k_sigma))
    return sigma


def prior_keypoint_mask(
    keypoints_px: npt.ArrayLike,
    predicted_px: npt.ArrayLike,
    predicted_cov_px2: npt.ArrayLike,
    *,
    threshold_px: float,
    n_sigma: float = 3.0,
) -> npt.NDArray[np.bool_]:
    """Which keypoints (Z×2) lie where the prediction expects their landmark: within
    ``threshold_px + n_sigma · σ_max`` of the predicted projection, ``σ_max`` the larger
    standard deviation of the projection's 2×2 covariance. Non-finite keypoints are
    left out."""
    kp = _array("keypoints_px", keypoints_px, (None, 2), finite=False)
    uv = _array("predicted_px", predicted_px, (len(kp), 2))
    cov = _array("predicted_cov_px2", predicted_cov_px2, (len(kp), 2, 2))
    sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
    radius = float(threshold_px) + float(n_sigma) * sigma
    d = np.linalg.norm(kp - uv, axis=1)
    out: npt.NDArray[np.bool_] = np.isfinite(d) & (d <= radius)
    return out


def closest_relabelling(
    keypoints_px: npt.ArrayLike,
    predicted_px: npt.ArrayLike,
    symmetries: Sequence[Sequence[int]],
) -> tuple[F64, int]:
    """The relabelling of a symmetric target's keypoints closest to the prediction:
    ``symmetries`` are permutations ``p`` (landmark ``i`` looks like landmark ``p[i]``);
    relabelled by ``p``, the keypoint found for landmark ``i`` is taken as landmark
    ``p[i]``'s. Returns the keypoints in the chosen labelling and its index (0 the
    identity, ``k`` the k-th symmetry + 1), chosen by the median distance to the
    predicted projections."""
    kp = _array("keypoints_px", keypoints_px, (None, 2), finite=False)
    uv = _array("predicted_px", predicted_px, (len(kp), 2))
    best, best_k, best_d = kp, 0, float(np.nanmedian(np.linalg.norm(kp - uv, axis=1)))
    for k, perm in enumerate(symmetries, start=1):
        p = np.asarray(perm, dtype=np.int64)
        if sorted(p.tolist()) != list(range(len(kp))):
            raise FreshValueError(f"symmetry {k - 1} is not a permutation of {len(kp)} landmarks")
        relabelled = np.empty_like(kp)
        relabelled[p] = kp
        d = float(np.nanmedian(np.linalg.norm(relabelled - uv, axis=1)))
        if d < best_d:
            best, best_k, best_d = relabelled, k, d
    return best, best_k
