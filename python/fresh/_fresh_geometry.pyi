# Geometry part of the stub of the native module fresh._fresh (to be merged into
# _fresh.pyi). The user-facing, validated API is fresh.geometry.
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

_F64 = npt.NDArray[np.float64]
_I64 = npt.NDArray[np.int64]
_Bool = npt.NDArray[np.bool_]

# Keys: status, status_detail, rotation (3×3 or None), translation (3 or None),
# inliers (bool N), inliers_per_channel (int64), iterations, rmse_px (float or None).
_PnpDict = dict[str, Any]

def geometry_solve_pnp(
    points_2d: _F64, points_3d: _F64, k: _F64, distortion: _F64 | None = None, refine: bool = True
) -> _PnpDict: ...
def geometry_ransac_pnp(
    points_2d: _F64,
    points_3d: _F64,
    k: _F64,
    distortion: _F64 | None,
    channels: _I64 | None,
    point_confidence: _F64 | None,
    threshold_px: float,
    iterations: int,
    adaptive: bool,
    confidence: float,
    min_iterations: int,
    solver: Literal["p3p", "epnp"],
    sample_size: int,
    local_optimisation: bool,
    final_refit: Literal["none", "epnp", "epnp_lm"],
    min_inliers: int,
    seed: int,
    prosac: bool,
    zero_pose_on_failure: bool,
) -> _PnpDict: ...
def geometry_ransac_pnp_batch(
    points_2d: _F64,
    points_3d: _F64,
    k: _F64,
    distortion: _F64 | None,
    channels: _I64 | None,
    threshold_px: float,
    iterations: int,
    adaptive: bool,
    confidence: float,
    min_iterations: int,
    solver: Literal["p3p", "epnp"],
    sample_size: int,
    local_optimisation: bool,
    final_refit: Literal["none", "epnp", "epnp_lm"],
    min_inliers: int,
    seed: int,
    prosac: bool,
    zero_pose_on_failure: bool,
) -> list[_PnpDict]: ...
def geometry_cmkd(keypoints_rgb: _F64, keypoints_event: _F64) -> float: ...
def geometry_cmkd_threshold(bbox: _F64, alpha: float) -> float: ...
def geometry_calibrate_alpha(keypoints: _F64, boxes: _F64) -> float: ...
def geometry_channel_uncertainty(
    samples: _F64, k_sigma: float, aggregation: Literal["mean", "median"], ddof: int
) -> float: ...
def geometry_fuse(
    landmarks_3d: _F64,
    keypoints_rgb: _F64,
    keypoints_event: _F64,
    bbox: _F64,
    uncertainty_rgb: float | None,
    uncertainty_event: float | None,
    k: _F64,
    distortion: _F64 | None,
    alpha: float,
    threshold_px: float,
    iterations: int,
    adaptive: bool,
    confidence: float,
    min_iterations: int,
    solver: Literal["p3p", "epnp"],
    sample_size: int,
    local_optimisation: bool,
    final_refit: Literal["none", "epnp", "epnp_lm"],
    min_inliers: int,
    seed: int,
    zero_pose_on_failure: bool,
) -> dict[str, Any]: ...  # branch, reason, cmkd_px, threshold_px, uncertainty_*_px, pnp
def geometry_iou(boxes_a: _F64, boxes_b: _F64) -> _F64: ...
def geometry_translation_errors(t_true: _F64, t_est: _F64, valid: _Bool | None = None) -> _F64: ...
def geometry_rotation_errors_deg(q_true: _F64, q_est: _F64, valid: _Bool | None = None) -> _F64: ...
def geometry_quaternions_from_rotations(rotations: _F64) -> _F64: ...
def geometry_success_rate(errors: _F64, threshold: float, subset: _I64 | None = None) -> float: ...
def geometry_kelvins_scores(
    q_true: _F64,
    t_true: _F64,
    q_est: _F64,
    t_est: _F64,
    valid: _Bool | None = None,
    spec2021: bool = False,
) -> _F64: ...

class BoxGate:
    def __init__(self, score_threshold: float = 0.98, iou_threshold: float = 0.6) -> None: ...
    def update(
        self,
        bbox: _F64,
        score: float,
        fallback_bbox: _F64 | None = None,
        fallback_score: float | None = None,
    ) -> tuple[_F64, float, Literal["initial", "accepted", "reused", "fallback"]]: ...
    def reset(self) -> None: ...
    @property
    def last_good(self) -> tuple[_F64, float] | None: ...
