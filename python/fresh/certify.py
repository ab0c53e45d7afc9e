"""Correct and certify event-frame keypoints: the pseudo-label gate of Event-ζ.

Event-ζ (Jawaid et al., IROS 2024) fine-tunes the event landmark network on unlabelled
real event frames, but only on the frames whose predicted keypoints pass a test-time
certificate, after the "correct and certify" scheme of Talak et al.'s C-3PO:

1. :func:`filter_events` drops the isolated noise events of a frame (a Poisson test on
   each event's neighbourhood, the paper's "events noise filter threshold 0.96");
2. :func:`correct_keypoints` fits a pose to the keypoints (RANSAC PnP) and refines it so
   that the target's silhouette outline also lies on the filtered events; the corrected
   keypoints are the landmarks projected at the refined pose;
3. :func:`certify` accepts the correction when the filtered events around the target are
   explained by the corrected silhouette and the silhouette's outline is seen by the
   events (ε-observable correctness in both directions), each as a mean squared
   distance in px² under a threshold that :func:`threshold_schedule` tightens epoch by
   epoch (100 px² × 0.975 per epoch in the paper).

:class:`Certifier` bundles the three for one target and camera.

Conventions are those of :mod:`fresh.geometry`: poses are ``camera_from_model``
(``x_cam = R @ x_model + t``), lengths in mm, pixel centres at integer coordinates.
Event frames are the pipeline's H×W ``uint8`` frames, 127 meaning "no event" and any
other value an event of either polarity (folded frames included). Every bad argument
raises :class:`fresh.exceptions.FreshValueError` naming the argument.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Union

import cv2
import numpy as np
import numpy.typing as npt

from fresh import geometry
from fresh import targets as _targets
from fresh.exceptions import FreshValueError
from fresh.geometry import _array

__all__ = [
    "NO_EVENT",
    "Certificate",
    "Certifier",
    "Correction",
    "certify",
    "correct_keypoints",
    "filter_events",
    "render_silhouette",
    "silhouette_contour",
    "threshold_schedule",
]

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
PathLike = Union[str, "os.PathLike[str]"]

#: The value of an event frame's pixels without an event.
NO_EVENT = 127

_BLOCK_PX = 16  # side of the blocks whose median event density is the background rate
_MIN_RATE = 1e-6  # floor of the background rate (events per pixel)
_SHIFT = 4  # sub-pixel bits of the rasteriser (1/16 px)
_MAX_COORD_PX = float(2**20)  # projected coordinates are clipped to ±this before fixing
_NEAR_MM = 1.0  # triangles with a vertex at z ≤ this are not drawn
_MAX_GENERATORS = 400  # contour generators per outer iteration of the corrector
_MAX_EDGE_SAMPLES = 50_000  # points sampled on the mesh's edges


# --------------------------------------------------------------------------------------
# argument checks


def _event_frame(event_frame: object) -> npt.NDArray[np.uint8]:
    if not isinstance(event_frame, np.ndarray):
        raise FreshValueError(
            f"event_frame: expected a numpy array, got {type(event_frame).__name__}"
        )
    if event_frame.dtype != np.uint8:
        raise FreshValueError(f"event_frame: dtype {event_frame.dtype}, expected uint8")
    if event_frame.ndim != 2 or min(event_frame.shape) < 2:
        raise FreshValueError(
            f"event_frame: shape {event_frame.shape}, expected (H, W) with H, W ≥ 2"
        )
    return event_frame


def _mask(name: str, mask: object) -> BoolArray:
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
        what = mask.dtype if isinstance(mask, np.ndarray) else type(mask).__name__
        raise FreshValueError(f"{name}: expected a boolean numpy array, got {what}")
    if mask.ndim != 2 or min(mask.shape) < 2:
        raise FreshValueError(f"{name}: shape {mask.shape}, expected (H, W) with H, W ≥ 2")
    return mask


def _finite(
    name: str,
    value: object,
    *,
    low: float | None = None,
    open_low: bool = False,
    high: float | None = None,
    open_high: bool = False,
) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise FreshValueError(f"{name}: expected a number, got {value!r}") from None
    bad = not math.isfinite(x)
    if low is not None:
        bad = bad or (x <= low if open_low else x < low)
    if high is not None:
        bad = bad or (x >= high if open_high else x > high)
    if bad:
        lo = "" if low is None else f"{'>' if open_low else '≥'} {low}"
        hi = "" if high is None else f"{'<' if open_high else '≤'} {high}"
        rule = " and ".join(s for s in (lo, hi) if s) or "finite"
        raise FreshValueError(f"{name}: {value!r}, expected a finite number {rule}")
    return x


def _integer(name: str, value: object, *, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise FreshValueError(f"{name}: expected an integer, got {value!r}")
    if int(value) < low:
        raise FreshValueError(f"{name}: {int(value)}, expected ≥ {low}")
    return int(value)


def _camera(K: npt.ArrayLike) -> F64:
    k = _array("K", K, (3, 3))
    if not (k[0, 0] > 0 and k[1, 1] > 0) or np.any(k[2] != (0.0, 0.0, 1.0)) or k[1, 0] != 0:
        raise FreshValueError(
            f"K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {k.tolist()}"
        )
    return k


def _pose(rotation: npt.ArrayLike, translation_mm: npt.ArrayLike) -> tuple[F64, F64]:
    r = _array("rotation", rotation, (3, 3))
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-4 or np.linalg.det(r) <= 0:
        raise FreshValueError("rotation: not a rotation matrix (RᵀR ≠ I or det R ≤ 0)")
    t = _array("translation_mm", translation_mm, (3,))
    return r, t


def _mesh(
    vertices_mm: npt.ArrayLike, triangles: npt.ArrayLike
) -> tuple[F64, npt.NDArray[np.int64]]:
    v = _array("vertices_mm", vertices_mm, (None, 3))
    if len(v) < 3:
        raise FreshValueError(f"vertices_mm: {len(v)} vertices, at least 3 are needed")
    tri = np.asarray(triangles)
    if tri.dtype.kind not in "iu":
        raise FreshValueError(f"triangles: dtype {tri.dtype}, expected integers")
    if tri.ndim != 2 or tri.shape[1] != 3 or len(tri) == 0:
        raise FreshValueError(f"triangles: shape {tri.shape}, expected (T, 3) with T ≥ 1")
    if tri.min() < 0 or tri.max() >= len(v):
        raise FreshValueError(
            f"triangles: vertex indices must lie in [0, {len(v)}), got "
            f"[{int(tri.min())}, {int(tri.max())}]"
        )
    return v, tri.astype(np.int64, copy=False)


def _shape(shape: object) -> tuple[int, int]:
    try:
        h, w = (int(s) for s in shape)  # type: ignore[attr-defined]
        ok = all(float(s) == int(s) for s in shape)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise FreshValueError(f"shape: expected (H, W), got {shape!r}") from None
    if not ok or h < 2 or w < 2:
        raise FreshValueError(f"shape: {shape!r}, expected integers (H, W) ≥ 2")
    return h, w


# --------------------------------------------------------------------------------------
# the event noise filter


def _background_rate(events: BoolArray) -> float:
    """Events per pixel of the frame's background: the median event density of the
    16×16 blocks (the target fills a minority of them), floored at 1e-6."""
    h, w = events.shape
    bh, bw = h // _BLOCK_PX, w // _BLOCK_PX
    if bh == 0 or bw == 0:
        rate = float(events.mean())
    else:
        cropped = events[: bh * _BLOCK_PX, : bw * _BLOCK_PX]
        blocks = cropped.reshape(bh, _BLOCK_PX, bw, _BLOCK_PX).sum(axis=(1, 3))
        rate = float(np.median(blocks)) / (_BLOCK_PX * _BLOCK_PX)
    return min(max(rate, _MIN_RATE), 1.0)


def _min_neighbours(rate: float, n_max: int, alpha: float) -> npt.NDArray[np.int64]:
    """For each window size ``n`` (0 … ``n_max`` pixels in the frame), the fewest other
    event pixels ``m`` with ``P(K ≥ m) ≤ alpha`` for ``K ~ Poisson((n − 1)·rate)``; ``n``
    itself (never reached) where no count is that unlikely."""
    top = n_max + 10 * math.isqrt(n_max) + 40  # the Poisson tail beyond is negligible
    j = np.arange(top + 1, dtype=np.float64)
    log_fact = np.concatenate([[0.0], np.cumsum(np.log(j[1:]))])
    n = np.arange(n_max + 1)
    mu = np.maximum(n - 1, 1) * rate
    log_pmf = j[None, :] * np.log(mu)[:, None] - mu[:, None] - log_fact[None, :]
    tail = np.cumsum(np.exp(log_pmf)[:, ::-1], axis=1)[:, ::-1]  # tail[n, m] = P(K ≥ m)
    out = n.copy()
    for size in range(2, n_max + 1):
        hits = np.flatnonzero(tail[size, :size] <= alpha)
        if hits.size:
            out[size] = hits[0]
    return out


def _window_extent(length: int, radius: int) -> npt.NDArray[np.int64]:
    i = np.arange(length)
    return np.minimum(i + radius, length - 1) - np.maximum(i - radius, 0) + 1


def filter_events(
    event_frame: npt.NDArray[np.uint8], *, confidence: float = 0.96, window: int = 5
) -> BoolArray:
    """The event pixels that noise alone is unlikely to explain.

    Background activity of an event camera is close to independent noise: each pixel
    fires with a small probability λ, so an event whose neighbourhood holds many other
    events is likely structure (an edge of the moving target) and an isolated one noise.

    The background rate λ (events per pixel) is the median, over the frame's 16×16
    blocks, of the blocks' event densities, floored at 1e-6: the target and its edges
    fill a minority of the blocks, so the median sees the background. (A frame the
    target fills more than half of reads a higher λ, so fewer events are kept.)

    An event pixel with ``k`` other event pixels in its ``window × window``
    neighbourhood (``n`` pixels inside the frame, ``n = window²`` away from the border)
    is kept when ``P(K ≥ k) ≤ 1 − confidence`` for ``K ~ Poisson((n − 1)·λ)``, the
    count of the other pixels' noise events. The pixel itself is not counted: only
    event pixels are judged, so its own event is no evidence.

    Parameters
    ----------
    event_frame : numpy.ndarray, shape (H, W), uint8
        127 = no event, any other value = an event.
    confidence : float
        In (0, 1); the paper's 0.96 keeps events whose neighbourhood count noise reaches
        with probability at most 4 %.
    window : int
        Odd side of the neighbourhood, ≥ 3 (pixels).

    Returns
    -------
    numpy.ndarray, shape (H, W), bool
        The kept event pixels (all ``False`` for a frame without events).
    """
    frame = _event_frame(event_frame)
    conf = _finite("confidence", confidence, low=0.0, open_low=True, high=1.0, open_high=True)
    win = _integer("window", window, low=3)
    if win % 2 == 0:
        raise FreshValueError(f"window: {win}, expected an odd size")
    events = frame != NO_EVENT
    if not events.any():
        return events
    rate = _background_rate(events)
    counts = cv2.boxFilter(
        events.view(np.uint8),
        cv2.CV_16U,
        (win, win),
        normalize=False,
        borderType=cv2.BORDER_CONSTANT,
    )
    h, w = events.shape
    r = win // 2
    inside = _window_extent(h, r)[:, None] * _window_extent(w, r)[None, :]
    need = _min_neighbours(rate, win * win, 1.0 - conf)
    return events & (counts.astype(np.int64) - 1 >= need[inside])


# --------------------------------------------------------------------------------------
# silhouettes


def _project(points_mm: F64, rotation: F64, translation_mm: F64, K: F64) -> tuple[F64, F64]:
    """Pixel coordinates (N, 2) and depths (N,) of model points; points at z ≤ 1 mm get
    finite but meaningless pixels (callers drop them by depth)."""
    cam = points_mm @ rotation.T + translation_mm
    z = cam[:, 2]
    safe = np.where(z > _NEAR_MM, z, _NEAR_MM)
    uv = (cam @ K[:2].T) / safe[:, None]
    return uv, z


def _rasterise(
    uv: F64,
    z: F64,
    triangles: npt.NDArray[np.int64],
    shape: tuple[int, int],
    origin: tuple[int, int] = (0, 0),
) -> npt.NDArray[np.uint8]:
    """The 0/1 footprint of the triangles with every vertex at z > 1 mm, in the window
    of ``shape`` (H, W) whose top-left pixel is ``origin`` (x, y) of the frame.

    One ``cv2.fillConvexPoly`` per triangle: ``cv2.fillPoly`` with many polygons fills by
    the even-odd rule, so overlapping triangles would cut holes."""
    h, w = shape
    out = np.zeros((h, w), np.uint8)
    tri = triangles[(z[triangles] > _NEAR_MM).all(axis=1)]
    if len(tri) == 0:
        return out
    p = uv[tri] - np.asarray(origin, dtype=np.float64)  # (T, 3, 2)
    lo, hi = p.min(axis=1), p.max(axis=1)
    seen = (hi[:, 0] >= -1) & (lo[:, 0] <= w) & (hi[:, 1] >= -1) & (lo[:, 1] <= h)
    fixed = np.rint(np.clip(p[seen], -_MAX_COORD_PX, _MAX_COORD_PX) * (1 << _SHIFT))
    for corners in fixed.astype(np.int32):
        cv2.fillConvexPoly(out, corners, 1, cv2.LINE_8, _SHIFT)
    return out


def render_silhouette(
    vertices_mm: npt.ArrayLike,
    triangles: npt.ArrayLike,
    rotation: npt.ArrayLike,
    translation_mm: npt.ArrayLike,
    K: npt.ArrayLike,
    shape: tuple[int, int],
) -> BoolArray:
    """The target's projected footprint at a pose: the pixels a mesh triangle covers.

    Parameters
    ----------
    vertices_mm : array_like, shape (V, 3)
        Mesh vertices in the model frame, mm.
    triangles : array_like, shape (T, 3), integer
        Vertex indices of the triangles.
    rotation, translation_mm : array_like, shapes (3, 3) and (3,)
        ``camera_from_model`` pose, mm.
    K : array_like, shape (3, 3)
        Intrinsics (pixels, no distortion).
    shape : (int, int)
        ``(H, W)`` of the frame.

    Returns
    -------
    numpy.ndarray, shape (H, W), bool
        Triangles with a vertex at z ≤ 1 mm are skipped (they would wrap through
        infinity); the rest are filled at 1/16 px precision.
    """
    v, tri = _mesh(vertices_mm, triangles)
    r, t = _pose(rotation, translation_mm)
    k = _camera(K)
    hw = _shape(shape)
    uv, z = _project(v, r, t, k)
    return _rasterise(uv, z, tri, hw).astype(bool)


def silhouette_contour(mask: BoolArray) -> F64:
    """The outer boundary pixels of a silhouette.

    Parameters
    ----------
    mask : numpy.ndarray, shape (H, W), bool

    Returns
    -------
    numpy.ndarray, shape (N, 2), float64
        ``(x, y)`` pixel coordinates of the outer contour of every connected part
        (``cv2.findContours``, ``RETR_EXTERNAL``), each pixel once, in the order the
        contours walk them (a hole's border is not part of it).
    """
    m = _mask("mask", mask)
    return _contour(m.view(np.uint8))


def _contour(mask_u8: npt.NDArray[np.uint8]) -> F64:
    contours, _ = cv2.findContours(
        np.ascontiguousarray(mask_u8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    if not contours:
        return np.zeros((0, 2))
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    _, first = np.unique(pts, axis=0, return_index=True)
    return pts[np.sort(first)]


def _off_border(contour: F64, shape: tuple[int, int]) -> F64:
    """The contour pixels not on the frame's border (there the frame cuts the
    silhouette: no edge of the target)."""
    h, w = shape
    x, y = contour[:, 0], contour[:, 1]
    return contour[(x > 0) & (y > 0) & (x < w - 1) & (y < h - 1)]


# --------------------------------------------------------------------------------------
# the corrector


@dataclass(frozen=True)
class Correction:
    """The outcome of :func:`correct_keypoints`.

    Attributes
    ----------
    rotation : numpy.ndarray, shape (3, 3)
        ``R`` of the corrected ``camera_from_model`` pose (NaN on failure).
    translation_mm : numpy.ndarray, shape (3,)
        ``t`` of the corrected pose, mm (NaN on failure).
    keypoints_px : numpy.ndarray, shape (Z, 2)
        The landmarks projected at the corrected pose, px: the corrected keypoints (NaN
        on failure).
    inliers : numpy.ndarray, shape (Z,), bool
        The input keypoints RANSAC kept that the corrected pose still places within
        ``threshold_px`` (all ``False`` on failure).
    success : bool
        A pose was found.
    reason : str
        What happened, or why it failed.
    """

    rotation: F64
    translation_mm: F64
    keypoints_px: F64
    inliers: BoolArray
    success: bool
    reason: str

    @property
    def num_inliers(self) -> int:
        """Number of inliers."""
        return int(self.inliers.sum())


def _failed(z: int, reason: str) -> Correction:
    return Correction(
        rotation=np.full((3, 3), np.nan),
        translation_mm=np.full(3, np.nan),
        keypoints_px=np.full((z, 2), np.nan),
        inliers=np.zeros(z, bool),
        success=False,
        reason=reason,
    )


def _mesh_edges(triangles: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _edge_points(vertices: F64, edges: npt.NDArray[np.int64], spacing_mm: float) -> F64:
    """Points every ``spacing_mm`` (or coarser, ≤ 50,000 in all) along the mesh's edges,
    both ends included: a polyhedron's silhouette outline runs along its edges, so these
    sample every part of it."""
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    spacing = max(spacing_mm, float(length.sum()) / _MAX_EDGE_SAMPLES, 1e-9)
    steps = np.maximum(np.ceil(length / spacing).astype(np.int64), 1)
    owner = np.repeat(np.arange(len(edges)), steps + 1)
    start = np.cumsum(steps + 1) - (steps + 1)
    frac = (np.arange(len(owner)) - start[owner]) / steps[owner]
    return a[owner] + frac[:, None] * (b - a)[owner]


def _generators(
    vertices: F64,
    triangles: npt.NDArray[np.int64],
    samples: F64,
    rotation: F64,
    translation: F64,
    K: F64,
    shape: tuple[int, int],
    stride: int = 0,
) -> tuple[F64, int]:
    """The contour generators at a pose: the edge samples whose projection lies within
    1.5 px of the silhouette's outline (the 3×3 neighbourhood of an outline pixel at the
    sample's nearest pixel), outline pixels on the frame border excluded, and of those
    every sample whose index is a multiple of ``stride``. ``stride = 0`` picks the
    smallest stride that leaves at most 400. Returns ``(points (M, 3), stride)``: the
    corrector keeps the first round's stride, so that the same 3D points stay
    generators while they stay on the outline."""
    h, w = shape
    uv, z = _project(vertices, rotation, translation, K)
    front = z > _NEAR_MM
    none = np.zeros((0, 3))
    if not front.any():
        return none, stride
    lo = np.floor(uv[front].min(axis=0)) - 2
    hi = np.ceil(uv[front].max(axis=0)) + 2
    x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
    x1, y1 = int(min(hi[0], w - 1)), int(min(hi[1], h - 1))
    if x1 < x0 or y1 < y0:
        return none, stride
    sil = _rasterise(uv, z, triangles, (y1 - y0 + 1, x1 - x0 + 1), (x0, y0))
    origin = np.array([x0, y0], dtype=np.float64)
    outline = _off_border(_contour(sil) + origin, shape) - origin
    if len(outline) == 0:
        return none, stride
    on_outline = np.zeros_like(sil)
    on_outline[outline[:, 1].astype(np.intp), outline[:, 0].astype(np.intp)] = 1
    near = np.asarray(cv2.dilate(on_outline, np.ones((3, 3), np.uint8)), dtype=np.uint8)
    suv, sz = _project(samples, rotation, translation, K)
    px = np.rint(suv).astype(np.int64) - (x0, y0)
    ok = (sz > _NEAR_MM) & (px[:, 0] >= 0) & (px[:, 1] >= 0)
    ok &= (px[:, 0] < near.shape[1]) & (px[:, 1] < near.shape[0])
    idx = np.flatnonzero(ok)
    idx = idx[near[px[idx, 1], px[idx, 0]] > 0]
    if stride <= 0:
        stride = max(-(-len(idx) // _MAX_GENERATORS), 1)
    return samples[idx[idx % stride == 0]], stride


OUTLINE_CLOSING_PX = 4
"""Radius of the closing that joins an event frame's edges into the region whose
boundary :func:`observed_outline` returns."""


def observed_outline(events_mask: BoolArray, *, radius_px: int = OUTLINE_CLOSING_PX) -> BoolArray:
    """The outline the events show: the boundary of the region they cover, once their
    gaps (up to ``2·radius_px``) are closed and its holes filled.

    The corrector pulls the model's outline to this boundary rather than to the nearest
    event: a target's faces also fire events (texture, shading, glare), and the nearest
    event of an outline point is then often inside the target, which would shrink the
    fitted silhouette and push the pose away from the camera."""
    mask = _mask("events_mask", events_mask)
    r = _integer("radius_px", radius_px, low=0)
    m: npt.NDArray[np.uint8] = mask.astype(np.uint8)
    if r > 0:
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        m = np.asarray(cv2.morphologyEx(m, cv2.MORPH_CLOSE, disk), dtype=np.uint8)
    h, w = m.shape
    # fill the holes: what a flood from outside the frame does not reach is inside
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = m
    flood = pad.copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1)
    region = (pad | (1 - flood))[1:-1, 1:-1].astype(bool)
    inner = cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=1)
    out: BoolArray = region & ~inner.astype(bool)
    return out


def _distance_to(mask: BoolArray) -> npt.NDArray[np.float32]:
    """Each pixel's distance (px) to the nearest ``True`` pixel of ``mask`` (exact
    Euclidean, ``cv2.distanceTransform``)."""
    free = np.ascontiguousarray(~mask).view(np.uint8)
    out = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.asarray(out, dtype=np.float32)


def _sample(image: npt.NDArray[np.float32], uv: F64) -> F64:
    """Bilinear samples of ``image`` at ``uv`` (x, y); a point outside the frame reads
    the value at the nearest frame point plus its distance to it."""
    h, w = image.shape
    x = np.clip(uv[:, 0], 0.0, w - 1.0)
    y = np.clip(uv[:, 1], 0.0, h - 1.0)
    outside = np.hypot(uv[:, 0] - x, uv[:, 1] - y)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2)
    fx, fy = x - x0, y - y0
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return np.asarray(top * (1 - fy) + bottom * fy + outside, dtype=np.float64)


def _levenberg_marquardt(
    residuals: Callable[[F64], F64], steps: F64, max_iterations: int = 10
) -> tuple[F64, float, float]:
    """Minimises ``‖r(p)‖²`` over ``p`` (6,) from 0, ``residuals`` mapping a batch of
    parameter rows (B, 6) to residual rows (B, M). The Jacobian is by central
    differences (``steps`` per parameter, the 13 rows in one batch); a step that does
    not lower the cost is rejected and the damping raised. Returns
    ``(p, cost at 0, final cost)``."""
    p = np.zeros(6)
    probe = np.concatenate([np.diag(steps), -np.diag(steps)])
    r = residuals(p[None])[0]
    cost0 = cost = float(r @ r)
    damping = 1e-3
    for _ in range(max_iterations):
        out = residuals(np.concatenate([p[None], p + probe]))
        r = out[0]
        jac = (out[1:7] - out[7:13]).T / (2 * steps)
        a = jac.T @ jac
        g = jac.T @ r
        scale = np.maximum(np.diag(a), 1e-12 * max(float(np.diag(a).max()), 1e-300))
        accepted = False
        gain = 0.0
        for _ in range(12):
            try:
                delta = np.linalg.solve(a + damping * np.diag(scale), -g)
            except np.linalg.LinAlgError:
                damping *= 10
                continue
            r_new = residuals((p + delta)[None])[0]
            c_new = float(r_new @ r_new)
            if c_new < cost:
                accepted = True
                p, gain, cost = p + delta, cost - c_new, c_new
                damping = max(damping / 10, 1e-9)
                break
            damping *= 10
        if not accepted or gain <= 1e-6 * cost:
            break
    return p, cost0, cost


def _rotations(w: F64) -> F64:
    """``exp([ω]×)`` of each row of ``w`` (B, 3): (B, 3, 3) rotation matrices."""
    theta = np.linalg.norm(w, axis=1)
    k = np.zeros((len(w), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def _apply(p: F64, rotation: F64, translation: F64, centre: F64) -> tuple[F64, F64]:
    """The poses after the updates ``p`` (B, 6) ``= (ω, δt)``: a rotation ``exp(ω)``
    about the target's centre in the camera frame, then a translation ``δt`` (mm).
    Returns (B, 3, 3) rotations and (B, 3) translations."""
    turn = _rotations(p[:, :3])
    return turn @ rotation, (turn @ (translation - centre)) + centre + p[:, 3:]


def correct_keypoints(
    keypoints_px: npt.ArrayLike,
    landmarks_mm: npt.ArrayLike,
    K: npt.ArrayLike,
    events_mask: BoolArray,
    vertices_mm: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    threshold_px: float = 20.0,
    weight: float = 1.0,
    iterations: int = 10,
    loss_scale_px: float = 5.0,
) -> Correction:
    """C-3PO's corrector in the image: the pose that fits the keypoints and puts the
    target's outline on the filtered events, and the keypoints it projects.

    1. RANSAC PnP (:func:`fresh.geometry.ransac_pnp`, ``fast`` preset, its a-contrario
       acceptance) on the finite keypoints; a failure is returned as such.
    2. ``iterations`` outer rounds: render the silhouette at the current pose, take the
       contour generators (points on the mesh's edges, sampled about 1 px apart at the
       target's distance, whose projection lies within 1.5 px of the outline; at most
       400), and with those 3D points fixed run Levenberg-Marquardt (central-difference
       Jacobian, steps that raise the cost rejected) on the 6-DoF pose minimising

           Σ_inliers ‖π(R·Lᵢ + t) − kᵢ‖²  +  weight · (n / m) · Σ_generators ρ(d(π(R·Cⱼ + t)))

       where ``n`` and ``m`` count the inlier keypoints and the generators, ``d`` is
       the distance (px) to the outline the events show (:func:`observed_outline`:
       ``cv2.distanceTransform``, sampled bilinearly) and ρ the Cauchy loss
       ``s²·log(1 + d²/s²)``, ``s = loss_scale_px``: an outline part with no events
       near it (little motion) costs about as much wherever it lies, so it does not drag
       the pose. The rounds stop early when a round no longer lowers the cost.

    Without events (or with ``weight = 0``) the pose is the keypoints' alone.

    Parameters
    ----------
    keypoints_px : array_like, shape (Z, 2)
        Predicted keypoints, px; rows with NaN (landmarks not placed) are left out.
    landmarks_mm : array_like, shape (Z, 3)
        The target's landmarks, model frame, mm.
    K : array_like, shape (3, 3)
        Intrinsics of the event frame.
    events_mask : numpy.ndarray, shape (H, W), bool
        The filtered events (:func:`filter_events`).
    vertices_mm, triangles : array_like, shapes (V, 3) and (T, 3)
        The target's mesh.
    threshold_px : float
        RANSAC's inlier threshold, px; also how far the corrected pose may place an
        inlier from its keypoint and still count it.
    weight : float
        Weight of the contour term in all against the keypoints' term in all (≥ 0):
        each generator weighs ``weight · n / m`` keypoint residuals.
    iterations : int
        Outer rounds (≥ 0; 0 = the RANSAC pose).
    loss_scale_px : float
        Scale of the Cauchy loss of the contour term, px (> 0).

    Returns
    -------
    Correction
    """
    kp = _array("keypoints_px", keypoints_px, (None, 2), finite=False)
    lm = _array("landmarks_mm", landmarks_mm, (None, 3))
    if len(kp) != len(lm):
        raise FreshValueError(
            f"keypoints_px has {len(kp)} rows but landmarks_mm has {len(lm)}: they must match"
        )
    k = _camera(K)
    mask = _mask("events_mask", events_mask)
    v, tri = _mesh(vertices_mm, triangles)
    thr = _finite("threshold_px", threshold_px, low=0.0, open_low=True)
    wgt = _finite("weight", weight, low=0.0)
    its = _integer("iterations", iterations, low=0)
    scale = _finite("loss_scale_px", loss_scale_px, low=0.0, open_low=True)
    return _correct(kp, lm, k, mask, v, tri, _mesh_edges(tri), thr, wgt, its, scale)


def _correct(
    kp: F64,
    lm: F64,
    K: F64,
    mask: BoolArray,
    vertices: F64,
    triangles: npt.NDArray[np.int64],
    edges: npt.NDArray[np.int64],
    threshold_px: float,
    weight: float,
    iterations: int,
    scale: float,
) -> Correction:
    z = len(kp)
    finite = np.isfinite(kp).all(axis=1)
    if finite.sum() < 4:
        return _failed(z, f"PnP failed: {int(finite.sum())} finite keypoints, 4 needed")
    pnp = geometry.ransac_pnp(kp[finite], lm[finite], K, threshold_px=threshold_px)
    if not pnp.success or pnp.rotation is None or pnp.translation is None:
        return _failed(z, f"PnP failed: {pnp.status_detail}")
    inl = np.zeros(z, bool)
    inl[np.flatnonzero(finite)[pnp.inliers]] = True
    rot, trans = pnp.rotation, np.asarray(pnp.translation, dtype=np.float64).reshape(3)

    has_events = bool(mask.any())
    use_contour = has_events and weight > 0 and iterations > 0
    note = "keypoints only"
    if use_contour:
        dist = _distance_to(observed_outline(mask))
        centre_model = vertices.mean(axis=0)
        radius = float(np.linalg.norm(vertices - centre_model, axis=1).max()) or 1.0
        depth = float((rot @ centre_model + trans)[2])
        spacing = max(depth, _NEAR_MM) / float(K[0, 0])  # about 1 px apart
        samples = _edge_points(vertices, edges, spacing)
        steps = np.array([1e-4] * 3 + [1e-4 * radius] * 3)
        lm_in, kp_in = lm[inl], kp[inl]
        rounds, generators, stride = 0, 0, 0
        for _ in range(iterations):
            gens, stride = _generators(
                vertices, triangles, samples, rot, trans, K, mask.shape, stride
            )
            centre = rot @ centre_model + trans
            points = np.concatenate([lm_in, gens])

            def residuals(
                p: F64,
                points: F64 = points,
                m: int = len(gens),
                rot0: F64 = rot,
                t0: F64 = trans,
                centre: F64 = centre,
            ) -> F64:
                r, t = _apply(p, rot0, t0, centre)
                cam = np.einsum("bij,mj->bmi", r, points) + t[:, None, :]
                depth = cam[..., 2]
                uv = (cam @ K[:2].T) / np.where(depth > _NEAR_MM, depth, _NEAR_MM)[..., None]
                n = len(points) - m
                res_kp = (uv[:, :n] - kp_in).reshape(len(p), -1)
                if m == 0:
                    return res_kp
                d = _sample(dist, uv[:, n:].reshape(-1, 2)).reshape(len(p), m)
                d = np.where(depth[:, n:] > _NEAR_MM, d, 1e6)
                # the contour term weighs `weight` times the keypoints' term in all,
                # whatever the number of generators (hundreds against Z keypoints)
                w = weight * n / m
                res_c = np.sqrt(w * scale * scale * np.log1p((d / scale) ** 2))
                return np.concatenate([res_kp, res_c], axis=1)

            p, before, after = _levenberg_marquardt(residuals, steps)
            if not after < before:
                break
            new_rot, new_trans = _apply(p[None], rot, trans, centre)
            moved = (
                _project(points, new_rot[0], new_trans[0], K)[0]
                - _project(points, rot, trans, K)[0]
            )
            rot, trans = new_rot[0], new_trans[0]
            rounds, generators = rounds + 1, len(gens)
            if np.abs(moved).max() < 0.05:  # px: converged
                break
        note = f"{rounds} contour rounds, {generators} contour generators"
    elif not has_events:
        note = "no events: keypoints only"
    corrected, depth_lm = _project(lm, rot, trans, K)
    if (depth_lm <= _NEAR_MM).any():
        corrected[depth_lm <= _NEAR_MM] = np.nan
    err = np.linalg.norm(corrected - kp, axis=1)
    with np.errstate(invalid="ignore"):
        inl &= err <= threshold_px
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else float("nan")
    return Correction(
        rotation=rot,
        translation_mm=trans,
        keypoints_px=corrected,
        inliers=inl,
        success=True,
        reason=f"corrected: {int(inl.sum())} inliers, keypoint RMS {rms:.2f} px, {note}",
    )


# --------------------------------------------------------------------------------------
# the certificate


@dataclass(frozen=True)
class Certificate:
    """The outcome of :func:`certify`.

    Attributes
    ----------
    certified : bool
        The correction is a pseudo-label.
    observation_px2 : float
        Mean squared distance (px²) from the filtered events in the region of interest
        to the corrected silhouette (0 for an event inside it); NaN when not measured.
    model_px2 : float
        Mean squared distance (px²) from the silhouette's outline pixels (those not on
        the frame border) to the nearest filtered event; NaN when not measured.
    inliers : int
        The correction's inlier count.
    reason : str
        Why it is, or is not, certified.
    """

    certified: bool
    observation_px2: float
    model_px2: float
    inliers: int
    reason: str


def threshold_schedule(epoch: int, start: float = 100.0, factor: float = 0.975) -> float:
    """The certificate's threshold at an epoch of self-supervised training, px²:
    ``start · factor**epoch`` (Event-ζ: 100 px², × 0.975 per epoch), tighter as the
    network's keypoints improve.

    Parameters
    ----------
    epoch : int
        ≥ 0.
    start : float
        Threshold at epoch 0, px² (> 0).
    factor : float
        Per-epoch factor, in (0, 1].
    """
    e = _integer("epoch", epoch, low=0)
    s = _finite("start", start, low=0.0, open_low=True)
    f = _finite("factor", factor, low=0.0, open_low=True, high=1.0)
    return s * f**e


def _box(box: npt.ArrayLike) -> F64:
    b = _array("box", box, (4,))
    if not (b[2] > b[0] and b[3] > b[1]):
        raise FreshValueError(f"box: {b.tolist()}, expected [x1, y1, x2, y2] with x2 > x1, y2 > y1")
    return b


def certify(
    correction: Correction,
    events_mask: BoolArray,
    vertices_mm: npt.ArrayLike,
    triangles: npt.ArrayLike,
    K: npt.ArrayLike,
    *,
    threshold_px2: float,
    min_inliers: int = 6,
    box: npt.ArrayLike | None = None,
) -> Certificate:
    """Whether a correction is ε-observably correct: a pseudo-label to train on.

    Certified when all hold:

    - the correction succeeded with at least ``min_inliers`` inliers;
    - every mesh vertex lies in front of the camera (z > 1 mm) at the corrected pose;
    - the region of interest holds filtered events: the silhouette's bounding box grown
      by 25 % of its width (height) on each side, or ``box``, cut to the frame;
    - ``observation_px2 ≤ threshold_px2``: the events in the region are explained by
      the corrected model (mean squared distance to the silhouette, 0 inside it);
    - ``model_px2 ≤ threshold_px2``: the model's outline is seen by the events (mean
      squared distance of its outline pixels to the nearest event). Outline pixels on
      the frame border are left out (there the frame, not the target, ends the
      silhouette).

    Both means leave out the largest :data:`TRIM_SHARE` (10 %) of the squared
    distances, so that a few clumps of noise events or an edge the motion did not show
    do not decide alone.

    Parameters
    ----------
    correction : Correction
        From :func:`correct_keypoints`.
    events_mask : numpy.ndarray, shape (H, W), bool
        The filtered events (:func:`filter_events`).
    vertices_mm, triangles : array_like, shapes (V, 3) and (T, 3)
        The target's mesh.
    K : array_like, shape (3, 3)
        Intrinsics of the event frame.
    threshold_px2 : float
        ε², px² (≥ 0); see :func:`threshold_schedule`.
    min_inliers : int
        Fewest inliers (≥ 0).
    box : array_like, shape (4,), optional
        ``[x1, y1, x2, y2]`` region of interest, px (e.g. the detector's box).

    Returns
    -------
    Certificate
    """
    if not isinstance(correction, Correction):
        raise FreshValueError(f"correction: expected a Correction, got {type(correction).__name__}")
    mask = _mask("events_mask", events_mask)
    v, tri = _mesh(vertices_mm, triangles)
    k = _camera(K)
    thr = _finite("threshold_px2", threshold_px2, low=0.0)
    need = _integer("min_inliers", min_inliers, low=0)
    b = None if box is None else _box(box)
    return _certify(correction, mask, v, tri, k, thr, need, b)


TRIM_SHARE = 0.1
"""The share of the largest squared distances that :func:`certify`'s two means leave
out: noise events that pass the filter in chance clumps (15-35 a frame at 0.5 % sensor
noise, each far from the target) and short stretches of outline that no event shows
would otherwise decide the certificate alone; a wrong pose moves most of the events and
most of the outline, and stays far above the threshold."""


def _trimmed_mean(values: F64, trim: float = TRIM_SHARE) -> float:
    """The mean of ``values`` without their largest ``trim`` share."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    keep = max(1, math.ceil(len(v) * (1.0 - trim)))
    return float(v[:keep].mean())


def _certify(
    correction: Correction,
    mask: BoolArray,
    vertices: F64,
    triangles: npt.NDArray[np.int64],
    K: F64,
    threshold: float,
    min_inliers: int,
    box: F64 | None,
) -> Certificate:
    inl = correction.num_inliers
    nan = float("nan")

    def no(reason: str, obs: float = nan, mod: float = nan) -> Certificate:
        return Certificate(False, obs, mod, inl, f"not certified: {reason}")

    if not correction.success:
        return no(f"the correction failed ({correction.reason})")
    rot, trans = correction.rotation, correction.translation_mm
    uv, z = _project(vertices, rot, trans, K)
    if z.min() <= _NEAR_MM:
        return no(f"the corrected pose puts the target behind the camera (z = {z.min():.1f} mm)")
    h, w = mask.shape
    sil = _rasterise(uv, z, triangles, (h, w))
    rows = np.flatnonzero(sil.any(axis=1))
    cols = np.flatnonzero(sil.any(axis=0))
    if rows.size == 0:
        return no("the corrected silhouette lies outside the frame")
    sx0, sx1, sy0, sy1 = int(cols[0]), int(cols[-1]), int(rows[0]), int(rows[-1])
    if box is None:
        gx, gy = 0.25 * (sx1 - sx0 + 1), 0.25 * (sy1 - sy0 + 1)
        roi = np.array([sx0 - gx, sy0 - gy, sx1 + gx, sy1 + gy])
    else:
        roi = box
    rx0, ry0 = max(math.ceil(roi[0]), 0), max(math.ceil(roi[1]), 0)
    rx1, ry1 = min(math.floor(roi[2]), w - 1), min(math.floor(roi[3]), h - 1)
    ex, ey = np.zeros(0, np.intp), np.zeros(0, np.intp)
    if rx1 >= rx0 and ry1 >= ry0:
        ey, ex = np.nonzero(mask[ry0 : ry1 + 1, rx0 : rx1 + 1])
        ex, ey = ex + rx0, ey + ry0
    if ex.size == 0:
        return no("no filtered events in the region of interest")
    # distance to the silhouette, in a window holding the whole silhouette and the region
    wx0, wy0 = min(sx0, rx0), min(sy0, ry0)
    wx1, wy1 = max(sx1, rx1), max(sy1, ry1)
    to_sil = _distance_to(sil[wy0 : wy1 + 1, wx0 : wx1 + 1] > 0)
    obs = _trimmed_mean(to_sil[ey - wy0, ex - wx0].astype(np.float64) ** 2)
    outline = _off_border(_contour(sil), (h, w)).astype(np.intp)
    if len(outline) == 0:
        return no("the corrected silhouette has no outline inside the frame", obs)
    to_ev = _distance_to(mask)
    mod = _trimmed_mean(to_ev[outline[:, 1], outline[:, 0]].astype(np.float64) ** 2)
    fails = []
    if inl < min_inliers:
        fails.append(f"{inl} inliers, {min_inliers} needed")
    if not obs <= threshold:
        fails.append(
            f"observation {obs:.1f} px² > {threshold:.1f} px² (events the corrected model "
            "does not explain)"
        )
    if not mod <= threshold:
        fails.append(
            f"model {mod:.1f} px² > {threshold:.1f} px² (an outline the events do not show)"
        )
    if fails:
        return no("; ".join(fails), obs, mod)
    return Certificate(
        True,
        obs,
        mod,
        inl,
        f"certified: observation {obs:.1f} px², model {mod:.1f} px² ≤ {threshold:.1f} px², "
        f"{inl} inliers",
    )


# --------------------------------------------------------------------------------------
# one target, one camera


class Certifier:
    """Filter, correct and certify event frames of one target seen by one camera.

    Parameters
    ----------
    target : fresh.targets.Target or str or os.PathLike
        The target, or a name / folder :func:`fresh.targets.load` reads; any object
        with ``vertices_mm``, ``triangles`` and ``landmarks_mm`` (the renderer's
        targets, :func:`fresh.synth.get_target`, procedural fixtures included) too.
    K : array_like, shape (3, 3)
        Intrinsics of the event frames.
    confidence, window
        Of :func:`filter_events`.
    threshold_px, weight, iterations, loss_scale_px
        Of :func:`correct_keypoints`.
    min_inliers : int
        Of :func:`certify`.
    """

    def __init__(
        self,
        target: _targets.Target | PathLike | Any,
        K: npt.ArrayLike,
        *,
        confidence: float = 0.96,
        window: int = 5,
        threshold_px: float = 20.0,
        min_inliers: int = 6,
        weight: float = 1.0,
        iterations: int = 10,
        loss_scale_px: float = 5.0,
    ) -> None:
        if isinstance(target, (str, os.PathLike)):
            self.target = _targets.load(target)
        elif all(hasattr(target, a) for a in ("vertices_mm", "triangles", "landmarks_mm")):
            self.target = target  # a Target, or the renderer's (fresh.synth.get_target)
        else:
            raise FreshValueError(
                f"target: expected a Target (or a renderer target with vertices_mm, "
                f"triangles and landmarks_mm), a shipped target's name or a folder, got "
                f"{type(target).__name__}"
            )
        self.K = _camera(K)
        self.confidence = _finite(
            "confidence", confidence, low=0.0, open_low=True, high=1.0, open_high=True
        )
        self.window = _integer("window", window, low=3)
        if self.window % 2 == 0:
            raise FreshValueError(f"window: {self.window}, expected an odd size")
        self.threshold_px = _finite("threshold_px", threshold_px, low=0.0, open_low=True)
        self.min_inliers = _integer("min_inliers", min_inliers, low=0)
        self.weight = _finite("weight", weight, low=0.0)
        self.iterations = _integer("iterations", iterations, low=0)
        self.loss_scale_px = _finite("loss_scale_px", loss_scale_px, low=0.0, open_low=True)
        self._vertices, self._triangles = _mesh(self.target.vertices_mm, self.target.triangles)
        self._landmarks = _array("landmarks_mm", self.target.landmarks_mm, (None, 3))
        self._edges = _mesh_edges(self._triangles)

    def filter(self, event_frame: npt.NDArray[np.uint8]) -> BoolArray:
        """:func:`filter_events` with this certifier's settings."""
        return filter_events(event_frame, confidence=self.confidence, window=self.window)

    def __call__(
        self,
        event_frame: npt.NDArray[np.uint8],
        keypoints_px: npt.ArrayLike,
        threshold_px2: float,
        box: npt.ArrayLike | None = None,
    ) -> tuple[Correction, Certificate]:
        """Filter the frame, correct the keypoints, certify the correction.

        Parameters
        ----------
        event_frame : numpy.ndarray, shape (H, W), uint8
            127 = no event.
        keypoints_px : array_like, shape (Z, 2)
            The network's keypoints for the target's ``Z`` landmarks, px (NaN rows
            left out).
        threshold_px2 : float
            The certificate's threshold, px² (:func:`threshold_schedule`).
        box : array_like, shape (4,), optional
            ``[x1, y1, x2, y2]`` region of interest for the certificate.

        Returns
        -------
        (Correction, Certificate)
        """
        mask = self.filter(event_frame)
        z = len(self._landmarks)
        kp = _array("keypoints_px", keypoints_px, (None, 2), finite=False)
        if len(kp) != z:
            raise FreshValueError(
                f"keypoints_px: {len(kp)} keypoints, but target {self.target.name!r} has "
                f"{z} landmarks"
            )
        thr = _finite("threshold_px2", threshold_px2, low=0.0)
        b = None if box is None else _box(box)
        corr = _correct(
            kp,
            self._landmarks,
            self.K,
            mask,
            self._vertices,
            self._triangles,
            self._edges,
            self.threshold_px,
            self.weight,
            self.iterations,
            self.loss_scale_px,
        )
        cert = _certify(
            corr, mask, self._vertices, self._triangles, self.K, thr, self.min_inliers, b
        )
        return corr, cert
