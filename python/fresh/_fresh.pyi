"""Type stubs of the native module ``fresh._fresh`` (checked by ``mypy.stubtest``)."""

from collections.abc import Iterator, Sequence
from typing import Any, Literal, TypedDict, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "EVENT_DTYPE",
    "TRIGGER_DTYPE",
    "BoxGate",
    "CaptureSession",
    "CaptureSettings",
    "ChunkReader",
    "EventSimulator",
    "PoseTracker",
    "SynthTarget",
    "__version__",
    "_debug_panic",
    "detect_format",
    "event_frames",
    "file_info",
    "fresh_events_cli",
    "geometry_calibrate_alpha",
    "geometry_channel_uncertainty",
    "geometry_cmkd",
    "geometry_cmkd_threshold",
    "geometry_dropout_masks",
    "geometry_fuse",
    "geometry_iou",
    "geometry_kelvins_scores",
    "geometry_points_in_view",
    "geometry_pose_covariance",
    "geometry_project_with_covariance",
    "geometry_quaternions_from_rotations",
    "geometry_ransac_pnp",
    "geometry_ransac_pnp_batch",
    "geometry_rotation_errors_deg",
    "geometry_solve_pnp",
    "geometry_success_rate",
    "geometry_track_smooth",
    "geometry_translation_errors",
    "read_capture_recording",
    "read_events",
    "save_frames",
    "synth_expose",
    "synth_lens_luminance",
    "write_events",
]
__version__: str
EVENT_DTYPE: np.dtype[Any]
TRIGGER_DTYPE: np.dtype[Any]

def read_events(
    path: str, *, width: int | None = None, height: int | None = None
) -> tuple[npt.NDArray[Any], npt.NDArray[Any], int | None, int | None, str]: ...
def file_info(
    path: str, *, width: int | None = None, height: int | None = None
) -> dict[str, Any]: ...
def write_events(
    path: str,
    events: npt.NDArray[Any],
    *,
    format: str,
    triggers: npt.NDArray[Any] | None = None,
    width: int | None = None,
    height: int | None = None,
    header: bool = True,
) -> None: ...
def event_frames(
    events: npt.NDArray[Any] | None = None,
    *,
    t: npt.NDArray[Any] | None = None,
    x: npt.NDArray[Any] | None = None,
    y: npt.NDArray[Any] | None = None,
    p: npt.NDArray[Any] | None = None,
    width: int,
    height: int,
    mode: str = "fresh",
    t0_us: int = 0,
    window_us: int = 33333,
    count: int | None = None,
    ends_us: npt.NDArray[np.int64] | None = None,
    contrast: int = 127,
    percentile: float | None = None,
    warp: list[float] | None = None,
) -> tuple[npt.NDArray[Any], npt.NDArray[np.int64], npt.NDArray[np.uint64], int]: ...
def save_frames(
    out: str,
    frames: npt.NDArray[Any],
    windows_us: npt.NDArray[np.int64],
    events_per_frame: npt.NDArray[np.uint64] | None = None,
    first_index: int = 0,
) -> None: ...
def detect_format(path: str) -> str: ...
def fresh_events_cli(argv: list[str]) -> int: ...

@final
class ChunkReader:
    def __new__(
        cls,
        path: str,
        *,
        chunk_size: int | None = None,
        window_us: int | None = None,
        t0_us: int = 0,
        width: int | None = None,
        height: int | None = None,
    ) -> ChunkReader: ...
    @property
    def width(self) -> int | None: ...
    @property
    def height(self) -> int | None: ...
    @property
    def format(self) -> str: ...
    def __iter__(self) -> Iterator[tuple[npt.NDArray[Any], npt.NDArray[Any], int, int]]: ...
    def __next__(self) -> tuple[npt.NDArray[Any], npt.NDArray[Any], int, int]: ...

# --- geometry (fresh.geometry wraps these) ---
_F64 = npt.NDArray[np.float64]
_F32 = npt.NDArray[np.float32]
_I64 = npt.NDArray[np.int64]
_Bool = npt.NDArray[np.bool_]

# Keys: status, status_detail, rotation (3×3 or None), translation (3 or None),
# inliers (bool N), inliers_per_channel (int64), iterations, rmse_px (float or None).
_PnpDict = dict[str, Any]

class _RansacSettings(TypedDict):
    """The ``ransac`` dict of the RANSAC functions (``fresh.geometry._ransac_settings``)."""

    threshold_px: float
    iterations: int
    adaptive: bool
    confidence: float
    min_iterations: int
    solver: Literal["p3p", "epnp"]
    sample_size: int
    local_optimisation: bool
    final_refit: Literal["none", "epnp", "epnp_lm", "lm"]
    min_inliers: int
    acceptance: Literal["a_contrario", "min_inliers"]
    max_nfa: float
    seed: int
    prosac: bool
    zero_pose_on_failure: bool

