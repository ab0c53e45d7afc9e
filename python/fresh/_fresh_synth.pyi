"""Stubs of the synth part of the native module ``fresh._fresh`` (crates/fresh-py/src/synth.rs).

Kept apart from ``_fresh.pyi`` until the bindings are wired into the module; merge them then.
"""

import numpy as np
import numpy.typing as npt

class SynthTarget:
    """A procedural target ("satty", "cassini", "soho"); millimetres, model frame."""

    def __init__(self, name: str) -> None: ...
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
) -> npt.NDArray[np.uint8]:
    """The RGB camera model: (H, W, 3) uint8."""

class EventSimulator:
    """ESIM/v2e-style event simulator of a width × height sensor (seeded)."""

    def __init__(
        self,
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
        seed: int = 0,
    ) -> None: ...
    def step(
        self, intensity: npt.NDArray[np.float32], t_us: int
    ) -> tuple[
        npt.NDArray[np.int64], npt.NDArray[np.uint16], npt.NDArray[np.uint16], npt.NDArray[np.uint8]
    ]:
        """Events of (previous t_us, t_us] as columns t, x, y, p (1 = ON); the first frame gives none."""
    @property
    def hot_pixels(self) -> npt.NDArray[np.uint32]: ...
