"""Tests of fresh.geometry.fuse_channels: the FRESH decision over N channels. For N = 2 it
must be geometry.fuse exactly; for more, the groups and the choice are checked against a
brute-force oracle over subsets. All problems are seeded."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import fresh.geometry as g
from fresh.exceptions import FreshValueError

Z = 18
BRANCH = {"both": (0, 1), "rgb": (0,), "event": (1,)}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    x = (P @ R.T + t) @ K.T
    return x[:, :2] / x[:, 2:]


def scene(rng: np.random.Generator):
    """A FRESH-like frame: 800×720 image, ≈0.45 m object at 0.8–1.2 m, in mm; the true
    projections and the box around them."""
    f = rng.uniform(1300, 2400)
    K = np.array([[f, 0, 400.0], [0, f, 360.0], [0, 0, 1]])
    R = random_rotation(rng)
    t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(800, 1200)])
    P = rng.uniform(-225, 225, (Z, 3)) * [1, 1, 80 / 225]
    uv = project(K, R, t, P)
    box = np.concatenate([uv.min(0), uv.max(0)])
    return K, R, t, P, uv, box


def garbage(rng: np.random.Generator, K, R, t, P, uv, box) -> np.ndarray:
    """Keypoints that do not match the pose: uniform over thrice the box, or the
    projections of a pose shifted by a third of the distance."""
    if rng.random() < 0.5:
        c, half = (box[:2] + box[2:]) / 2, 1.5 * (box[2:] - box[:2])
        return rng.uniform(c - half, c + half, (Z, 2))
    shift = rng.normal(size=3)
    shift *= t[2] / 3 / np.linalg.norm(shift)
    return project(K, R, t + shift, P) + rng.normal(scale=2.0, size=(Z, 2))


def random_uncertainties(rng: np.random.Generator) -> tuple[float | None, float | None]:
    kind = rng.integers(5)
    if kind == 0:
        return None, None
    if kind == 1:  # a tie
        u = float(rng.uniform(1, 30))
        return u, u
    if kind == 2:
        return (float(rng.uniform(1, 30)), None) if rng.random() < 0.5 else (None, 3.0)
    return float(rng.uniform(1, 30)), float(rng.uniform(1, 30))


def assert_same_pnp(a: g.PnpResult, b: g.PnpResult) -> None:
    assert a.success == b.success and a.status == b.status
    assert a.status_detail == b.status_detail
    assert np.array_equal(a.inliers, b.inliers)
    assert np.array_equal(a.inliers_per_channel, b.inliers_per_channel)
    assert a.iterations == b.iterations
    for x, y in ((a.rotation, b.rotation), (a.translation, b.translation)):
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
    assert (a.rmse_px is None) == (b.rmse_px is None)
    if a.rmse_px is not None:
        assert a.rmse_px == pytest.approx(b.rmse_px, abs=1e-9)


def test_two_channels_are_fuse_exactly():
    """≥ 200 random frames: agreeing channels, one garbage channel, random uncertainties
    with ties and gaps, given or from samples, both presets: the same branch, pose,
    status and inlier flags as geometry.fuse; an error exactly where fuse raises one."""
    rng = np.random.default_rng(20260101)
    seen = {"both": 0, "rgb": 0, "event": 0, "error": 0, "tie": 0}
    for case in range(240):
        K, R, t, P, uv, box = scene(rng)
        kr = uv + rng.normal(scale=rng.uniform(0.5, 3), size=(Z, 2))
        ke = uv + rng.normal(scale=rng.uniform(0.5, 3), size=(Z, 2))
        bad = rng.integers(3)  # 0: none, 1: RGB garbage, 2: event garbage
        if bad == 1:
            kr = garbage(rng, K, R, t, P, uv, box)
        elif bad == 2:
            ke = garbage(rng, K, R, t, P, uv, box)
        ur, ue = random_uncertainties(rng)
        kw = dict(
            alpha=float(rng.choice([0.05, 0.2])),
            threshold_px=float(rng.choice([8.0, 20.0])),
            preset="paper" if case % 6 == 0 else "fast",
            seed=int(rng.integers(1000)),
        )
        if case % 5 == 0:  # the uncertainties from MC samples
            s_r = kr[None] + rng.normal(scale=rng.uniform(0.5, 8), size=(8, Z, 2))
            s_e = ke[None] + rng.normal(scale=rng.uniform(0.5, 8), size=(8, Z, 2))
            want_kw = dict(samples_rgb=s_r, samples_event=s_e)
            got_kw = dict(samples=[s_r, s_e])
        else:
            want_kw = dict(uncertainty_rgb=ur, uncertainty_event=ue)
            got_kw = dict(uncertainties=[ur, ue])
        try:
            want = g.fuse(P, kr, ke, box, K, **want_kw, **kw)
        except FreshValueError:
            with pytest.raises(FreshValueError, match="uncertainties"):
                g.fuse_channels(P, [kr, ke], box, K, **got_kw, **kw)
            seen["error"] += 1
            continue
        got = g.fuse_channels(P, [kr, ke], box, K, **got_kw, **kw)
        assert got.group == BRANCH[want.branch], (case, want.reason, got.reason)
        assert got.success == want.success
        assert got.cmkd_px[0, 1] == got.cmkd_px[1, 0] == want.cmkd_px
        assert got.threshold_px == want.threshold_px
        assert got.uncertainties == (want.uncertainty_rgb_px, want.uncertainty_event_px)
        assert_same_pnp(got.pnp, want.pnp)
        seen[want.branch] += 1
        seen["tie"] += want.branch != "both" and ur == ue and "samples" not in got_kw
    assert min(seen.values()) >= 10, seen


def test_three_agreeing_channels_are_fused_into_one_pose():
    rng = np.random.default_rng(3)
    for _ in range(10):
        K, R, t, P, uv, box = scene(rng)
        kps = [uv + rng.normal(scale=1.0, size=(Z, 2)) for _ in range(3)]
        f = g.fuse_channels(P, kps, box, K)
        assert f.group == (0, 1, 2) and f.groups == ((0, 1, 2),)
        assert f.success and f.pnp.inliers.shape == (3 * Z,)
        assert f.inliers_by_channel.sum(axis=1).tolist() == f.pnp.inliers_per_channel.tolist()
        assert (f.pnp.inliers_per_channel >= Z - 2).all()
        assert np.linalg.norm(f.pnp.translation - t) < 15.0
        assert float(g.rotation_errors_deg(R[None], f.pnp.rotation[None])[0]) < 1.0
        assert f.agree.all() and np.allclose(f.cmkd_px, f.cmkd_px.T)
        assert f.uncertainties == (None, None, None)  # not needed


@pytest.mark.parametrize("bad", [0, 1, 2])
def test_a_garbage_channel_is_left_out(bad: int):
    rng = np.random.default_rng(10 + bad)
    for _ in range(5):
        K, _R, t, P, uv, box = scene(rng)
        kps = [uv + rng.normal(scale=1.0, size=(Z, 2)) for _ in range(3)]
        kps[bad] = kps[bad] + np.array([400.0, -300.0])
        f = g.fuse_channels(P, kps, box, K, names=["a", "b", "c"])
        others = tuple(i for i in range(3) if i != bad)
        assert f.group == others and f.groups == (others, (bad,)), f.reason
        assert f.success and np.linalg.norm(f.pnp.translation - t) < 15.0
        assert f.pnp.inliers_per_channel[bad] == 0 and not f.inliers_by_channel[bad].any()
        assert "a–b" in f.reason and "threshold" in f.reason


def chain(rng: np.random.Generator):
    """Channels 0–1 and 1–2 agree, 0–2 do not: keypoints shifted by ∓0.7 threshold."""
    K, _R, _t, P, uv, box = scene(rng)
    thr = g.cmkd_threshold(box)
    shift = np.array([0.7 * thr, 0.0])
    kps = [uv - shift, uv, uv + shift]
    return K, P, kps, box


def test_a_chain_of_agreement_takes_the_pair_of_lower_uncertainty():
    K, P, kps, box = chain(np.random.default_rng(4))
    f = g.fuse_channels(P, kps, box, K, uncertainties=[1.0, 5.0, 2.0])
    assert f.groups == ((0, 1), (1, 2)) and f.group == (0, 1), f.reason
    assert "mean U" in f.reason and "the lowest" in f.reason
    f = g.fuse_channels(P, kps, box, K, uncertainties=[3.0, 5.0, 2.0])
    assert f.group == (1, 2)
    # equal means: the group of the later channels
    f = g.fuse_channels(P, kps, box, K, uncertainties=[2.0, 5.0, 2.0])
    assert f.group == (1, 2) and "tie" in f.reason
    # every channel of the tied groups needs its U, the shared one included
    for missing in range(3):
        us: list[float | None] = [1.0, 5.0, 2.0]
        us[missing] = None
        with pytest.raises(FreshValueError, match=f"uncertainties: channel {missing} has none"):
            g.fuse_channels(P, kps, box, K, uncertainties=us)


def test_disagreeing_channels_take_the_lowest_uncertainty():
    rng = np.random.default_rng(5)
    K, _R, t, P, uv, box = scene(rng)
    kps = [uv + np.array([400.0 * i, 0]) + rng.normal(scale=1.0, size=(Z, 2)) for i in (-1, 0, 1)]
    f = g.fuse_channels(P, kps, box, K, uncertainties=[4.0, 1.0, 3.0])
    assert f.groups == ((0,), (1,), (2,)) and f.group == (1,)
    assert f.success and np.linalg.norm(f.pnp.translation - t) < 20.0
    assert f.pnp.inliers_per_channel.tolist()[0] == f.pnp.inliers_per_channel.tolist()[2] == 0
    assert g.fuse_channels(P, kps, box, K, uncertainties=[1.0, 1.0, 3.0]).group == (1,)
    assert g.fuse_channels(P, kps, box, K, uncertainties=[1.0, 1.0, 1.0]).group == (2,)
    # U from samples where it is not given
    s = kps[2][None] + rng.normal(scale=0.01, size=(8, Z, 2))
    f = g.fuse_channels(P, kps, box, K, uncertainties=[1.0, 2.0, None], samples=[None, None, s])
    assert f.group == (2,) and f.uncertainties[2] == pytest.approx(g.channel_uncertainty(s))
    with pytest.raises(FreshValueError, match="channels b, c have none"):
        g.fuse_channels(P, kps, box, K, uncertainties=[1.0, None, None], names=["a", "b", "c"])


def test_uncertainties_are_needed_only_to_choose():
    rng = np.random.default_rng(6)
    K, _R, _t, P, uv, box = scene(rng)
    kps = [uv, uv + 0.5, uv + np.array([500.0, 0])]
    f = g.fuse_channels(P, kps, box, K, uncertainties=[None, None, None])
    assert f.group == (0, 1)
    with pytest.raises(FreshValueError, match="must be finite"):
        g.fuse_channels(P, kps, box, K, uncertainties=[np.nan, None, None])


def test_one_channel_and_the_channel_limit():
    rng = np.random.default_rng(7)
    K, _R, t, P, uv, box = scene(rng)
    f = g.fuse_channels(P, [uv + rng.normal(size=(Z, 2))], box, K)
    assert f.group == (0,) and f.success and f.cmkd_px.shape == (1, 1)
    assert np.linalg.norm(f.pnp.translation - t) < 20.0
    kps = [uv + rng.normal(size=(Z, 2)) for _ in range(16)]
    f = g.fuse_channels(P, kps, box, K)
    assert f.group == tuple(range(16)) and f.pnp.inliers_per_channel.shape == (16,)
    with pytest.raises(FreshValueError, match="17 channels given, at most 16"):
        g.fuse_channels(P, [*kps, uv], box, K)
    with pytest.raises(FreshValueError, match="no channel"):
        g.fuse_channels(P, [], box, K)


def test_arguments_are_checked():
    rng = np.random.default_rng(8)
    K, _R, _t, P, uv, box = scene(rng)
    cases = [
        (dict(landmarks_3d=P[:3], keypoints=[uv[:3]]), "landmarks_3d: 3 points"),
        (dict(landmarks_3d=P[:, :2]), "landmarks_3d: shape"),
        (dict(keypoints=[uv, uv[:-1]]), r"keypoints\[1\]: shape"),
        (dict(keypoints=uv), "keypoints: a sequence"),
        (dict(keypoints=[uv, np.full((Z, 2), np.nan)]), r"keypoints\[1\]: element"),
        (dict(box=box[:3]), "box: shape"),
        (dict(K=np.eye(2)), "K: shape"),
        (dict(uncertainties=[1.0]), "uncertainties: 1 entries, expected one per channel"),
        (dict(uncertainties=[1.0, "x"]), r"uncertainties\[1\]"),
        (dict(samples=[None, np.zeros((4, Z, 3))]), r"samples\[1\]: shape"),
        (dict(samples=[None]), "samples: 1 entries"),
        (dict(names=["a"]), "names"),
        (dict(aggregation="max"), "aggregation"),
        (dict(preset="slow"), "preset"),
        (dict(bogus=1), "unknown"),
    ]
    for kw, match in cases:
        args = dict(landmarks_3d=P, keypoints=[uv, uv + 1], box=box, K=K)
        args.update(kw)
        positional = [args.pop(a) for a in ("landmarks_3d", "keypoints", "box", "K")]
        with pytest.raises(FreshValueError, match=match):
            g.fuse_channels(*positional, **args)
    # an (N, Z, 2) array is N channels
    f = g.fuse_channels(P, np.stack([uv, uv + 1]), box, K)
    assert f.group == (0, 1)


def oracle_group(kps, box, alpha, us):
    """The rule by brute force over subsets, with NumPy's CMKD: ``(groups, group)``;
    ``group`` is ``None`` when an uncertainty it needs is missing."""
    n = len(kps)
    d = np.array([[np.median(np.hypot(*(a - b).T)) for b in kps] for a in kps])
    thr = alpha * np.hypot(box[2] - box[0], box[3] - box[1])
    agree = d <= thr

    def clique(s):
        return all(agree[i, j] for i, j in itertools.combinations(s, 2))

    cliques = [s for k in range(1, n + 1) for s in itertools.combinations(range(n), k) if clique(s)]
    maximal = [s for s in cliques if not any(set(s) < set(c) for c in cliques)]
    top = max(len(s) for s in maximal)
    best = [s for s in maximal if len(s) == top]
    if len(best) == 1:
        return maximal, best[0], d, thr
    if any(us[i] is None for s in best for i in s):
        return maximal, None, d, thr
    mean = {s: np.mean([us[i] for i in s]) for s in best}
    low = min(mean.values())
    tied = [s for s in best if mean[s] == low]
    # later channels win: the largest smallest id, then the next one, ...
    return maximal, max(tied), d, thr


def test_groups_and_choice_match_a_brute_force_oracle():
    """Random agreement graphs on 2–7 channels (each channel the truth shifted by a
    random offset, so that the CMKDs are the offsets' distances), random U with ties
    and gaps."""
    rng = np.random.default_rng(9)
    checked = ties = errors = 0
    for _ in range(150):
        n = int(rng.integers(2, 8))
        K, _R, _t, P, uv, box = scene(rng)
        thr = g.cmkd_threshold(box)
        offsets = rng.uniform(-1.2 * thr, 1.2 * thr, (n, 2))
        kps = [uv + o for o in offsets]
        pool = [1.0, 2.0, 3.0, None]
        us = [pool[i] for i in rng.integers(0, 4 if rng.random() < 0.3 else 3, n)]
        groups, want, d, othr = oracle_group(kps, box, 0.2, us)
        if np.abs(d - othr).min() < 1e-6:  # too near the threshold to call
            continue
        if want is None:
            with pytest.raises(FreshValueError, match="uncertainties"):
                g.fuse_channels(P, kps, box, K, uncertainties=us)
            errors += 1
            continue
        f = g.fuse_channels(P, kps, box, K, uncertainties=us)
        assert sorted(f.groups) == sorted(groups)
        assert f.group == want, (f.reason, us)
        np.testing.assert_allclose(f.cmkd_px, d, rtol=1e-12, atol=1e-9)
        ties += "tie" in f.reason
        checked += 1
    assert checked >= 80 and ties >= 5 and errors >= 5, (checked, ties, errors)
