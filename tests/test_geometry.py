"""Tests of fresh.geometry: PnP against OpenCV, RANSAC, the clustered-outlier case,
Alg. 1 gating, CMKD, uncertainty, fusion and metrics. All problems are seeded."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import fresh.geometry as g
from fresh.exceptions import FreshValueError


def make_problem(seed: int, n: int = 18, noise_px: float = 2.0, planar: bool = False):
    """A FRESH-like problem: 800×720 K, ≈0.45 m object at 0.8–1.2 m, millimetres."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(1300, 2400)
    K = np.array([[f, 0, 400.0], [0, f, 360.0], [0, 0, 1]])
    R, _ = cv2.Rodrigues(rng.normal(size=3) * 1.5)
    t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(800, 1200)])
    P = rng.uniform(-225, 225, (n, 3))
    if planar:
        P[:, 2] = 0
    else:
        P[:, 2] *= 80 / 225
    x = (K @ (P @ R.T + t).T).T
    uv = x[:, :2] / x[:, 2:] + rng.normal(scale=noise_px, size=(n, 2))
    return K, R, t, P, uv


def add_outliers(uv: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = uv.copy()
    k = round(fraction * len(uv))
    idx = rng.choice(len(uv), k, replace=False)
    lo, hi = uv.min(0), uv.max(0)
    out[idx] = rng.uniform(lo, hi, (k, 2))
    mask = np.ones(len(uv), bool)
    mask[idx] = False
    return out, mask


def rot_err_deg(Ra, Rb):
    return float(g.rotation_errors_deg(Ra[None], Rb[None])[0])


@pytest.mark.parametrize("planar", [False, True])
def test_solve_pnp_noise_free_is_exact(planar):
    for seed in range(20):
        K, R, t, P, uv = make_problem(seed, n=10, noise_px=0.0, planar=planar)
        r = g.solve_pnp(uv, P, K)
        assert r.success and r.status == "success"
        assert np.linalg.norm(r.rotation - R) < 1e-9
        assert np.linalg.norm(r.translation - t) / np.linalg.norm(t) < 1e-9


def test_solve_pnp_agrees_with_opencv_within_noise():
    for seed in range(30):
        K, _R, t, P, uv = make_problem(seed, n=18, noise_px=2.0)
        ok, rvec, tvec = cv2.solvePnP(P, uv, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        Rcv, _ = cv2.Rodrigues(rvec)
        r = g.solve_pnp(uv, P, K)
        # Both minimise the same reprojection error: they agree far below the noise.
        assert np.linalg.norm(r.translation - tvec.ravel()) < 0.05
        assert rot_err_deg(r.rotation, Rcv) < 0.01
        # And both are within the noise of the truth.
        assert np.linalg.norm(r.translation - t) < 30


def test_ransac_agrees_with_opencv_ransac():
    agree = 0
    for seed in range(20):
        K, _R, t, P, uv = make_problem(seed, n=36, noise_px=1.5)
        uvo, _ = add_outliers(uv, 0.4, seed)
        ok, rvec, tvec, _ = cv2.solvePnPRansac(
            P,
            uvo,
            K,
            None,
            iterationsCount=1000,
            reprojectionError=8.0,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP,
        )
        r = g.ransac_pnp(uvo, P, K, threshold_px=8.0, preset="fast", seed=seed)
        assert r.success
        assert np.linalg.norm(r.translation - t) < 30
        if ok:
            Rcv, _ = cv2.Rodrigues(rvec)
            if (
                np.linalg.norm(r.translation - tvec.ravel()) < 30
                and rot_err_deg(r.rotation, Rcv) < 2
            ):
                agree += 1
    assert agree >= 18


@pytest.mark.parametrize("preset", ["fast", "fixed-10k"])
def test_ransac_matches_the_inlier_oracle(preset):
    hits = 0
    for seed in range(20):
        K, _R, t, P, uv = make_problem(seed, n=36, noise_px=2.0)
        uvo, mask = add_outliers(uv, 0.5, seed + 100)
        oracle = g.solve_pnp(uv[mask], P[mask], K)
        r = g.ransac_pnp(
            uvo, P, K, preset=preset, iterations=2000 if preset == "fixed-10k" else None, seed=seed
        )
        assert r.success
        e_r = np.linalg.norm(r.translation - t)
        e_o = np.linalg.norm(oracle.translation - t)
        hits += e_r <= 1.1 * e_o + 0.5
    assert hits >= 19


def _few_inlier_problem(seed):
    K, _R, _t, P, uv = make_problem(seed, n=8, noise_px=0.0)
    rng = np.random.default_rng(seed)
    bad = uv + rng.choice([-1, 1], uv.shape) * rng.uniform(100, 300, uv.shape)
    bad[:3] = uv[:3]  # three consistent points only: at most 3 inliers
    return K, P, bad


def test_too_few_inliers_status_and_opencv_parity():
    """With < 4 inliers: fresh reports a failure status (no NaN, no silent zero pose);
    the parity flag reproduces OpenCV's zero pose and its failure."""
    for seed in range(10):
        K, P, uv = _few_inlier_problem(seed)
        r = g.ransac_pnp(uv, P, K, threshold_px=0.5, preset="fast", seed=seed)
        assert not r.success
        assert r.status in ("too_few_inliers", "degenerate")
        assert r.rotation is None and r.translation is None and r.rmse_px is None
        p = g.ransac_pnp(uv, P, K, threshold_px=0.5, preset="paper", seed=seed)
        assert not p.success
        np.testing.assert_array_equal(p.rotation, np.eye(3))
        np.testing.assert_array_equal(p.translation, np.zeros(3))
        ok, _, _, inl = cv2.solvePnPRansac(
            P, uv, K, None, iterationsCount=10000, reprojectionError=0.5, flags=cv2.SOLVEPNP_EPNP
        )
        n_cv = 0 if inl is None else len(inl)
        assert n_cv < 4 and not ok  # OpenCV fails on the same problem
        assert p.success == bool(ok)


def _garbage(seed: int):
    """Two channels of 18 landmarks with no true match: the 2D points are uniform in the
    object's image box."""
    K, _R, _t, P, uv = make_problem(seed, n=18, noise_px=0.0)
    rng = np.random.default_rng(seed + 5)
    lo, hi = uv.min(0), uv.max(0)
    return K, np.vstack([P, P]), rng.uniform(lo, hi, (36, 2))


def test_garbage_fails_where_opencv_reports_success():
    ids = np.r_[np.arange(18), np.arange(18)]
    ch = [0] * 18 + [1] * 18
    fresh_ok = opencv_ok = paper_ok = 0
    trials = 100
    for seed in range(trials):
        K, P, uv = _garbage(seed)
        r = g.ransac_pnp(uv, P, K, channels=ch, landmark_ids=ids, seed=seed)
        fresh_ok += r.success
        assert r.success or r.status == "unsupported", r.status_detail
        if not r.success:
            assert "needed to rule out chance" in r.status_detail
            assert r.log10_nfa is not None and r.log10_nfa > 0
        if seed < 20:
            cv2.setRNGSeed(seed)
            ok, _, _, inl = cv2.solvePnPRansac(
                P, uv, K, None, iterationsCount=10000, reprojectionError=20.0,
                confidence=0.99, flags=cv2.SOLVEPNP_EPNP,
            )  # fmt: skip
            opencv_ok += bool(ok) and inl is not None and len(inl) >= 4
            paper_ok += g.ransac_pnp(
                uv, P, K, channels=ch, landmark_ids=ids, preset="paper", seed=seed
            ).success
    assert fresh_ok <= 1, f"{fresh_ok} of {trials} garbage problems succeeded"
    # OpenCV (the paper's counting) takes chance inliers for a pose; so does the
    # `paper` preset, which reproduces it.
    assert opencv_ok >= 10 and paper_ok >= 10, (opencv_ok, paper_ok)


def test_float32_copies_and_explicit_landmark_ids():
    K, _R, _t, P, uv = make_problem(4, n=18, noise_px=1.0)
    P32 = P.astype(np.float32).astype(np.float64)
    assert (P32 != P).any()
    p3 = np.vstack([P, P32])
    p2 = np.vstack([uv, uv + 0.5])
    ch = [0] * 18 + [1] * 18
    implicit = g.ransac_pnp(p2, p3, K, channels=ch, seed=1)
    explicit = g.ransac_pnp(
        p2, p3, K, channels=ch, landmark_ids=np.r_[np.arange(18), np.arange(18)], seed=1
    )
    assert implicit.success and explicit.success
    # One landmark seen twice: the same NFA (L = 18, c = 2) either way.
    assert implicit.log10_nfa == pytest.approx(explicit.log10_nfa)
    with pytest.raises(FreshValueError, match="landmark_ids"):
        g.ransac_pnp(p2, p3, K, landmark_ids=np.arange(35))
    with pytest.raises(FreshValueError, match="share this landmark id"):
        g.ransac_pnp(p2, p3, K, landmark_ids=np.zeros(36, dtype=int))


def test_presets_and_the_default():
    assert set(g.PRESETS) == {"fast", "paper", "fixed-10k"}
    K, _R, _t, P, uv = make_problem(2, n=18, noise_px=1.0)
    a = g.ransac_pnp(uv, P, K, seed=3)
    b = g.ransac_pnp(uv, P, K, preset="fast", seed=3)
    assert a.iterations == b.iterations < 10_000
    np.testing.assert_array_equal(a.rotation, b.rotation)
    p = g.ransac_pnp(uv, P, K, preset="fixed-10k", seed=3)
    assert p.iterations == 10_000
    with pytest.raises(FreshValueError, match="preset"):
        g.ransac_pnp(uv, P, K, preset="opencv")
    with pytest.raises(FreshValueError, match="acceptance"):
        g.ransac_pnp(uv, P, K, acceptance="any")  # type: ignore[arg-type]


def clustered_frame(seed: int):
    """Two channels of the same 18 landmarks; one channel shifted together by 40–80 px
    (the PEERS.md clustered case). The shifted channel is noisier in its MC samples."""
    K, R, t, P, uv0 = make_problem(seed, n=18, noise_px=0.0)
    rng = np.random.default_rng(seed + 999)
    ang = rng.uniform(0, 2 * np.pi)
    shift = rng.uniform(40, 80) * np.array([np.cos(ang), np.sin(ang)])
    shifted_channel = int(rng.integers(0, 2))
    # The shifted channel is consistent: the projection under a pose moved sideways by
    # the shift (≈ shift · Z / f), with the same noise as the good channel, so RANSAC
    # cannot tell the clusters apart.
    t_bad = t + np.array([shift[0], shift[1], 0.0]) * t[2] / K[0, 0]
    xb = (K @ (P @ R.T + t_bad).T).T
    good = uv0 + rng.normal(scale=1.0, size=uv0.shape)
    bad = xb[:, :2] / xb[:, 2:] + rng.normal(scale=1.0, size=uv0.shape)
    rgb, ev = (bad, good) if shifted_channel == 0 else (good, bad)
    lo, hi = good.min(0), good.max(0)
    pad = 0.1 * (hi - lo)
    bbox = np.concatenate([lo - pad, hi + pad])
    q = 32
    s_good = good[None] + rng.normal(scale=1.0, size=(q, 18, 2))
    s_bad = bad[None] + rng.normal(scale=6.0, size=(q, 18, 2))
    s_rgb, s_ev = (s_bad, s_good) if shifted_channel == 0 else (s_good, s_bad)
    return K, R, t, P, rgb, ev, bbox, s_rgb, s_ev, shifted_channel


def test_clustered_outliers_ransac_alone_vs_cmkd_uncertainty():
    """RANSAC alone picks the wrong cluster about half the time (as every peer does);
    CMKD + uncertainty picks the right one whenever the shifted channel is more
    uncertain.

    α must suit the object's apparent size (the paper tunes it on synthetic data at the
    mission's distances): this ≈0.45 m object at ≈1 m fills ≈1000 px, so α = 0.02 puts
    the threshold near 25 px, between the 1–2 px agreement and the 40–80 px shift."""
    n = 40
    ransac_ok = 0
    fused_ok = 0
    for seed in range(n):
        K, _R, t, P, rgb, ev, bbox, s_rgb, s_ev, shifted = clustered_frame(seed)
        both = g.ransac_pnp(
            np.vstack([rgb, ev]),
            np.vstack([P, P]),
            K,
            channels=[0] * 18 + [1] * 18,
            preset="fast",
            seed=seed,
        )
        ransac_ok += both.success and np.linalg.norm(both.translation - t) < 10 * 3
        f = g.fuse(
            P,
            rgb,
            ev,
            bbox,
            K,
            samples_rgb=s_rgb,
            samples_event=s_ev,
            alpha=0.02,
            preset="fast",
            seed=seed,
        )
        assert f.branch == ("event" if shifted == 0 else "rgb"), f.reason
        assert f.cmkd_px > f.threshold_px
        assert f.success
        fused_ok += np.linalg.norm(f.pnp.translation - t) < 10
    assert 0.2 * n <= ransac_ok <= 0.8 * n, ransac_ok
    assert fused_ok == n


def test_fuse_runs_both_channels_when_they_agree():
    K, _R, _t, P, uv = make_problem(5, n=18, noise_px=1.0)
    rng = np.random.default_rng(5)
    ev = uv + rng.normal(scale=1.0, size=uv.shape)
    bbox = np.concatenate([uv.min(0), uv.max(0)])
    f = g.fuse(P, uv, ev, bbox, K, preset="fast")
    assert f.branch == "both"
    assert f.pnp.inliers.shape == (36,)
    assert f.pnp.inliers_per_channel.tolist() == [18, 18]
    with pytest.raises(FreshValueError, match="uncertainty"):
        g.fuse(P, uv, uv + 200, bbox, K, preset="fast")


def test_channel_uncertainty_matches_numpy():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(32, 18, 2)) * rng.uniform(0.5, 3, (1, 18, 2))
    per = s.std(axis=0).mean(axis=1)
    assert g.channel_uncertainty(s) == pytest.approx(3 * per.mean(), rel=1e-12)
    assert g.channel_uncertainty(s, k_sigma=2, aggregation="median") == pytest.approx(
        2 * np.median(per), rel=1e-12
    )


def test_cmkd_and_alpha():
    a = np.zeros((4, 2))
    b = np.array([[1.0, 0], [2, 0], [3, 0], [10, 0]])
    assert g.cmkd(a, b) == 2.5
    assert g.cmkd_threshold([0, 0, 30, 40], 0.2) == pytest.approx(10.0)
    kp = np.array([[[0, 0], [1, 0], [0, 2]], [[0, 0], [3, 0], [0, 3]]], float)
    boxes = np.array([[0, 0, 3, 4], [0, 0, 6, 8]], float)
    assert g.calibrate_alpha(kp, boxes) == pytest.approx((2 / 5 + 3 / 10) / 2)


def test_box_gate_algorithm_one():
    gate = g.BoxGate()
    a = [0, 0, 10, 10]
    assert gate.update(a, 0.5).source == "initial"
    r = gate.update([0, 0, 10, 11], 0.97)
    assert r.source == "reused" and r.score == 0.5
    assert gate.update([0.5, 0, 10.5, 10], 0.99).source == "accepted"
    assert gate.update([50, 50, 60, 60], 0.999).source == "reused"
    fb = g.BoxGate()
    r = fb.update([40, 40, 45, 45], 0.3, fallback_bbox=[0, 0, 10, 10], fallback_score=0.99)
    assert r.source == "fallback"
    boxes, _scores, src = g.BoxGate(score_threshold=0.5).run(
        [[0, 0, 1, 1], [0, 0, 1, 1]], [0.9, 0.9]
    )
    assert src == ["initial", "accepted"] and boxes.shape == (2, 4)


def test_metrics():
    R = np.stack(
        [cv2.Rodrigues(np.array([0, 0, a]))[0] for a in (0.0, np.deg2rad(5), np.deg2rad(20))]
    )
    theta = g.rotation_errors_deg(R, np.stack([np.eye(3)] * 3))
    np.testing.assert_allclose(theta, [0, 5, 20], atol=1e-9)
    t = np.array([[0, 0, 1000.0]] * 3)
    te = t + np.array([[0, 0, 5.0], [0, 0, 20], [0, 0, 1]])
    m = g.pose_metrics(t, te, R, np.stack([np.eye(3)] * 3), subset=[0, 1])
    assert m["Omega"] == pytest.approx(2 / 3) and m["Theta"] == pytest.approx(2 / 3)
    assert m["Omega_subset"] == 0.5 and m["Theta_subset"] == 1.0
    v = np.array([True, True, False])
    m = g.pose_metrics(t, te, R, np.stack([np.eye(3)] * 3), valid=v)
    assert m["Omega"] == pytest.approx(1 / 3) and np.isinf(m["omega"][2])
    # identical quaternions up to sign; the clipped arccos returns exactly 0
    assert g.rotation_errors_deg([[1, 0, 0, 0]], [[-1, 0, 0, 1e-17]])[0] == 0.0
    mean, _s = g.kelvins_score([[1, 0, 0, 0]], [[0, 0, 1000.0]], [[1, 0, 0, 0]], [[0, 0, 1002.0]])
    assert mean == pytest.approx(2e-3)
    mean, _ = g.kelvins_score(
        [[1, 0, 0, 0]], [[0, 0, 1000.0]], [[1, 0, 0, 0]], [[0, 0, 1002.0]], spec2021=True
    )
    assert mean == 0.0
    xi, success = g.iou_metrics([[0, 0, 2, 2], [0, 0, 2, 2]], [[0, 0, 2, 2], [1, 0, 3, 2]])
    assert xi == pytest.approx((1 + 1 / 3) / 2) and success == 0.5


def test_batch_matches_single_calls():
    frames = [make_problem(s, n=36, noise_px=1.0) for s in range(8)]
    K = frames[0][0]
    P = frames[0][3]
    uv = []
    for i in range(8):
        _, R, t, _, _ = frames[i]
        x = (K @ (P @ R.T + t).T).T
        uv.append(add_outliers(x[:, :2] / x[:, 2:], 0.3, i)[0])
    uv = np.stack(uv)
    batch = g.ransac_pnp_batch(uv, P, K, preset="fast", seed=3)
    for i, r in enumerate(batch):
        single = g.ransac_pnp(uv[i], P, K, preset="fast", seed=3 + i)
        np.testing.assert_array_equal(r.translation, single.translation)
        assert r.success


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda K, P, uv: g.solve_pnp(uv[:3], P[:3], K), "at least 4"),
        (lambda K, P, uv: g.solve_pnp(uv, P[:-1], K), "points_3d has 9"),
        (lambda K, P, uv: g.solve_pnp(uv[:, :1], P, K), "points_2d: shape"),
        (
            lambda K, P, uv: g.solve_pnp(np.where(np.arange(10)[:, None] == 4, np.nan, uv), P, K),
            r"points_2d: element \(4, 0\) is not finite",
        ),
        (lambda K, P, uv: g.solve_pnp(uv, P, np.zeros((3, 3))), "K"),
        (
            lambda K, P, uv: g.solve_pnp(uv, P, K * np.array([[0, 1, 1], [1, 1, 1], [1, 1, 1]])),
            "fx = 0",
        ),
        (lambda K, P, uv: g.ransac_pnp(uv, P, K, channels=[0] * 9), "channels"),
        (lambda K, P, uv: g.ransac_pnp(uv, P, K, threshold_px=-1), "threshold_px"),
        (lambda K, P, uv: g.ransac_pnp(uv, P, K, solver="dlt"), "solver"),
        (lambda K, P, uv: g.solve_pnp(uv, np.full_like(P, np.inf), K), "points_3d"),
    ],
)
def test_bad_inputs_raise_value_errors_naming_the_argument(call, message):
    K, _R, _t, P, uv = make_problem(0, n=10)
    with pytest.raises(ValueError, match=message):
        call(K, P, uv)


