"""Compare fresh's RANSAC PnP with OpenCV ``solvePnPRansac`` and PoseLib.

Problems follow /work/shared/reference/PEERS.md: K for 800×720 (f 1300–2400 px,
principal point at the centre), 18 landmarks on a ≈0.45 m object at 0.8–1.2 m
(millimetres), 1–3 px noise, duplicated into RGB and event channels (36
correspondences), outliers replaced by random points of the object's image box, and a
"clustered" case where one channel is shifted together by 40–80 px (consistently: the
projection under a pose moved sideways).

Prints median and p95 time per problem, success rate at 10 mm / 10°, and the ratios
against the peers. Run: ``python benches/compare_pnp.py [--problems 30] [--repeat 5]``
(each problem is timed ``--repeat`` times and its median counts, for every method alike;
the fixed 10,000-sample runs once per problem).
"""

from __future__ import annotations

import os

# NumPy's OpenBLAS threads spin after a call and took 4-10 % of a core from the code
# under test on these 2-core machines; nothing timed here uses BLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import cv2
import numpy as np

import fresh.geometry as g

try:
    import poselib
except ImportError:  # pragma: no cover - optional peer
    poselib = None


def make(seed: int, outliers: float, clustered: bool = False):
    rng = np.random.default_rng(seed)
    f = rng.uniform(1300, 2400)
    K = np.array([[f, 0, 400.0], [0, f, 360.0], [0, 0, 1]])
    R, _ = cv2.Rodrigues(rng.normal(size=3) * 1.5)
    t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(800, 1200)])
    P = rng.uniform(-225, 225, (18, 3))
    P[:, 2] *= 80 / 225

    def proj(tt):
        x = (K @ (P @ R.T + tt).T).T
        return x[:, :2] / x[:, 2:]

    uv = proj(t)
    noise = rng.uniform(1, 3)
    rgb = uv + rng.normal(scale=noise, size=uv.shape)
    ev = uv + rng.normal(scale=noise, size=uv.shape)
    if clustered:
        ang = rng.uniform(0, 2 * np.pi)
        shift = rng.uniform(40, 80) * np.array([np.cos(ang), np.sin(ang)])
        bad = proj(t + np.r_[shift, 0] * t[2] / f) + rng.normal(scale=noise, size=uv.shape)
        if rng.integers(2):
            rgb = bad
        else:
            ev = bad
    p2 = np.vstack([rgb, ev])
    p3 = np.vstack([P, P])
    if outliers > 0:
        k = round(outliers * len(p2))
        idx = rng.choice(len(p2), k, replace=False)
        lo, hi = uv.min(0), uv.max(0)
        p2[idx] = rng.uniform(lo, hi, (k, 2))
    return K, R, t, np.ascontiguousarray(p2), np.ascontiguousarray(p3)


def ok(R, t, Rh, th) -> bool:
    if Rh is None or th is None or not np.all(np.isfinite(th)):
        return False
    dtheta = g.rotation_errors_deg(R[None], np.asarray(Rh)[None])[0]
    return bool(np.linalg.norm(t - np.ravel(th)) < 10 and dtheta < 10)


def run_fresh(preset, **kw):
    def f(K, p2, p3, seed):
        r = g.ransac_pnp(p2, p3, K, channels=[0] * 18 + [1] * 18, preset=preset, seed=seed, **kw)
        return (r.rotation, r.translation) if r.success else (None, None)

    return f


