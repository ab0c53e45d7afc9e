"""The pose tracker (fresh.track) end to end from Python: filtering noisy poses of a
known trajectory, bridging gaps, the covariance of a PnP pose against OpenCV's solvePnP
on noisy keypoints (an independent oracle), the prior's keypoint gate and the symmetric
relabelling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fresh import track
from fresh.exceptions import FreshValueError

K = np.array([[800.0, 0.0, 400.0], [0.0, 800.0, 360.0], [0.0, 0.0, 1.0]])
DT_US = 33_333


def rot(v: np.ndarray) -> np.ndarray:
    r, _ = cv2.Rodrigues(np.asarray(v, dtype=np.float64).reshape(3, 1))
    return np.asarray(r)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(a @ b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def trajectory(n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A tumbling, drifting target: constant angular and linear velocity."""
    r0 = rot(np.array([0.4, -0.3, 0.9]))
    w = np.array([0.1, 0.3, -0.05])  # rad/s
    v = np.array([10.0, -5.0, 20.0])  # mm/s
    dt = DT_US * 1e-6
    rs = [rot(w * dt * k) @ r0 for k in range(n)]
    ts = [np.array([20.0, -10.0, 650.0]) + v * dt * k for k in range(n)]
    return rs, ts


SIGMA = np.array([0.01, 0.01, 0.005, 1.5, 1.5, 6.0])  # rad, mm


def noisy(rng: np.random.Generator, r: np.ndarray, t: np.ndarray) -> track.Measurement:
    e = rng.normal(0.0, SIGMA)
    return track.Measurement(rot(e[:3]) @ r, t + e[3:], np.diag(SIGMA**2))


def test_filtered_poses_beat_the_measurements_and_gaps_are_bridged() -> None:
    rng = np.random.default_rng(1)
    rs, ts = trajectory(300)
    tr = track.PoseTracker()
    meas_err, filt_err = [], []
    for k, (r, t) in enumerate(zip(rs, ts, strict=True)):
        gap = 150 <= k < 180  # one second without measurements
        m = noisy(rng, r, t)
        step = tr.step(k * DT_US, [] if gap else [m])
        assert step.state is not None
        assert step.event == ("initialised" if k == 0 else "coasted" if gap else "updated")
        if k >= 30 and not gap:
            meas_err.append(np.linalg.norm(m.translation - t))
            filt_err.append(np.linalg.norm(step.state.translation - t))
        if gap:
            # the prediction stays within its own 4σ
            err = np.linalg.norm(step.state.translation - t)
            assert err < 4.0 * np.sqrt(np.trace(step.state.pose_covariance[3:, 3:]))
            assert angle_deg(step.state.rotation, r) < 4.0 * np.degrees(
                np.sqrt(np.trace(step.state.pose_covariance[:3, :3]))
            )
    assert np.sqrt(np.mean(np.square(filt_err))) < 0.6 * np.sqrt(np.mean(np.square(meas_err)))


def test_the_covariance_grows_while_coasting_and_the_track_is_lost_after_max_coast() -> None:
    rng = np.random.default_rng(2)
    rs, ts = trajectory(20)
    tr = track.PoseTracker(track.TrackerOptions(max_coast_s=0.5))
    for k in range(10):
        tr.step(k * DT_US, [noisy(rng, rs[k], ts[k])])
    sig = []
    for k in range(10, 25):
        s = tr.step(k * DT_US)
        if s.state is not None:
            sig.append(s.state.sigma_translation_mm)
    assert len(sig) == 15 and np.all(np.diff(sig) > 0)
    # 0.5 s = 15 frames after the last measurement (frame 9): lost from frame 25 on
    assert tr.step(25 * DT_US).event == "uninitialised"
    assert tr.step(26 * DT_US, [noisy(rng, rs[0], ts[0])]).event == "reinitialised"