def test_native_errors_are_fresh_value_errors():
    from fresh import _fresh

    K, _R, _t, P, _uv = make_problem(0, n=10)
    with pytest.raises(FreshValueError, match="points_2d"):
        _fresh.geometry_solve_pnp(np.full((10, 2), np.nan), P, K, None, True)


def _cube() -> tuple[np.ndarray, list[list[int]]]:
    v = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=float)
    f = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    return v, f


def test_points_in_view_of_a_cube() -> None:
    v, f = _cube()
    pose = np.eye(4)
    pose[2, 3] = 10.0  # the camera at z = -10 in model coordinates sees the z = -1 face
    seen = g.points_in_view(v, v, f, pose)
    assert seen.tolist() == [True] * 4 + [False] * 4
    flipped = pose.copy()
    flipped[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # turned by 180° about y
    both = g.points_in_view(v, v, f, np.stack([pose, flipped]))
    assert both.shape == (2, 8) and both[1].tolist() == [False] * 4 + [True] * 4
    behind = pose.copy()
    behind[2, 3] = -10.0
    assert not g.points_in_view(v, v, f, behind).any()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"faces": [[0, 1]]}, "at least three"),
        ({"faces": [[0, 1, 99]]}, "index 99"),
        ({"faces": [[0, -1, 2]]}, "face 0"),
        ({"vertices": np.full((8, 2), 1.0)}, "vertices"),
        ({"camera_from_model": np.eye(3)}, "camera_from_model"),
        ({"tolerance": -1.0}, "tolerance"),
    ],
)
def test_points_in_view_names_bad_inputs(kwargs: dict, message: str) -> None:
    v, f = _cube()
    args = {"points_3d": v, "vertices": v, "faces": f, "camera_from_model": np.eye(4)}
    args.update(kwargs)
    with pytest.raises(FreshValueError, match=message):
        g.points_in_view(**args)