def run_opencv(K, p2, p3, seed):
    cv2.setRNGSeed(seed)
    good, rvec, tvec, inl = cv2.solvePnPRansac(
        p3,
        p2,
        K,
        None,
        iterationsCount=10000,
        reprojectionError=20.0,
        confidence=0.99,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not good or inl is None or len(inl) < 4:
        return None, None
    return cv2.Rodrigues(rvec)[0], tvec


def run_poselib(K, p2, p3, seed):
    cam = {
        "model": "PINHOLE",
        "width": 800,
        "height": 720,
        "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
    }
    pose, info = poselib.estimate_absolute_pose(
        p2, p3, cam, {"max_reproj_error": 20.0, "seed": seed}, {}
    )
    if info["num_inliers"] < 4:
        return None, None
    return pose.R, pose.t


def bench(name, fn, problems, repeat=1):
    """Per problem: the median of ``repeat`` timed calls (the same seed, so the same
    work each time); then the median and p95 over problems. Success is judged on the
    last call."""
    times, succ = [], 0
    for seed, (K, R, t, p2, p3) in enumerate(problems):
        calls = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            Rh, th = fn(K, p2, p3, seed)
            calls.append(time.perf_counter() - t0)
        times.append(float(np.median(calls)))
        succ += ok(R, t, Rh, th)
    ms = np.array(times) * 1e3
    return {
        "name": name,
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "success": succ / len(problems),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=30)
    ap.add_argument(
        "--slow-problems", type=int, default=8, help="problems for the 10,000-sample runs"
    )
    ap.add_argument(
        "--repeat", type=int, default=5, help="timed calls per problem (their median counts)"
    )
    args = ap.parse_args()
    methods = [
        ("fresh fast (P3P, adaptive, LO)", run_fresh("fast"), False),
        ("fresh fixed 10k (P3P)", run_fresh("fast", adaptive=False), True),
        ("fresh fixed-10k (EPnP-5, fixed 10k)", run_fresh("fixed-10k"), True),
        ("fresh paper (OpenCV's EPnP RANSAC)", run_fresh("paper"), False),
        ("OpenCV EPnP 10k/20px/0.99", run_opencv, False),
    ]
    if poselib is not None:
        methods.append(("PoseLib 2 estimate_absolute_pose", run_poselib, False))
    rows = []
    for cond, (frac, clustered) in {
        "0%": (0.0, False),
        "30%": (0.3, False),
        "50%": (0.5, False),
        "70%": (0.7, False),
        "clustered": (0.0, True),
    }.items():
        problems = [make(1000 * i + 7, frac, clustered) for i in range(args.problems)]
        for name, fn, slow in methods:
            subset = problems[: args.slow_problems] if slow else problems
            r = bench(name, fn, subset, 1 if slow else args.repeat)
            r["cond"] = cond
            rows.append(r)
            print(
                f"{cond:>9}  {name:<34} median {r['median_ms']:8.3f} ms  p95 {r['p95_ms']:8.3f} ms  "
                f"success@10mm/10° {r['success']:.2f}  (n={len(subset)})",
                flush=True,
            )
    print("\nratios (peer median / fresh median; success difference)")
    by = {(r["cond"], r["name"]): r for r in rows}
    for cond in ("0%", "30%", "50%", "70%", "clustered"):
        fast = by[(cond, methods[0][0])]
        fixed = by[(cond, methods[1][0])]
        paper = by[(cond, methods[2][0])]
        cv = by[(cond, "OpenCV EPnP 10k/20px/0.99")]
        line = (
            f"{cond:>9}  OpenCV/fast {cv['median_ms'] / fast['median_ms']:7.1f}x  "
            f"OpenCV/fixed-10k-P3P {cv['median_ms'] / fixed['median_ms']:6.2f}x  "
            f"OpenCV/fixed-10k-EPnP {cv['median_ms'] / paper['median_ms']:6.2f}x  "
            f"OpenCV/paper {cv['median_ms'] / by[(cond, methods[3][0])]['median_ms']:6.2f}x"
        )
        if poselib is not None:
            pl = by[(cond, "PoseLib 2 estimate_absolute_pose")]
            line += (
                f"  PoseLib/fast {pl['median_ms'] / fast['median_ms']:6.1f}x  "
                f"success fast-PoseLib {fast['success'] - pl['success']:+.2f}"
            )
        print(line)


if __name__ == "__main__":
    main()