def test_outliers_are_rejected_and_time_must_not_run_backwards() -> None:
    rng = np.random.default_rng(3)
    rs, ts = trajectory(40)
    tr = track.PoseTracker()
    for k in range(30):
        tr.step(k * DT_US, [noisy(rng, rs[k], ts[k])])
    bad = noisy(rng, rs[30], ts[30] + np.array([0.0, 150.0, 0.0]))
    step = tr.step(30 * DT_US, [bad])
    assert step.event == "rejected" and step.mahalanobis2 is not None
    assert step.mahalanobis2 > tr.options.gate_chi2
    assert step.state is not None and np.linalg.norm(step.state.translation - ts[30]) < 10.0
    with pytest.raises(FreshValueError, match="time order"):
        tr.step(29 * DT_US, [noisy(rng, rs[29], ts[29])])
    with pytest.raises(FreshValueError, match="positive definite"):
        tr.step(31 * DT_US, [track.Measurement(rs[31], ts[31], -np.eye(6))])
    with pytest.raises(FreshValueError, match="shape"):
        tr.step(31 * DT_US, [track.Measurement(rs[31], ts[31], np.eye(3))])


def test_a_wrong_first_pose_is_tentative_and_gives_way_to_the_right_ones() -> None:
    """A track is confirmed after ``confirm_after`` gated measurements: before, its first
    rejection restarts it from the new measurement (one wrong first pose cost five
    frames before), and a confirmed track holds against a single outlier."""
    rng = np.random.default_rng(5)
    rs, ts = trajectory(12)
    wrong = noisy(rng, rs[0], ts[0] + np.array([0.0, 200.0, 0.0]))
    tr = track.PoseTracker()
    first = tr.step(0, [wrong])
    assert (first.event, first.confirmed, tr.confirmed) == ("initialised", False, False)
    got = [tr.step(k * DT_US, [noisy(rng, rs[k], ts[k])]) for k in range(1, 8)]
    assert [(s.event, s.confirmed) for s in got[:3]] == [
        ("reinitialised", False),
        ("updated", False),
        ("updated", True),
    ]
    assert all(s.event == "updated" for s in got[3:]) and tr.confirmed
    last = got[-1].state
    assert last is not None and np.linalg.norm(last.translation - ts[7]) < 10.0
    out = tr.step(8 * DT_US, [noisy(rng, rs[8], ts[8] + np.array([0.0, 200.0, 0.0]))])
    assert (out.event, out.confirmed) == ("rejected", True)
    # the smoother runs the same filter: its stretch starts at the re-initialisation
    frames = [(0, [wrong])] + [(k * DT_US, [noisy(rng, rs[k], ts[k])]) for k in range(1, 8)]
    sm = track.smooth(frames)
    assert [s.event for s in sm[:2]] == ["initialised", "reinitialised"]
    sm1 = sm[1].state
    assert sm1 is not None and np.linalg.norm(sm1.translation - ts[1]) < 10.0
    # confirm_after=0: confirmed at once, as before the option
    now = track.PoseTracker(track.TrackerOptions(confirm_after=0))
    assert now.step(0, [wrong]).confirmed
    assert now.step(DT_US, [noisy(rng, rs[1], ts[1])]).event == "rejected"