def test_points_in_view_agrees_with_the_renderers_depth_buffer() -> None:
    """On the procedural satty, seen from random directions: a landmark is in view where
    the rendered depth at its pixel is its own depth (not a nearer surface)."""
    from fresh import _fresh
    from fresh.synth import HEIGHT, K_FRESH, WIDTH

    tgt = _fresh.SynthTarget("satty")
    verts = tgt.vertices_mm.astype(np.float64)
    tris = [list(map(int, t)) for t in tgt.triangles]
    lms = np.asarray(tgt.landmarks_mm, dtype=np.float64)
    rng = np.random.default_rng(4)
    agree, n, hidden = 0, 0, 0
    for _ in range(12):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, [0.0, 0.0, 600.0]
        _, depth = tgt.render(
            pose, K=K_FRESH, width=WIDTH, height=HEIGHT, sun_direction_cam=[0, 0, -1]
        )
        seen = g.points_in_view(lms, verts, tris, pose)
        cam = lms @ R.T + pose[:3, 3]
        px = cam @ K_FRESH.T
        uv = np.rint(px[:, :2] / px[:, 2:]).astype(int)
        for i, (u, v) in enumerate(uv):
            d = depth[
                v - 1 : v + 2, u - 1 : u + 2
            ]  # the 3×3 neighbourhood: edges land on either side
            by_depth = bool((d >= cam[i, 2] - 1.0).any())
            agree += by_depth == bool(seen[i])
            n += 1
            hidden += not seen[i]
    assert 0.2 * n < hidden < 0.8 * n  # both kinds occur
    assert agree / n >= 0.95, (agree, n)


