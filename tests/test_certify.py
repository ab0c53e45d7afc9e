"""fresh.certify: the event noise filter, silhouettes, the keypoint corrector and the
certificate, on constructed event frames of the real satty target.

The oracles are independent of the module: a per-triangle point-in-triangle rasteriser
in NumPy, a pixel-by-pixel Poisson filter with the tail summed in plain Python, event
frames drawn from the oracle's silhouette, and poses known by construction."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from fresh import certify, targets
from fresh.exceptions import FreshValueError

K = np.array([[1289.07, 0.0, 400.0], [0.0, 1289.07, 360.0], [0.0, 0.0, 1.0]])
SHAPE = (720, 800)  # H, W
T_TRUE = np.array([5.0, -3.0, 300.0])


def rotation(axis: list[float], degrees: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    r, _ = cv2.Rodrigues(a / np.linalg.norm(a) * math.radians(degrees))
    return r


R_TRUE = rotation([1.0, 2.0, 0.5], 30.0)


@pytest.fixture(scope="module")
def satty() -> targets.Target:
    return targets.load("satty")


def project(points: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    cam = points @ r.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def oracle_silhouette(
    target: targets.Target, r: np.ndarray, t: np.ndarray, shape: tuple[int, int] = SHAPE
) -> np.ndarray:
    """Pixels whose centre lies in a projected triangle (edges included), one triangle
    at a time; triangles with a vertex at z ≤ 1 mm and degenerate ones are skipped."""
    h, w = shape
    cam = target.vertices_mm @ r.T + t
    uv = project(target.vertices_mm, r, t)
    out = np.zeros(shape, bool)
    for tri in target.triangles:
        if (cam[tri, 2] <= 1.0).any():
            continue
        a, b, c = uv[tri]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(area) < 1e-9:
            continue
        lo = np.maximum(np.floor(np.minimum(np.minimum(a, b), c)), 0).astype(int)
        hi = np.minimum(np.ceil(np.maximum(np.maximum(a, b), c)), [w - 1, h - 1]).astype(int)
        if (hi < lo).any():
            continue
        ys, xs = np.mgrid[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]

        def side(p: np.ndarray, q: np.ndarray, xs: np.ndarray = xs, ys: np.ndarray = ys):
            return (q[0] - p[0]) * (ys - p[1]) - (q[1] - p[1]) * (xs - p[0])

        s1, s2, s3 = side(a, b), side(b, c), side(c, a)
        inside = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))
        out[ys[inside], xs[inside]] = True
    return out


def event_frame(
    target: targets.Target,
    r: np.ndarray,
    t: np.ndarray,
    rng: np.random.Generator,
    *,
    noise: float = 0.005,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """127 everywhere, the oracle silhouette's outer contour as 1-px events (255 or 0),
    uniform noise events on ``noise`` of the pixels. Returns (frame, contour pixels,
    noise pixels) masks."""
    sil = oracle_silhouette(target, r, t)
    contours, _ = cv2.findContours(sil.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    line = np.zeros(SHAPE, np.uint8)
    cv2.polylines(line, contours, True, 1, 1)
    edge = line > 0
    frame = np.full(SHAPE, 127, np.uint8)
    frame[edge] = np.where(rng.random(int(edge.sum())) < 0.5, 255, 0)
    spots = (rng.random(SHAPE) < noise) & ~edge
    frame[spots] = np.where(rng.random(int(spots.sum())) < 0.5, 255, 0)
    return frame, edge, spots


@pytest.fixture(scope="module")
def scene(satty: targets.Target) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    frame, edge, spots = event_frame(satty, R_TRUE, T_TRUE, rng)
    return {
        "frame": frame,
        "edge": edge,
        "noise": spots,
        "mask": certify.filter_events(frame),
        "truth_px": project(satty.landmarks_mm, R_TRUE, T_TRUE),
    }


# --------------------------------------------------------------------------------------
# filter_events


def oracle_filter(frame: np.ndarray, confidence: float, window: int) -> np.ndarray:
    """The documented rule pixel by pixel: the median 16×16-block density as λ, the
    other event pixels of the in-frame window against Poisson((n − 1)·λ)."""
    ev = frame != 127
    h, w = ev.shape
    dens = [
        ev[y : y + 16, x : x + 16].mean()
        for y in range(0, h - 15, 16)
        for x in range(0, w - 15, 16)
    ]
    lam = max(float(np.median(dens)), 1e-6)
    r = window // 2
    keep = np.zeros_like(ev)
    for y, x in zip(*np.nonzero(ev), strict=True):
        win = ev[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1]
        n, k = win.size, int(win.sum()) - 1
        mu = (n - 1) * lam
        cdf = sum(math.exp(-mu) * mu**j / math.factorial(j) for j in range(k))
        keep[y, x] = 1.0 - cdf <= 1.0 - confidence
    return keep


@pytest.mark.parametrize(("confidence", "window"), [(0.96, 5), (0.99, 3), (0.9, 7)])
def test_filter_follows_the_poisson_rule(confidence: float, window: int) -> None:
    rng = np.random.default_rng(3)
    frame = np.full((64, 96), 127, np.uint8)
    frame[rng.random(frame.shape) < 0.04] = 200
    cv2.line(frame, (3, 60), (90, 2), 0, 1)  # structure, also through the border region
    frame[0, :20] = 255  # events along the border, where windows are cut
    got = certify.filter_events(frame, confidence=confidence, window=window)
    assert got.dtype == np.bool_ and got.shape == frame.shape
    np.testing.assert_array_equal(got, oracle_filter(frame, confidence, window))


def test_filter_keeps_the_outline_and_drops_isolated_noise(
    scene: dict[str, np.ndarray],
) -> None:
    mask, edge, spots = scene["mask"], scene["edge"], scene["noise"]
    assert mask[edge].mean() >= 0.90
    # noise with no outline pixel in its 5×5 window and no other event in it
    near_edge = cv2.dilate(edge.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    others = cv2.boxFilter(
        spots.astype(np.float32), -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    isolated = spots & ~near_edge & (np.rint(others) == 1)
    assert isolated.sum() > 1000
    assert mask[isolated].mean() <= 0.05
    # and all noise away from the outline, neighbours or not
    far = spots & ~near_edge
    assert mask[far].mean() <= 0.05
    assert not mask[(scene["frame"] == 127)].any()


def test_filter_of_a_frame_without_events() -> None:
    out = certify.filter_events(np.full(SHAPE, 127, np.uint8))
    assert out.shape == SHAPE and out.dtype == np.bool_ and not out.any()


def test_folded_frames_count_both_polarities() -> None:
    frame = np.full((40, 40), 127, np.uint8)
    frame[20, 5:35] = 200  # a folded frame: |v − 127| + 127
    frame[20, 5:35:2] = 30
    assert certify.filter_events(frame)[20, 6:34].all()


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"event_frame": np.full((10, 10), 127.0)}, "event_frame"),
        ({"event_frame": np.full((10, 10, 3), 127, np.uint8)}, "event_frame"),
        ({"event_frame": [[127, 127], [127, 127]]}, "event_frame"),
        ({"event_frame": np.full((1, 10), 127, np.uint8)}, "event_frame"),
        ({"confidence": 1.0}, "confidence"),
        ({"confidence": 0.0}, "confidence"),
        ({"confidence": float("nan")}, "confidence"),
        ({"window": 4}, "window"),
        ({"window": 1}, "window"),
        ({"window": 5.0}, "window"),
    ],
)
def test_filter_rejects_bad_arguments(kwargs: dict[str, object], name: str) -> None:
    args: dict[str, object] = {"event_frame": np.full((10, 10), 127, np.uint8)} | kwargs
    with pytest.raises(FreshValueError, match=name):
        certify.filter_events(**args)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# silhouettes


@pytest.mark.parametrize(
    ("r", "t"),
    [
        (R_TRUE, T_TRUE),
        (rotation([0.0, 1.0, 0.0], 80.0), np.array([-20.0, 10.0, 450.0])),
        (rotation([1.0, -1.0, 0.3], 150.0), np.array([60.0, 40.0, 320.0])),  # cut by the border
    ],
)
def test_silhouette_matches_the_point_in_triangle_oracle(
    satty: targets.Target, r: np.ndarray, t: np.ndarray
) -> None:
    got = certify.render_silhouette(satty.vertices_mm, satty.triangles, r, t, K, SHAPE)
    want = oracle_silhouette(satty, r, t)
    assert got.dtype == np.bool_ and got.shape == SHAPE
    assert want.sum() > 10_000
    assert abs(int(got.sum()) - int(want.sum())) <= 0.02 * want.sum()
    assert (got & want).sum() / (got | want).sum() >= 0.97


def test_silhouette_skips_triangles_at_or_behind_the_camera(satty: targets.Target) -> None:
    behind = certify.render_silhouette(
        satty.vertices_mm, satty.triangles, np.eye(3), [0.0, 0.0, -300.0], K, SHAPE
    )
    assert not behind.any()
    # the camera inside the target: the triangles in front are drawn, the rest skipped
    t = np.array([0.0, 0.0, 10.0])
    got = certify.render_silhouette(satty.vertices_mm, satty.triangles, np.eye(3), t, K, SHAPE)
    want = oracle_silhouette(satty, np.eye(3), t)
    assert abs(int(got.sum()) - int(want.sum())) <= 0.02 * max(want.sum(), 1)


def test_contour_is_the_outer_boundary() -> None:
    mask = np.zeros((60, 80), bool)
    mask[10:30, 20:50] = True  # 20 × 30 rectangle
    c = certify.silhouette_contour(mask)
    assert c.shape == (2 * (20 + 30) - 4, 2)
    on_edge = (c[:, 0] == 20) | (c[:, 0] == 49) | (c[:, 1] == 10) | (c[:, 1] == 29)
    assert on_edge.all() and len(np.unique(c, axis=0)) == len(c)
    # a ring: only the outer circle, not the hole's border
    yy, xx = np.mgrid[:60, :80]
    rr = np.hypot(xx - 40, yy - 30)
    ring = (rr <= 20) & (rr >= 10)
    c = certify.silhouette_contour(ring)
    r_c = np.hypot(c[:, 0] - 40, c[:, 1] - 30)
    assert len(c) > 50 and (r_c > 17).all()
    assert ring[c[:, 1].astype(int), c[:, 0].astype(int)].all()
    assert certify.silhouette_contour(np.zeros((5, 5), bool)).shape == (0, 2)
    with pytest.raises(FreshValueError, match="mask"):
        certify.silhouette_contour(ring.astype(np.uint8))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"vertices_mm": np.zeros((5, 2))}, "vertices_mm"),
        ({"triangles": np.array([[0, 1, 999]])}, "triangles"),
        ({"triangles": np.array([[0.0, 1.0, 2.0]])}, "triangles"),
        ({"rotation": 2 * np.eye(3)}, "rotation"),
        ({"translation_mm": [0.0, np.nan, 300.0]}, "translation_mm"),
        ({"K": np.eye(2)}, "K"),
        ({"shape": (720,)}, "shape"),
        ({"shape": (0, 800)}, "shape"),
    ],
)
def test_render_rejects_bad_arguments(
    satty: targets.Target, kwargs: dict[str, object], name: str
) -> None:
    args: dict[str, object] = {
        "vertices_mm": satty.vertices_mm,
        "triangles": satty.triangles,
        "rotation": R_TRUE,
        "translation_mm": T_TRUE,
        "K": K,
        "shape": SHAPE,
    } | kwargs
    with pytest.raises(FreshValueError, match=name):
        certify.render_silhouette(**args)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# correct and certify


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(a.T @ b) - 1.0) / 2.0
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def test_consistent_keypoints_are_corrected_and_certified(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    rng = np.random.default_rng(11)
    truth = scene["truth_px"]
    noisy = truth + rng.normal(0.0, 1.5, truth.shape)
    corr = certify.correct_keypoints(
        noisy, satty.landmarks_mm, K, scene["mask"], satty.vertices_mm, satty.triangles
    )
    assert corr.success, corr.reason
    assert corr.inliers.all()
    err_in = np.median(np.linalg.norm(noisy - truth, axis=1))
    err_out = np.median(np.linalg.norm(corr.keypoints_px - truth, axis=1))
    assert err_out < err_in
    assert rotation_error_deg(corr.rotation, R_TRUE) < 1.0
    assert np.linalg.norm(corr.translation_mm - T_TRUE) < 3.0
    cert = certify.certify(
        corr, scene["mask"], satty.vertices_mm, satty.triangles, K, threshold_px2=100.0
    )
    # observation_px2 here is mostly the few noise clusters that pass the filter far
    # from the target (each adds ~5 px² at this noise rate), the outline's events add ~0
    assert cert.certified, cert.reason
    assert cert.inliers == 18
    assert 0 <= cert.observation_px2 <= 100 and 0 <= cert.model_px2 <= 100
    assert cert.reason.startswith("certified")


def test_the_contour_term_improves_on_the_keypoints_alone(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    rng = np.random.default_rng(12)
    truth = scene["truth_px"]
    noisy = truth + rng.normal(0.0, 4.0, truth.shape)
    args = (noisy, satty.landmarks_mm, K, scene["mask"], satty.vertices_mm, satty.triangles)
    alone = certify.correct_keypoints(*args, iterations=0)
    fused = certify.correct_keypoints(*args)
    assert "keypoints only" in alone.reason
    e_alone = np.median(np.linalg.norm(alone.keypoints_px - truth, axis=1))
    e_fused = np.median(np.linalg.norm(fused.keypoints_px - truth, axis=1))
    assert e_fused < 0.9 * e_alone


def test_events_on_the_faces_do_not_shrink_the_fitted_outline(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    """Faces fire events too (texture, shading, glare): with 60 % of the silhouette's
    inside covered by events and the contour term weighted up, the corrector fits the
    outline the events show, not the nearest event of each outline point, so the pose
    keeps its depth (pulling the outline inward pushes the target away: 0.62 mm here
    when fitted to the nearest event, against 0.22 mm)."""
    rng = np.random.default_rng(21)
    sil = certify.render_silhouette(satty.vertices_mm, satty.triangles, R_TRUE, T_TRUE, K, SHAPE)
    rng.random(SHAPE)  # the stream of the construction this test was measured with
    rng.normal(0.0, 3.0, (18, 2))
    mask = scene["mask"] | (sil & (rng.random(SHAPE) < 0.6))
    truth = scene["truth_px"]
    noisy = truth + rng.normal(0.0, 3.0, truth.shape)
    fused = certify.correct_keypoints(
        noisy, satty.landmarks_mm, K, mask, satty.vertices_mm, satty.triangles, weight=5.0
    )
    assert abs(fused.translation_mm[2] - T_TRUE[2]) < 0.4
    outline = certify.observed_outline(mask)
    assert outline.sum() < 0.2 * sil.sum()  # a boundary, not the filled region


def test_missing_edges_do_not_drag_the_pose(satty: targets.Target) -> None:
    """Events on half of the outline only (little motion across the other half): the
    corrected keypoints are still no worse than the input."""
    rng = np.random.default_rng(13)
    frame, _, _ = event_frame(satty, R_TRUE, T_TRUE, rng)
    frame[:, :400] = np.where(rng.random((SHAPE[0], 400)) < 0.005, 0, 127)
    mask = certify.filter_events(frame)
    truth = project(satty.landmarks_mm, R_TRUE, T_TRUE)
    noisy = truth + rng.normal(0.0, 1.5, truth.shape)
    corr = certify.correct_keypoints(
        noisy, satty.landmarks_mm, K, mask, satty.vertices_mm, satty.triangles
    )
    assert corr.success
    err_in = np.median(np.linalg.norm(noisy - truth, axis=1))
    err_out = np.median(np.linalg.norm(corr.keypoints_px - truth, axis=1))
    assert err_out <= err_in
    assert rotation_error_deg(corr.rotation, R_TRUE) < 1.5


def test_keypoints_of_a_wrong_pose_are_not_certified(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    rng = np.random.default_rng(21)
    wrong = rotation([0.3, -1.0, 0.6], 25.0) @ R_TRUE
    kp = project(satty.landmarks_mm, wrong, T_TRUE) + rng.normal(0.0, 1.5, (18, 2))
    cert = certify.Certifier(satty, K)(scene["frame"], kp, 100.0)[1]
    assert not cert.certified
    assert cert.reason.startswith("not certified")
    assert "observation" in cert.reason or "model" in cert.reason
    assert cert.model_px2 > 100 or cert.observation_px2 > 100


def test_keypoints_of_a_permuted_labelling_are_not_certified(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    rng = np.random.default_rng(22)
    certifier = certify.Certifier(satty, K)
    for _ in range(3):
        perm = rng.permutation(18)
        while (perm == np.arange(18)).sum() > 2:
            perm = rng.permutation(18)
        corr, cert = certifier(scene["frame"], scene["truth_px"][perm], 100.0)
        assert not cert.certified
        assert cert.reason.startswith("not certified") and len(cert.reason) > 20
        if not corr.success:
            assert "PnP failed" in corr.reason and "correction failed" in cert.reason


def test_right_keypoints_on_events_of_another_pose_are_not_certified(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    rng = np.random.default_rng(23)
    other_r = rotation([1.0, 0.0, 1.0], 35.0) @ R_TRUE
    frame, _, _ = event_frame(satty, other_r, T_TRUE + np.array([25.0, 15.0, 0.0]), rng)
    kp = scene["truth_px"] + rng.normal(0.0, 1.5, (18, 2))
    corr, cert = certify.Certifier(satty, K)(frame, kp, 100.0)
    assert corr.success
    assert not cert.certified
    assert "observation" in cert.reason or "model" in cert.reason
    # the same keypoints on their own frame pass
    assert certify.Certifier(satty, K)(scene["frame"], kp, 100.0)[1].certified


def brute_force_metrics(
    sil: np.ndarray, events: np.ndarray, box: list[float] | None
) -> tuple[float, float]:
    """(observation, model) px² by nearest-neighbour search over pixel lists."""
    ys, xs = np.nonzero(sil)
    if box is None:
        gw, gh = 0.25 * (xs.max() - xs.min() + 1), 0.25 * (ys.max() - ys.min() + 1)
        box = [xs.min() - gw, ys.min() - gh, xs.max() + gw, ys.max() + gh]
    ey, ex = np.nonzero(events)
    inside = (ex >= box[0]) & (ex <= box[2]) & (ey >= box[1]) & (ey <= box[3])
    ev = np.stack([ex[inside], ey[inside]], axis=1).astype(float)
    # the nearest silhouette pixel of an outside event is a border pixel (a pixel with a
    # 4-neighbour outside); an event inside is at 0
    padded = np.pad(sil, 1)
    interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    by, bx = np.nonzero(sil & ~interior)
    border = np.stack([bx, by], axis=1).astype(float)
    d_obs = np.array(
        [
            0.0 if sil[int(e[1]), int(e[0])] else np.min(np.sum((border - e) ** 2, axis=1))
            for e in ev
        ]
    )
    contours, _ = cv2.findContours(sil.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outline = np.unique(np.concatenate([c.reshape(-1, 2) for c in contours]), axis=0)
    all_ev = np.stack([ex, ey], axis=1).astype(float)
    d_mod = np.array([np.min(np.sum((all_ev - o) ** 2, axis=1)) for o in outline])
    return trimmed(d_obs), trimmed(d_mod)


def trimmed(d: np.ndarray) -> float:
    """The mean without the largest 10 % (rounded down), the certificate's statistic."""
    d = np.sort(d)
    return float(d[: len(d) - int(len(d) * 0.1)].mean())


