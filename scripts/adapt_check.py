#!/usr/bin/env python3
"""Measures the two test-time adaptations (``fresh adapt``) on a domain-shifted test set.

    python scripts/adapt_check.py --out DIR [--shift mild|strong] [--target proc-satty]
        [--frames 60] [--json F]

Steps, each kept when done before (the folders are stamped), so a rerun continues:

1. a *shifted* copy of the target: the same mesh and landmarks with materials outside
   the range of the shipped models' training sets, seen by an event sensor with other
   thresholds and noise (:data:`SHIFTS`), registered as ``<target>-<shift>``;
2. ``fresh synth``-made test sequences of it under the test sequences' sun light:
   ``DIR/adapt/`` (seed 5000, trajectories 1, 2, 4, close and far) for the
   adaptations, and ``DIR/heldout/`` (seed 5001, the same plans) to measure on, so no
   measured frame was seen by an adaptation; and ``DIR/source/``, a labelled training
   set of the unshifted target (the routine, close, 720 frames) for RGB-UDA;
3. ``fresh adapt rgb-uda`` and ``fresh adapt event-zeta`` with the paper's settings,
   from the shipped models, into ``DIR/adapted/``;
4. ``fresh run`` of the paper's four methods and the two adapted ones on the held-out
   sequences, ``fresh eval`` (Table 2 with six columns), and per method, on the
   frames outside harsh-lighting and low-motion periods: the median landmark error of
   the keypoints it used (detector boxes) and its PnP success (10 mm and 10°), close and
   far apart.

Prints a markdown table and writes ``--json``. Needs the training extra (torch).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

METHODS = ["rgb-uda", "event-zeta", "rgb-only", "event-only", "ransac-fusion-prime",
           "ransac-fusion"]  # fmt: skip
CHANNEL = {"rgb-uda": "rgb", "event-zeta": "event"}
KEYPOINTS = {"rgb-uda": "keypoints_rgb", "rgb-only": "keypoints_rgb",
             "event-zeta": "keypoints_event", "event-only": "keypoints_event"}  # fmt: skip


SHIFTS: dict[str, dict[str, Any]] = {
    "strong": {
        # (r, g, b, specular weight, shininess) of the chrome parts, panels and body
        "materials": ((0.55, 0.40, 0.12, 0.9, 120.0), (0.62, 0.62, 0.60, 0.05, 8.0),
                      (0.20, 0.13, 0.03, 1.2, 40.0)),
        "sensor": {"threshold_pos_log": 0.4, "threshold_neg_log": 0.4,
                   "threshold_sigma_log": 0.1, "background_rate_hz": 5.0,
                   "hot_pixel_fraction": 1e-3},
    },
    "mild": {
        "materials": ((0.12, 0.12, 0.13, 1.0, 800.0), (0.10, 0.10, 0.12, 0.9, 400.0),
                      (0.30, 0.25, 0.18, 0.3, 20.0)),
        "sensor": {"threshold_pos_log": 0.3, "threshold_neg_log": 0.3,
                   "threshold_sigma_log": 0.06, "background_rate_hz": 2.0,
                   "hot_pixel_fraction": 5e-4},
    },
}  # fmt: skip
"""The shifted domains, outside what the shipped models were trained on (the target's
own palette, fresh's default event sensor: contrast thresholds 0.2 ± 0.03 log units,
0.1 Hz background events, 1e-4 hot pixels). ``strong``: the chrome parts gold, the blue
panels a bright matte grey, the grey body a dark glossy gold, and a sensor with twice
the thresholds, 50× the background rate and 10× the hot pixels; ``mild``: the chrome
kept, the panels dark grey, the body a darker, browner paint, and thresholds 1.5×,
20× the background rate, 5× the hot pixels."""


def shifted_target(name: str, shift: str):  # type: ignore[no-untyped-def]
    """The target with its palette moved outside the range of the models' training
    sets (which saw the target's own palette only), registered as ``<name>-<shift>``."""
    from fresh import synth

    base = synth.get_target(name)
    chrome, panels, body = SHIFTS[shift]["materials"]
    out = []
    for m in np.asarray(base.materials, dtype=np.float64):
        if m[3] >= 0.95:
            out.append(chrome)
        elif m[2] > 1.5 * m[0]:  # the blue solar panels
            out.append(panels)
        else:
            out.append(body)
    tgt = synth._with_materials(base, out, name=f"{name}-{shift}")
    synth.register_target(tgt)
    return tgt


def make_sets(root: Path, target: str, frames: int, shift: str) -> dict[str, list[Path]]:
    from fresh import synth

    tgt = shifted_target(target, shift)
    sets: dict[str, list[Path]] = {"adapt": [], "heldout": [], "source": []}
    for kind, seed in (("adapt", 5000), ("heldout", 5001)):
        for traj in (1, 2, 4):
            for dist in ("close", "far"):
                spec = synth.plan_test(tgt, traj, dist, frames=frames, seed=seed)
                sets[kind].append(
                    synth.ensure_made(root / kind, spec, sim_options=SHIFTS[shift]["sensor"])
                )
    spec = synth.plan_train(target, "close", frames=720, seed=11)
    sets["source"].append(synth.ensure_made(root / "source", spec))
    return sets


def fresh(*args: str) -> float:
    """Runs ``fresh ARGS`` in a child process; returns its peak resident memory, GB."""
    cmd = [sys.executable, "-m", "fresh.cli", *args]
    print("$ fresh " + " ".join(args), flush=True)
    child = subprocess.Popen(cmd)
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise subprocess.CalledProcessError(child.returncode, cmd)
    return usage.ru_maxrss / 1e6  # kB on Linux


def measure(run_root: Path, seqs: list[Path]) -> dict[str, dict[str, dict[str, float]]]:
    """Per method and distance class: median landmark error (px) and PnP success on
    the clean frames (outside the sequences' periods)."""
    from fresh.dataset import Sequence

    acc: dict[str, dict[str, dict[str, list[float]]]] = {}
    for path in seqs:
        seq = Sequence(path)
        lab = seq.labels
        clean = set(int(i) for i in seq.clean_frames())
        dist = "close" if path.name.endswith("close") else "far"
        lines = (run_root / path.name / "predictions.jsonl").read_text().splitlines()
        for rec in map(json.loads, lines):
            m, i = rec["method"], int(rec["frame"])
            if m not in METHODS or i not in clean:
                continue
            a = acc.setdefault(m, {}).setdefault(dist, {"err": [], "ok": []})
            key = KEYPOINTS.get(m)
            if key and rec.get(key):
                kp = np.asarray(rec[key], dtype=np.float64).reshape(-1, 2)
                e = np.linalg.norm(kp - lab.keypoints[i], axis=1)
                a["err"].append(float(np.median(e)))
            ok = False
            if rec["success"]:
                R = np.asarray(rec["rotation"], dtype=np.float64).reshape(3, 3)
                t = np.asarray(rec["translation"], dtype=np.float64).reshape(3)
                dt = float(np.linalg.norm(t - lab.translation[i]))
                c = (np.trace(R.T @ lab.rotation[i]) - 1.0) / 2.0
                dr = float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
                ok = dt <= 10.0 and dr <= 10.0
            a["ok"].append(float(ok))
    out: dict[str, dict[str, dict[str, float]]] = {}
    for m, per in acc.items():
        for d, a in per.items():
            out.setdefault(m, {})[d] = {
                "median_px": float(np.median(a["err"])) if a["err"] else float("nan"),
                "pnp_success": float(np.mean(a["ok"])) if a["ok"] else float("nan"),
                "frames": len(a["ok"]),
            }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--target", default="proc-satty")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--shift", choices=sorted(SHIFTS), default="mild")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    root = args.out
    t0 = time.time()
    sets = make_sets(root, args.target, args.frames, args.shift)
    t_data = time.time() - t0
    adapted = root / "adapted"
    times: dict[str, float] = {"data_s": t_data}
    for method, extra in (
        ("rgb-uda", ["--source", *map(str, sets["source"])]),
        ("event-zeta", []),
    ):
        if (adapted / f"{args.target}-{CHANNEL[method]}-landmarks-{method}.onnx").is_file():
            continue  # made before (a rerun continues with the next step)
        t1 = time.time()
        times[f"{method}_peak_gb"] = fresh(
            "adapt", method, "--target", args.target, "--data", *map(str, sets["adapt"]),
            "--out", str(adapted), "--resume", "--quiet", *extra,
        )  # fmt: skip
        times[f"{method}_s"] = time.time() - t1
    runs = root / "runs"
    t1 = time.time()
    fresh("run", *map(str, sets["heldout"]), "--out", str(runs), "--target", args.target,
          "--models-adapted", str(adapted), "--method", ",".join(METHODS), "--quiet",
          "--workers", "1")  # fmt: skip
    times["run_s"] = time.time() - t1
    fresh("eval", *[str(runs / p.name) for p in sets["heldout"]], "--out", str(root / "report"))
    res = measure(runs, sets["heldout"])
    res_all = {"measures": res, "times": times}
    print("| method | close: median px | close: PnP | far: median px | far: PnP |")
    print("|---|---|---|---|---|")
    for m in METHODS:
        c, f = res.get(m, {}).get("close", {}), res.get(m, {}).get("far", {})
        print(
            f"| {m} | {c.get('median_px', float('nan')):.2f} | {c.get('pnp_success', float('nan')):.3f} "
            f"| {f.get('median_px', float('nan')):.2f} | {f.get('pnp_success', float('nan')):.3f} |"
        )
    print(json.dumps(times))
    if args.json:
        args.json.write_text(json.dumps(res_all, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