def _yaml_list(text: str, key: str) -> list[float]:
    """The ``data: [...]`` list under ``key`` of a ROS camera_info YAML file."""
    import re

    block = text.split(key + ":", 1)[1]
    return [float(v) for v in re.search(r"data:\s*\[([^\]]*)\]", block).group(1).split(",")]  # type: ignore[union-attr]


def test_the_rigs_eight_coefficient_distortion(shared_data):
    """The raw FRESH calibration's rational model (8 coefficients): points projected by
    OpenCV through it give back the pose."""
    text = (shared_data / "fresh-calibration" / "calibration-event.yml").read_text()
    K = np.reshape(_yaml_list(text, "camera_matrix"), (3, 3))
    dist = np.asarray(_yaml_list(text, "distortion_coefficients"))
    assert len(dist) == 8
    # the rational terms too, so that all eight count
    dist8 = dist + np.r_[0, 0, 0, 0, 0, 0.05, -0.02, 0.01]
    rng = np.random.default_rng(8)
    P = rng.uniform(-50, 50, (18, 3))
    rvec, t = np.array([0.3, -0.4, 0.2]), np.array([10.0, -5.0, 600.0])
    for d in (dist, dist8):
        uv, _ = cv2.projectPoints(P, rvec, t, K, d)
        r = g.solve_pnp(uv.reshape(-1, 2), P, K, distortion=d)
        assert r.success
        np.testing.assert_allclose(r.translation, t, atol=1e-6)
        np.testing.assert_allclose(r.rotation, cv2.Rodrigues(rvec)[0], atol=1e-9)
    with pytest.raises(FreshValueError, match="at most 8"):
        g.solve_pnp(uv.reshape(-1, 2), P, K, distortion=np.zeros(12))


def test_a_native_panic_is_a_fresh_error():
    import fresh
    from fresh import _fresh

    with pytest.raises(fresh.FreshInternalError, match=r"internal error.*boom 42"):
        _fresh._debug_panic("boom 42")
    assert issubclass(fresh.FreshInternalError, fresh.FreshError)