def test_the_pose_covariance_matches_opencvs_spread_over_noisy_keypoints() -> None:
    """Oracle: cv2.solvePnP (iterative LM) on keypoints with known pixel noise, many
    draws; the spread of its poses against the predicted σ²(JᵀJ)⁻¹."""
    rng = np.random.default_rng(4)
    r_true, t_true = rot(np.array([0.3, 0.5, -0.2])), np.array([15.0, -20.0, 600.0])
    pts = rng.uniform(-60.0, 60.0, (18, 3))
    cam = pts @ r_true.T + t_true
    px = cam[:, :2] / cam[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
    sigma = 2.0
    cov = track.pose_covariance(r_true, t_true, K, pts, sigma)
    rvec0, _ = cv2.Rodrigues(r_true)
    errs = []
    for _ in range(1500):
        noisy_px = px + rng.normal(0.0, sigma, px.shape)
        ok, rvec, tvec = cv2.solvePnP(
            pts, noisy_px, K, None, rvec0.copy(), t_true.reshape(3, 1).copy(), True
        )
        assert ok
        r_est, _ = cv2.Rodrigues(rvec)
        dtheta, _ = cv2.Rodrigues(r_est @ r_true.T)  # left error: R_est = exp(δθ) R_true
        errs.append(np.concatenate([dtheta.reshape(3), tvec.reshape(3) - t_true]))
    emp = np.cov(np.asarray(errs).T)
    ratio = np.diag(emp) / np.diag(cov)
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio


def test_pose_covariance_refuses_a_degenerate_or_unconstrained_set() -> None:
    with pytest.raises(FreshValueError, match="at least 3"):
        track.pose_covariance(np.eye(3), [0, 0, 500.0], K, np.zeros((2, 3)), 1.0)
    with pytest.raises(FreshValueError, match="behind the camera"):
        track.pose_covariance(np.eye(3), [0, 0, -500.0], K, np.ones((4, 3)), 1.0)
    with pytest.raises(FreshValueError, match="sigma_px"):
        track.pose_covariance(np.eye(3), [0, 0, 500.0], K, np.eye(3) * 10, 0.0)


def test_the_prior_keeps_the_keypoints_where_the_prediction_expects_them() -> None:
    uv = np.array([[100.0, 100.0], [200.0, 150.0], [300.0, 120.0]])
    cov = np.array([np.eye(2) * 4.0, np.eye(2) * 100.0, np.eye(2) * 4.0])  # σ 2, 10, 2 px
    kp = uv + np.array([[10.0, 0.0], [0.0, 45.0], [30.0, 0.0]])
    got = track.prior_keypoint_mask(kp, uv, cov, threshold_px=20.0, n_sigma=3.0)
    # radii 26, 50, 26 px: in, in, out
    assert got.tolist() == [True, True, False]
    kp[0] = np.nan
    assert not track.prior_keypoint_mask(kp, uv, cov, threshold_px=20.0)[0]


def test_the_relabelling_closest_to_the_prediction_is_chosen() -> None:
    uv = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    swap = (1, 0, 3, 2)  # landmark i looks like landmark swap[i]
    kp = uv[list(swap)] + 0.5  # the network put each keypoint on its twin's place
    got, k = track.closest_relabelling(kp, uv, [swap])
    assert k == 1 and np.allclose(got, uv + 0.5)
    same, k0 = track.closest_relabelling(uv + 0.5, uv, [swap])
    assert k0 == 0 and np.allclose(same, uv + 0.5)
    with pytest.raises(FreshValueError, match="permutation"):
        track.closest_relabelling(kp, uv, [(0, 0, 1, 2)])


def test_measurement_sigma_takes_the_largest_noise_estimate() -> None:
    assert track.measurement_sigma_px(None, 0) == 1.0
    # 10 inliers: rmse × √(20 / 14)
    assert track.measurement_sigma_px(3.0, 10) == pytest.approx(3.0 * np.sqrt(20 / 14))
    assert track.measurement_sigma_px(1.0, 10, 15.0, k_sigma=3.0) == pytest.approx(5.0)


def test_the_smoother_uses_the_frames_after_a_gap() -> None:
    """Forward filter and smoother on the same measurements with a one-second gap: the
    smoothed poses in the gap are closer to the truth than the filter's predictions, the
    events are the filter's, and the smoothed covariance is no larger."""
    rng = np.random.default_rng(6)
    rs, ts = trajectory(150)
    frames = [(k * DT_US, [] if 60 <= k < 90 else [noisy(rng, rs[k], ts[k])]) for k in range(150)]
    tr = track.PoseTracker()
    filtered = [tr.step(t, c) for t, c in frames]
    smoothed = track.smooth(frames)
    assert [s.event for s in smoothed] == [f.event for f in filtered]
    gap = range(60, 90)
    err_f = [np.linalg.norm(filtered[k].state.translation - ts[k]) for k in gap]  # type: ignore[union-attr]
    err_s = [np.linalg.norm(smoothed[k].state.translation - ts[k]) for k in gap]  # type: ignore[union-attr]
    assert np.mean(err_s) < 0.5 * np.mean(err_f)
    for k in gap:
        fs, ss = filtered[k].state, smoothed[k].state
        assert fs is not None and ss is not None
        assert np.trace(ss.pose_covariance) <= np.trace(fs.pose_covariance) + 1e-9
