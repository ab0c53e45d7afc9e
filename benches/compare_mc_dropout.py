"""The two MC-dropout twins of the shipped landmark nets, side by side: cost and the
quality of their uncertainty.

``trained``: the masks where the nets were trained with dropout (the stem), inside the
graph, Q whole passes (the paper's sampling). ``head``: dropout on the heatmap head's
input as a graph input (``fresh.mc_head``), one pass of the net and Q heads. On held-out
test sequences of the shipped target (``fresh synth`` trajectories 1–4, close and far,
``--frames`` each, seed ``--seed``; made once under ``--data``), for every frame with an
event-detector box and each channel:

- the deterministic twin's landmark error (median over landmarks, px);
- each twin's U (``fresh.geometry.channel_uncertainty``, k = 3, mean; Q = 32, masks
  seeded per frame and channel) and the time of its MC call.

Prints, per channel and twin: Spearman's rank correlation of U with the error, the
median U on clean and on harsh-lighting frames, U / (the error's σ) on clean frames;
and for the pair of channels: how often the channel with the lower U is the one with
the lower error (RANSAC-fusion's choice when the channels disagree), the mean error of
that choice, and the share of frames where both twins choose the same channel.
``--json FILE`` writes the per-frame values. Run: ``python benches/compare_mc_dropout.py
[--frames 24] [--seed 4000]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from compare_events import cpu_model

Q = 32


def heldout_sequences(data: Path, target: str, frames: int, seed: int) -> list[Path]:
    """The held-out test sequences of ``target`` (trajectories 1–4, close and far,
    ``frames`` each, ``seed``), made under ``data`` once (kept when made from the same
    plan)."""
    from fresh import synth

    seqs = []
    for t in (1, 2, 3, 4):
        for d in ("close", "far"):
            spec = synth.plan_test(target, t, d, frames=frames, seed=seed)
            seqs.append(synth.ensure_made(data, spec))
    return seqs


def spearman(a: Any, b: Any) -> float:
    ra = np.argsort(np.argsort(np.asarray(a)))
    rb = np.argsort(np.argsort(np.asarray(b)))
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--seed", type=int, default=4000)
    ap.add_argument("--data", type=Path, default=Path("/tmp/fresh-bench-mc"))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from fresh import geometry
    from fresh import models as fm
    from fresh.dataset import Sequence

    target = "proc-satty"
    seqs = heldout_sequences(args.data, target, args.frames, args.seed)
    det = fm.load_default(target, "event", "detector", threads=1)
    assert isinstance(det, fm.Detector)
    nets, twins = {}, {}
    for c in ("rgb", "event"):
        nets[c] = fm.load_default(target, c, "landmarks", threads=1)  # type: ignore[arg-type]
        for kind in ("trained", "head"):
            twins[c, kind] = fm.load_default(
                target, c, "landmarks", True, threads=1, mc_dropout=kind
            )  # type: ignore[arg-type]
            print(f"{c} {kind}: {twins[c, kind].path.name}")
    rows: list[dict[str, Any]] = []
    for s in seqs:
        seq = Sequence(s)
        psi = seq.periods.psi_mask(len(seq))
        harsh = seq.periods.mask("harsh_lighting", len(seq))
        for i in range(len(seq)):
            rgb, ev = seq.rgb(i), seq.event(i)
            box = det.detect(ev).box
            if box is None:
                continue
            row: dict[str, Any] = {"seq": s.name, "frame": i, "psi": bool(psi[i])}
            row["harsh"] = bool(harsh[i])
            for ci, (c, img) in enumerate((("rgb", rgb), ("event", ev))):
                kp = nets[c].predict(img, box).keypoints  # type: ignore[union-attr]
                err = np.linalg.norm(kp - seq.labels.keypoints[i], axis=1)
                row[f"err_{c}"] = float(np.median(err))
                for kind in ("trained", "head"):
                    t0 = time.perf_counter()
                    smp = twins[c, kind].predict_mc(img, box, Q, seed=2 * i + ci).samples  # type: ignore[union-attr]
                    row[f"t_{kind}_{c}"] = time.perf_counter() - t0
                    u = geometry.channel_uncertainty(smp, k_sigma=3.0, aggregation="mean")
                    row[f"u_{kind}_{c}"] = float(u)
            rows.append(row)

    print(f"CPU: {cpu_model()}; {len(rows)} frames of {len(seqs)} sequences, Q = {Q}")
    print(
        f"{'channel':8s} {'twin':8s} {'ms/MC call':>10s} {'ρ(U, err)':>10s} "
        f"{'U clean':>8s} {'U harsh':>8s} {'U/σ clean':>10s}"
    )
    summary: dict[str, Any] = {}
    for c in ("rgb", "event"):
        e = np.array([r[f"err_{c}"] for r in rows])
        clean = np.array([not r["psi"] for r in rows])
        hard = np.array([r["harsh"] for r in rows])
        for kind in ("trained", "head"):
            u = np.array([r[f"u_{kind}_{c}"] for r in rows])
            t = 1e3 * float(np.median([r[f"t_{kind}_{c}"] for r in rows]))
            # the error's σ per coordinate: the median of a 2-D Gaussian norm is 1.177 σ
            ratio = float(np.median((u[clean] / 3.0) / (e[clean] / 1.177)))
            s = {
                "ms_per_mc_call": t,
                "spearman_u_err": spearman(u, e),
                "u_clean_median": float(np.median(u[clean])),
                "u_harsh_median": float(np.median(u[hard])) if hard.any() else None,
                "u_sigma_over_error_sigma_clean": ratio,
            }
            summary[f"{c}/{kind}"] = s
            uh = "–" if s["u_harsh_median"] is None else f"{s['u_harsh_median']:8.1f}"
            print(
                f"{c:8s} {kind:8s} {t:10.1f} {s['spearman_u_err']:10.3f} "
                f"{s['u_clean_median']:8.1f} {uh:>8s} {ratio:10.2f}"
            )
    for kind in ("trained", "head"):
        pick_rgb = np.array([r[f"u_{kind}_rgb"] < r[f"u_{kind}_event"] for r in rows])
        better_rgb = np.array([r["err_rgb"] < r["err_event"] for r in rows])
        err = np.where(pick_rgb, [r["err_rgb"] for r in rows], [r["err_event"] for r in rows])
        summary[f"choice/{kind}"] = {
            "picks_the_better_channel": float(np.mean(pick_rgb == better_rgb)),
            "mean_error_of_the_pick_px": float(np.mean(err)),
        }
        print(
            f"{kind}: the lower-U channel is the better one on "
            f"{100 * np.mean(pick_rgb == better_rgb):.1f} % of frames; mean error of the "
            f"pick {np.mean(err):.1f} px"
        )
    best = np.mean([min(r["err_rgb"], r["err_event"]) for r in rows])
    same = np.mean(
        [
            (r["u_trained_rgb"] < r["u_trained_event"]) == (r["u_head_rgb"] < r["u_head_event"])
            for r in rows
        ]
    )
    print(
        f"the better channel every time: mean error {best:.1f} px; the two twins choose "
        f"the same channel on {100 * same:.1f} % of frames"
    )
    if args.json:
        args.json.write_text(
            json.dumps({"cpu": cpu_model(), "summary": summary, "rows": rows}, indent=2) + "\n"
        )


if __name__ == "__main__":
    main()
