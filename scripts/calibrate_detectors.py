#!/usr/bin/env python3
"""Calibrates detector scores on held-out frames so that a score estimates the
probability that the box has IoU > 0.5 with the target (what Alg. 1's 0.98 assumes):

    python scripts/calibrate_detectors.py --models DIR --seq SEQ... [--write]

For each detector in ``--models`` (default: the shipped ones) it runs every frame of
the sequences (harsh and low-motion frames included) and the same frames with the
target blanked out (its label box, grown by 60 % to cover parts outside the landmarks'
box, filled with the background level:
there is nothing to find, so any box is wrong), and fits Platt scaling
(``fresh.models.fit_score_calibration``) on the logits of the raw scores against
IoU > 0.5. ``--write`` stores it as the model's ``fresh.score_calibration`` (needs
``onnx``); the shares of clean frames above Alg. 1's threshold before and after are
printed either way. Use sequences that neither training nor evaluation uses.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "python"))

from fresh import models as fm  # noqa: E402
from fresh.dataset import Sequence  # noqa: E402
from fresh.geometry import iou as box_iou  # noqa: E402


def blank(img: np.ndarray, box: np.ndarray, value: int) -> np.ndarray:
    out = img.copy()
    c = (box[:2] + box[2:]) / 2
    half = (box[2:] - box[:2]) * 0.8
    x1, y1 = np.maximum(0, np.floor(c - half)).astype(int)
    x2, y2 = np.ceil(c + half).astype(int)
    out[y1:y2, x1:x2] = value
    return out


def measure(det: fm.Detector, seqs: list[Sequence]) -> dict[str, np.ndarray]:
    raw, ok, clean = [], [], []
    for seq in seqs:
        keep = set(seq.clean_frames())
        for i in range(len(seq)):
            img = seq.rgb(i) if det.info.channel == "rgb" else seq.event(i)
            gt = seq.labels.bbox[i].astype(np.float64)
            d = det.detect(img)
            raw.append(d.score)
            ok.append(d.box is not None and float(box_iou(d.box, gt)) > 0.5)
            clean.append(i in keep)
            e = det.detect(blank(img, gt, det.info.pad_value))
            raw.append(e.score)
            ok.append(False)
            clean.append(False)
    return {"raw": np.asarray(raw), "ok": np.asarray(ok), "clean": np.asarray(clean)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--seq", type=Path, nargs="+", required=True)
    ap.add_argument("--target", default=None, help="only this target's detectors")
    ap.add_argument("--threshold", type=float, default=0.98, help="Alg. 1's score threshold")
    ap.add_argument("--write", action="store_true", help="store the calibration in the models")
    args = ap.parse_args()
    infos = (
        [fm.read_info(p) for p in sorted(args.models.glob("*.onnx"))]
        if args.models
        else fm.list_default()
    )
    seqs = [Sequence(p, split="test") for p in args.seq]
    for info in infos:
        if info.kind != "detector" or info.path is None:
            continue
        if args.target is not None and info.target != args.target:
            continue
        det = fm.Detector(info.path, threads=1, raw_scores=True)
        m = measure(det, seqs)
        a, b = fm.fit_score_calibration(m["raw"], m["ok"])
        cal = fm.calibrate_scores(m["raw"], (a, b))
        pos = m["clean"] & m["ok"]
        report = {
            "file": info.path.name,
            "a": round(a, 4),
            "b": round(b, 4),
            "samples": len(m["raw"]),
            "correct": int(m["ok"].sum()),
            "clean_frames_above_threshold_raw": round(
                float((m["raw"][pos] > args.threshold).mean()), 4
            ),
            "clean_frames_above_threshold_calibrated": round(
                float((cal[pos] > args.threshold).mean()), 4
            ),
            "blanked_frames_above_threshold_calibrated": round(
                float((cal[~m["clean"] & ~m["ok"]] > args.threshold).mean()), 4
            ),
        }
        print(json.dumps(report))
        if args.write:
            fm.write_metadata(
                info.path,
                {
                    "score_calibration": {
                        "method": "platt",
                        "a": round(a, 6),
                        "b": round(b, 6),
                        "samples": len(m["raw"]),
                        "sequences": sorted({s.name for s in seqs}),
                    }
                },
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