def _debug_panic(message: str) -> None: ...
def geometry_solve_pnp(
    points_2d: _F64, points_3d: _F64, k: _F64, distortion: _F64 | None = None, refine: bool = True
) -> _PnpDict: ...
def geometry_ransac_pnp(
    points_2d: _F64,
    points_3d: _F64,
    k: _F64,
    distortion: _F64 | None,
    channels: _I64 | None,
    landmarks: _I64 | None,
    point_confidence: _F64 | None,
    ransac: _RansacSettings,
) -> _PnpDict: ...
def geometry_ransac_pnp_batch(
    points_2d: _F64,
    points_3d: _F64,
    k: _F64,
    distortion: _F64 | None,
    channels: _I64 | None,
    landmarks: _I64 | None,
    ransac: _RansacSettings,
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
    ransac: _RansacSettings,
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
def geometry_dropout_masks(
    samples: int, values: int, rate: float, seed: int, ones: int = 0
) -> _F32: ...
def geometry_points_in_view(
    points: _F64,
    vertices: _F64,
    faces: list[list[int]],
    camera_from_model: _F64,
    tolerance: float,
) -> _Bool: ...

@final
class BoxGate:
    def __new__(cls, score_threshold: float = 0.98, iou_threshold: float = 0.6) -> BoxGate: ...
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

# --- pose tracking (fresh.track wraps these) ---
_TrackState = tuple[int, _F64, _F64, _F64, _F64, _F64]

@final
class PoseTracker:
    def __new__(
        cls,
        angular_noise_rad2_s3: float,
        linear_noise_mm2_s3: float,
        initial_angular_speed_sigma_rad_s: float,
        initial_linear_speed_sigma_mm_s: float,
        gate_chi2: float,
        max_coast_s: float,
        reinit_after_rejections: int,
        confirm_after: int,
    ) -> PoseTracker: ...
    def step(
        self, t_us: int, rotations: _F64, translations: _F64, covariances: _F64
    ) -> tuple[
        Literal["uninitialised", "initialised", "updated", "rejected", "coasted", "reinitialised"],
        _TrackState | None,
        float | None,
        int | None,
        bool,
    ]: ...
    def predict(self, t_us: int) -> _TrackState | None: ...
    def reset(self) -> None: ...
    @property
    def confirmed(self) -> bool: ...

def geometry_track_smooth(
    angular_noise_rad2_s3: float,
    linear_noise_mm2_s3: float,
    initial_angular_speed_sigma_rad_s: float,
    initial_linear_speed_sigma_mm_s: float,
    gate_chi2: float,
    max_coast_s: float,
    reinit_after_rejections: int,
    confirm_after: int,
    frames: list[tuple[int, _F64, _F64, _F64]],
) -> list[
    tuple[
        Literal["uninitialised", "initialised", "updated", "rejected", "coasted", "reinitialised"],
        _TrackState | None,
        float | None,
        int | None,
        bool,
    ]
]: ...
def geometry_pose_covariance(
    rotation: _F64,
    translation: _F64,
    k: _F64,
    points_3d: _F64,
    sigma_px: float,
    distortion: _F64 | None = None,
) -> _F64: ...
def geometry_project_with_covariance(
    rotation: _F64,
    translation: _F64,
    pose_covariance: _F64,
    k: _F64,
    points_3d: _F64,
    distortion: _F64 | None = None,
) -> tuple[_F64, _F64]: ...

# --- synthetic data (fresh.synth wraps these) ---
@final
class SynthTarget:
    """A procedural target ("satty", "cassini", "soho"); millimetres, model frame."""

    def __new__(cls, name: str) -> SynthTarget: ...
    @staticmethod
    def from_mesh(
        name: str,
        vertices_mm: npt.ArrayLike,  # (V, 3), mm
        triangles: npt.ArrayLike,  # (T, 3) vertex indices
        landmarks_mm: npt.ArrayLike,  # (N, 3), N >= 4
        *,
        wireframe_points_mm: npt.ArrayLike | None = None,  # (P, 3)
        wireframe_faces: Sequence[Sequence[int]] | None = None,
        material: str | Sequence[float] | None = None,  # name or (r, g, b, spec, shininess)
        triangle_material: npt.ArrayLike | None = None,  # (T,) indices into materials
        materials: Sequence[str | Sequence[float]] | None = None,
    ) -> SynthTarget:
        """A user target (validated: FreshValueError on bad indices, NaNs, < 4 landmarks)."""
    @property
    def name(self) -> str: ...
    @property
    def vertices_mm(self) -> npt.NDArray[np.float32]: ...  # (V, 3)
    @property
    def triangles(self) -> npt.NDArray[np.uint32]: ...  # (T, 3)
    @property
    def triangle_material(self) -> npt.NDArray[np.uint16]: ...  # (T,)
    @property
    def materials(self) -> npt.NDArray[np.float32]: ...  # (M, 5): albedo RGB, specular, shininess
    @property
    def landmarks_mm(self) -> npt.NDArray[np.float64]: ...  # (N, 3): 18, 18, 26
    @property
    def wireframe_points_mm(self) -> npt.NDArray[np.float64]: ...  # (P, 3)
    @property
    def wireframe_faces(self) -> list[list[int]]: ...
    def render(
        self,
        camera_from_model: npt.NDArray[np.float64],  # (4, 4) or (3, 4), t in mm
        *,
        K: npt.NDArray[np.float64],
        width: int,
        height: int,
        sun_direction_cam: list[float],  # unit, camera frame, toward the sun
        sun_irradiance: float = ...,  # π: a white matte face toward the sun has radiance 1
        ambient_irradiance: float = 0.0,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """(radiance (H, W, 3) linear HDR, depth_mm (H, W), inf on the background)."""

def synth_expose(
    radiance: npt.NDArray[np.float32],  # (H, W, 3), C-contiguous
    *,
    K: npt.NDArray[np.float64],
    sun_direction_cam: list[float],
    exposure: float = 1.0,
    bloom_strength: float = 0.5,
    bloom_radius_px: int = 4,
    glare_strength: float = 0.08,
    glare_threshold: float = 0.9,
    glare_radius_px: int = 40,
    flare_strength: float = 2.0,
    flare_max_angle_deg: float = 35.0,
    flare_streaks: int = 3,
    gamma: float = 2.2,
    full_well_e: float = 0.0,
    read_noise_e: float = 0.0,
    dark_current_e: float = 0.0,
    noise_seed: int = 0,
) -> npt.NDArray[np.uint8]:
    """The RGB camera model: (H, W, 3) uint8 (sensor noise while ``full_well_e`` > 0)."""

def synth_lens_luminance(
    radiance: npt.NDArray[np.float32],  # (H, W, 3), C-contiguous
    *,
    K: npt.NDArray[np.float64],
    sun_direction_cam: list[float],
    exposure: float = 1.0,
    glare_strength: float = 0.08,
    glare_threshold: float = 0.9,
    glare_radius_px: int = 40,
    flare_strength: float = 2.0,
    flare_max_angle_deg: float = 35.0,
    flare_streaks: int = 3,
) -> npt.NDArray[np.float32]:
    """What an event sensor behind the same lens receives: (H, W) luminance with the
    glare veil and flare, no blooming or clipping."""

@final
class EventSimulator:
    """ESIM/v2e-style event simulator of a width × height sensor (seeded)."""

    def __new__(
        cls,
        width: int,
        height: int,
        *,
        threshold_pos_log: float = 0.2,
        threshold_neg_log: float = 0.2,
        threshold_sigma_log: float = 0.03,
        refractory_us: int = 100,
        log_eps: float = 0.01,
        background_rate_hz: float = 0.1,
        hot_pixel_fraction: float = 1e-4,
        hot_pixel_rate_hz: float = 50.0,
        cutoff_hz: float = 0.0,
        leak_rate_hz: float = 0.0,
        shot_noise_rate_hz: float = 0.0,
        threshold_noise_log: float = 0.0,
        seed: int = 0,
    ) -> EventSimulator: ...
    def step(
        self, intensity: npt.NDArray[np.float32], t_us: int
    ) -> tuple[
        npt.NDArray[np.int64], npt.NDArray[np.uint16], npt.NDArray[np.uint16], npt.NDArray[np.uint8]
    ]:
        """Events of (previous t_us, t_us] as columns t, x, y, p (1 = ON); the first frame gives none."""
    @property
    def hot_pixels(self) -> npt.NDArray[np.uint32]: ...

# --------------------------------------------------------------------------- capture

@final
class CaptureSettings:
    def __new__(
        cls,
        *,
        width: int,
        height: int,
        window_us: int = 33_333,
        t0_us: int = 0,
        mode: str = "fresh",
        contrast: int = 127,
        percentile: float | None = None,
        frame_width: int | None = None,
        frame_height: int | None = None,
        warp: Sequence[float] | None = None,
        full_policy: str = "block",
        late_policy: str = "fold",
        capacity: int = ...,
        pair_queue: int = 4,
        max_gap_windows: int = 1_000_000,
        record: str | None = None,
    ) -> CaptureSettings: ...

_PairTuple = tuple[Any, ...]

@final
class CaptureSession:
    def __new__(cls, settings: CaptureSettings) -> CaptureSession: ...
    @staticmethod
    def replay(
        settings: CaptureSettings,
        events: npt.NDArray[Any],
        rgb_frames: Sequence[Any],
        rgb_t_us: Sequence[int],
        speed: float | None = None,
    ) -> CaptureSession: ...
    @staticmethod
    def synthetic(
        settings: CaptureSettings,
        *,
        rate_hz: int,
        duration_us: int,
        seed: int = 0,
        t_start_us: int = 0,
        bar_speed_px_per_s: float | None = None,
        bar_width_px: int | None = None,
        rgb_period_us: int | None = None,
        rgb_channels: int = 3,
        speed: float | None = None,
    ) -> CaptureSession: ...
    def push_events(self, events: npt.NDArray[Any]) -> tuple[int, int]: ...
    def push_rgb(self, frame: npt.NDArray[np.uint8], t_us: int) -> None: ...
    def close(self) -> None: ...
    def stop(self) -> None: ...
    def next_pair(self, timeout_s: float | None = None) -> _PairTuple | None: ...
    def stats(self) -> dict[str, int]: ...

def read_capture_recording(path: str) -> tuple[str | None, npt.NDArray[Any], list[_PairTuple]]: ...