def test_trimming_leaves_out_far_noise_clumps(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    """A handful of filtered noise events far from the target (3 % of the region's
    events, each > 60 px away) leave the certificate of the right pose unchanged."""
    mask = scene["mask"].copy()
    corr = certify.correct_keypoints(
        scene["truth_px"], satty.landmarks_mm, K, mask, satty.vertices_mm, satty.triangles
    )
    base = certify.certify(corr, mask, satty.vertices_mm, satty.triangles, K, threshold_px2=1e9)
    sil = certify.render_silhouette(
        satty.vertices_mm, satty.triangles, corr.rotation, corr.translation_mm, K, SHAPE
    )
    ys, xs = np.nonzero(sil)
    n_events = int(mask[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1].sum())
    clumps = max(1, int(0.03 * n_events) // 9)
    y0 = max(0, ys.min() - 70)
    for k in range(clumps):  # 3×3 clumps along a row above the silhouette
        x0 = xs.min() + 4 * k
        mask[y0 : y0 + 3, x0 : x0 + 3] = True
    noisy = certify.certify(corr, mask, satty.vertices_mm, satty.triangles, K, threshold_px2=1e9)
    assert noisy.observation_px2 == pytest.approx(base.observation_px2, abs=2.0)
    # the plain mean (an exact distance transform of the silhouette) rises by far more
    gy, gx = 0.25 * (ys.max() - ys.min() + 1), 0.25 * (xs.max() - xs.min() + 1)
    ey, ex = np.nonzero(mask)
    inside = (ex >= xs.min() - gx) & (ex <= xs.max() + gx) & (ey >= ys.min() - gy)
    inside &= ey <= ys.max() + gy
    dist = cv2.distanceTransform((~sil).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    plain = float(np.mean(dist[ey[inside], ex[inside]].astype(float) ** 2))
    assert plain > base.observation_px2 + 50.0


@pytest.mark.parametrize("box", [None, [150.0, 80.5, 640.0, 600.0], [0.0, 0.0, 400.0, 719.0]])
def test_certificate_metrics_match_a_brute_force_search(
    satty: targets.Target, scene: dict[str, np.ndarray], box: list[float] | None
) -> None:
    mask = scene["mask"]
    corr = certify.correct_keypoints(
        scene["truth_px"], satty.landmarks_mm, K, mask, satty.vertices_mm, satty.triangles
    )
    cert = certify.certify(
        corr, mask, satty.vertices_mm, satty.triangles, K, threshold_px2=1e9, box=box
    )
    sil = certify.render_silhouette(
        satty.vertices_mm, satty.triangles, corr.rotation, corr.translation_mm, K, SHAPE
    )
    obs, mod = brute_force_metrics(sil, mask, box)
    assert cert.certified, cert.reason
    assert cert.observation_px2 == pytest.approx(obs, rel=1e-4, abs=1e-6)
    assert cert.model_px2 == pytest.approx(mod, rel=1e-4, abs=1e-6)


def test_a_box_without_events_is_not_certified(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    mask = scene["mask"].copy()
    mask[:50, :50] = False
    corr = certify.correct_keypoints(
        scene["truth_px"], satty.landmarks_mm, K, mask, satty.vertices_mm, satty.triangles
    )
    args = (corr, mask, satty.vertices_mm, satty.triangles, K)
    cert = certify.certify(*args, threshold_px2=100.0, box=[0.0, 0.0, 49.0, 49.0])
    assert not cert.certified and "no filtered events" in cert.reason
    for bad in ([10, 10, 5, 20], [0, 0, 10], [0, 0, np.inf, 10]):
        with pytest.raises(FreshValueError, match="box"):
            certify.certify(*args, threshold_px2=100.0, box=bad)


def test_failures_of_the_correction_are_not_certified(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    kp = np.full((18, 2), np.nan)
    kp[:3] = scene["truth_px"][:3]
    corr = certify.correct_keypoints(
        kp, satty.landmarks_mm, K, scene["mask"], satty.vertices_mm, satty.triangles
    )
    assert not corr.success and "PnP failed" in corr.reason
    assert np.isnan(corr.keypoints_px).all() and not corr.inliers.any()
    cert = certify.certify(
        corr, scene["mask"], satty.vertices_mm, satty.triangles, K, threshold_px2=100.0
    )
    assert not cert.certified and "correction failed" in cert.reason
    # too few inliers: a certificate that asks for more than there are
    kp = scene["truth_px"].copy()
    kp[8:] = np.nan
    corr = certify.correct_keypoints(
        kp, satty.landmarks_mm, K, scene["mask"], satty.vertices_mm, satty.triangles
    )
    assert corr.success and corr.num_inliers == 8
    cert = certify.certify(
        corr,
        scene["mask"],
        satty.vertices_mm,
        satty.triangles,
        K,
        threshold_px2=100.0,
        min_inliers=10,
    )
    assert not cert.certified and "8 inliers, 10 needed" in cert.reason


def test_correct_and_certify_reject_bad_arguments(
    satty: targets.Target, scene: dict[str, np.ndarray]
) -> None:
    lm, v, tri, mask = satty.landmarks_mm, satty.vertices_mm, satty.triangles, scene["mask"]
    kp = scene["truth_px"]
    with pytest.raises(FreshValueError, match="landmarks_mm"):
        certify.correct_keypoints(kp, lm[:10], K, mask, v, tri)
    with pytest.raises(FreshValueError, match="events_mask"):
        certify.correct_keypoints(kp, lm, K, mask.astype(np.uint8), v, tri)  # type: ignore[arg-type]
    with pytest.raises(FreshValueError, match="threshold_px"):
        certify.correct_keypoints(kp, lm, K, mask, v, tri, threshold_px=0.0)
    with pytest.raises(FreshValueError, match="weight"):
        certify.correct_keypoints(kp, lm, K, mask, v, tri, weight=-1.0)
    with pytest.raises(FreshValueError, match="iterations"):
        certify.correct_keypoints(kp, lm, K, mask, v, tri, iterations=-1)
    corr = certify.correct_keypoints(kp, lm, K, mask, v, tri)
    with pytest.raises(FreshValueError, match="correction"):
        certify.certify("nope", mask, v, tri, K, threshold_px2=1.0)  # type: ignore[arg-type]
    with pytest.raises(FreshValueError, match="threshold_px2"):
        certify.certify(corr, mask, v, tri, K, threshold_px2=-1.0)
    with pytest.raises(FreshValueError, match="min_inliers"):
        certify.certify(corr, mask, v, tri, K, threshold_px2=1.0, min_inliers=-2)


def test_threshold_schedule() -> None:
    assert certify.threshold_schedule(0) == 100.0
    assert certify.threshold_schedule(10) == pytest.approx(100.0 * 0.975**10, rel=1e-12)
    assert certify.threshold_schedule(3, start=50.0, factor=0.5) == pytest.approx(6.25)
    with pytest.raises(FreshValueError, match="epoch"):
        certify.threshold_schedule(-1)
    with pytest.raises(FreshValueError, match="epoch"):
        certify.threshold_schedule(1.5)  # type: ignore[arg-type]
    with pytest.raises(FreshValueError, match="factor"):
        certify.threshold_schedule(1, factor=1.2)
    with pytest.raises(FreshValueError, match="start"):
        certify.threshold_schedule(1, start=0.0)


def test_certifier_on_a_frame_without_events(satty: targets.Target) -> None:
    certifier = certify.Certifier("satty", K)
    kp = project(satty.landmarks_mm, R_TRUE, T_TRUE)
    corr, cert = certifier(np.full(SHAPE, 127, np.uint8), kp, 100.0)
    assert corr.success and "no events" in corr.reason
    assert not cert.certified and "no filtered events" in cert.reason


def test_certifier_checks_the_landmark_count(scene: dict[str, np.ndarray]) -> None:
    certifier = certify.Certifier("satty", K)
    with pytest.raises(FreshValueError, match="keypoints_px"):
        certifier(scene["frame"], scene["truth_px"][:17], 100.0)
    with pytest.raises(FreshValueError, match="event_frame"):
        certifier(scene["frame"].astype(np.float32), scene["truth_px"], 100.0)  # type: ignore[arg-type]
    with pytest.raises(FreshValueError, match="target"):
        certify.Certifier(3, K)  # type: ignore[arg-type]
    with pytest.raises(FreshValueError, match="K"):
        certify.Certifier("satty", np.zeros((3, 3)))
