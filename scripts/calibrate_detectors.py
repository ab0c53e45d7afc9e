#!/usr/bin/env python3
"""Calibrates detector scores on held-out frames so that a score estimates the
probability that the box has IoU > 0.5 with the target (what Alg. 1's 0.98 assumes):

    python scripts/calibrate_detectors.py --seq CALIB... [--eval HELDOUT...] [--write]

For each detector in ``--models`` (default: the shipped ones) it runs every frame of
the ``--seq`` sequences (harsh and low-motion frames included) and the same frames with
the target blanked out (its label box, grown by 60 % to cover parts outside the
landmarks' box, filled with the background level: there is nothing to find, so any box
is wrong), and fits, against IoU > 0.5:

- ``platt``: Platt scaling on the logit of the raw score
  (``fresh.models.fit_score_calibration``);
- ``logistic`` (event detectors): a logistic model on the score's logit and the box's
  event contrast (``fresh.models.fit_logistic_calibration``, ``event_contrast``).

``--method auto`` (default) stores ``logistic`` for an event detector and ``platt`` for
an RGB one. ``--write`` stores it as the model's ``fresh.score_calibration`` (needs
``onnx``) and updates the model's entry of its folder's ``index.json``, which mirrors
the metadata. One JSON line per detector and sample set reports, raw and with each fit:
the share of clean frames above Alg. 1's score threshold, the wrong boxes above it,
and (``--eval``: held-out sequences, measured, not fitted on) the share of clean frames
on which ``BoxGate(threshold, iou)``, run over each whole sequence, accepts the
detector's box. Use sequences that neither training nor evaluation uses for ``--seq``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
try:  # the installed package (a wheel, pip install .) has the compiled extension
    import fresh  # noqa: F401
except ImportError:  # not installed: the source tree's python/, extension built in place
    sys.path.insert(0, str(REPO / "python"))

from fresh import models as fm  # noqa: E402
from fresh.dataset import Sequence  # noqa: E402
from fresh.geometry import BoxGate  # noqa: E402
from fresh.geometry import iou as box_iou  # noqa: E402


def blank(img: np.ndarray, box: np.ndarray, value: int) -> np.ndarray:
    """``img`` with the label ``box``, grown by 60 %, filled with ``value``."""
    out = img.copy()
    c = (box[:2] + box[2:]) / 2
    half = (box[2:] - box[:2]) * 0.8
    x1, y1 = np.maximum(0, np.floor(c - half)).astype(int)
    x2, y2 = np.ceil(c + half).astype(int)
    out[y1:y2, x1:x2] = value
    return out


def measure(det: fm.Detector, seqs: list[Sequence]) -> dict[str, np.ndarray]:
    """Per sample (each frame, then the frame blanked): raw score, box, IoU > 0.5,
    clean (a frame outside every period, not blanked), the box's event contrast (NaN
    for an RGB detector), the sequence's index and the frame's."""
    raw, ok, clean, contrast, boxes, seq_i, frame_i, blanked = [], [], [], [], [], [], [], []
    for k, seq in enumerate(seqs):
        keep = set(seq.clean_frames().tolist())
        for i in range(len(seq)):
            img = seq.rgb(i) if det.info.channel == "rgb" else seq.event(i)
            gt = seq.labels.bbox[i].astype(np.float64)
            for is_blank in (False, True):
                im = blank(img, gt, det.info.pad_value) if is_blank else img
                d = det.detect(im)
                box = d.box if d.box is not None else np.zeros(4)
                raw.append(d.score)
                ok.append(d.box is not None and float(box_iou(box, gt)) > 0.5)
                clean.append(i in keep and not is_blank)
                contrast.append(
                    float(fm.event_contrast(im, box[None])[0])
                    if det.info.channel == "event"
                    else float("nan")
                )
                boxes.append(box)
                seq_i.append(k)
                frame_i.append(i)
                blanked.append(is_blank)
    return {
        "raw": np.asarray(raw),
        "ok": np.asarray(ok),
        "clean": np.asarray(clean),
        "contrast": np.asarray(contrast),
        "boxes": np.asarray(boxes).reshape(-1, 4),
        "seq": np.asarray(seq_i),
        "frame": np.asarray(frame_i),
        "blanked": np.asarray(blanked),
    }


def gate_acceptance(m: dict[str, np.ndarray], scores: np.ndarray, thr: float, iou: float) -> dict:
    """Runs ``BoxGate(thr, iou)`` over each sequence's (unblanked) frames in order and
    returns the share of clean frames on which it accepted the detector's box (the
    first frame, which only initialises the gate, counts as not accepted) and the
    number of accepted boxes with IoU ≤ 0.5."""
    accepted_clean, clean_n, accepted_wrong = 0, 0, 0
    for k in np.unique(m["seq"]):
        sel = np.flatnonzero((m["seq"] == k) & ~m["blanked"])
        sel = sel[np.argsort(m["frame"][sel], kind="stable")]
        _, _, src = BoxGate(thr, iou).run(m["boxes"][sel], scores[sel])
        acc = np.array([s == "accepted" for s in src])
        accepted_clean += int(acc[m["clean"][sel]].sum())
        clean_n += int(m["clean"][sel].sum())
        accepted_wrong += int((acc & ~m["ok"][sel]).sum())
    return {
        "gate_accepts_clean": round(accepted_clean / max(clean_n, 1), 4),
        "gate_accepted_wrong": accepted_wrong,
    }


def summary(m: dict[str, np.ndarray], scores: np.ndarray, thr: float, iou: float) -> dict:
    """Shares above ``thr`` of one set of scores (raw or calibrated)."""
    above = scores > thr
    pos = m["clean"] & m["ok"]
    out: dict[str, Any] = {
        "clean_frames_above": round(float(above[pos].mean()), 4),
        "wrong_above": int((above & ~m["ok"]).sum()),
        "wrong_blanked_above": int((above & ~m["ok"] & m["blanked"]).sum()),
        "correct_share_above": round(float(m["ok"][above].mean()), 4) if above.any() else None,
    }
    out.update(gate_acceptance(m, scores, thr, iou))
    return out


def update_index(model: Path) -> None:
    """Updates ``model``'s entry of its folder's ``index.json`` (when there is one),
    which mirrors the models' metadata: the entry's keys keep their order, new keys are
    appended, the other entries are left as they are."""
    index = model.parent / "index.json"
    if not index.is_file():
        return
    obj = json.loads(index.read_text())
    new = fm.read_info(model).to_json()
    for entry in obj["models"]:
        if entry["file"] == model.name:
            old = entry["metadata"]
            entry["metadata"] = {k: new[k] for k in old if k in new} | new
    index.write_text(json.dumps(obj, indent=2) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--seq", type=Path, nargs="+", required=True, help="calibration sequences")
    ap.add_argument("--eval", type=Path, nargs="*", default=[], help="held-out sequences")
    ap.add_argument("--target", default=None, help="only this target's detectors")
    ap.add_argument("--channel", choices=("event", "rgb"), default=None)
    ap.add_argument("--method", choices=("auto", "platt", "logistic"), default="auto")
    ap.add_argument("--threshold", type=float, default=0.98, help="Alg. 1's score threshold")
    ap.add_argument("--iou", type=float, default=0.6, help="Alg. 1's IoU threshold")
    ap.add_argument("--write", action="store_true", help="store the calibration in the models")
    args = ap.parse_args()
    infos = (
        [fm.read_info(p) for p in sorted(args.models.glob("*.onnx"))]
        if args.models
        else fm.list_default()
    )
    seqs = [Sequence(p, split="test") for p in args.seq]
    held = [Sequence(p, split="test") for p in args.eval]
    for info in infos:
        if info.kind != "detector" or info.path is None:
            continue
        if args.target is not None and info.target != args.target:
            continue
        if args.channel is not None and info.channel != args.channel:
            continue
        method = args.method
        if method == "auto":
            method = "logistic" if info.channel == "event" else "platt"
        if method == "logistic" and info.channel != "event":
            print(f"{info.path.name}: logistic needs an event detector", file=sys.stderr)
            return 2
        det = fm.Detector(info.path, threads=1, raw_scores=True)
        m = measure(det, seqs)
        a, b = fm.fit_score_calibration(m["raw"], m["ok"])
        fits: dict[str, fm.ScoreCalibration] = {
            "platt": fm.ScoreCalibration("platt", ("logit_score",), (a,), b)
        }
        if info.channel == "event":
            fits["logistic"] = fm.fit_logistic_calibration(
                m["raw"], m["ok"], event_contrast=m["contrast"]
            )
        for name, sample in [("calibration", m)] + (
            [("held-out", measure(det, held))] if held else []
        ):
            report: dict[str, Any] = {
                "file": info.path.name,
                "samples": name,
                "sequences": sorted(
                    {
                        f"{s.path.parent.name}/{s.name}"
                        for s in (seqs if name == "calibration" else held)
                    }
                ),
                "n": len(sample["raw"]),
                "correct": int(sample["ok"].sum()),
                "clean_frames": int(sample["clean"].sum()),
                "raw": summary(sample, sample["raw"], args.threshold, args.iou),
            }
            for fname, cal in fits.items():
                cs = fm.calibrate_scores(sample["raw"], cal, event_contrast=sample["contrast"])
                report[fname] = {
                    **cal.to_metadata(),
                    **summary(sample, cs, args.threshold, args.iou),
                }
            print(json.dumps(report))
        if args.write:
            cal = fits[method]
            stored = {
                k: (
                    round(v, 6)
                    if isinstance(v, float)
                    else [round(x, 6) for x in v]
                    if k == "weights"
                    else v
                )
                for k, v in cal.to_metadata().items()
            }
            stored.update(
                {
                    "target": "IoU > 0.5 with the label box",
                    "samples": len(m["raw"]),
                    "sequences": sorted({f"{s.path.parent.name}/{s.name}" for s in seqs}),
                    "fit": "every frame (harsh and low-motion included) and each frame with "
                    "the target blanked out (a wrong box); scripts/calibrate_detectors.py",
                }
            )
            fm.write_metadata(info.path, {"score_calibration": stored})
            update_index(info.path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
