"""int8 landmark nets against the shipped float32 ones: speed and accuracy.

ONNX Runtime's static quantisation (``onnxruntime.quantization.quantize_static``, MinMax
calibration on ``--calibration`` crops of a ``fresh synth`` training set of the shipped
target, seed 11, made once under ``--data``) of each shipped deterministic landmark net,
in two forms: ``qdq`` (QuantizeLinear / DequantizeLinear pairs, per-channel int8
weights, uint8 activations) and ``qop-rr`` (QLinearConv operators, per-channel weights
with the reduced 7-bit range that CPUs without VNNI need to avoid saturating their
16-bit accumulations). On held-out test sequences (``fresh synth`` trajectories 1–4,
close and far, ``--frames`` each, seed 4000, as ``compare_mc_dropout.py``), for every
frame with an event-detector box: the median over landmarks of each net's keypoint
error (px) and of the int8 keypoints' distance to the float32 ones, and the time of a
``predict`` call (one ONNX Runtime thread).

Run: ``python benches/compare_int8.py [--frames 24] [--calibration 64] [--json F]``
(needs ``onnx``).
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
from compare_mc_dropout import heldout_sequences

VARIANTS = ("qdq", "qop-rr")


def quantize(src: Path, dst: Path, variant: str, feeds: list[dict[str, Any]]) -> Path:
    """``src`` quantised into ``dst`` (kept when made before), calibrated on ``feeds``."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    if dst.exists():
        return dst

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter(feeds)

        def get_next(self) -> dict[str, Any] | None:
            return next(self.it, None)

    fmt = QuantFormat.QDQ if variant == "qdq" else QuantFormat.QOperator
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".partial.onnx")
    quantize_static(
        str(src),
        str(tmp),
        Reader(),
        quant_format=fmt,
        per_channel=True,
        reduce_range=variant == "qop-rr",
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        calibrate_method=CalibrationMethod.MinMax,
    )
    tmp.replace(dst)
    return dst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--calibration", type=int, default=64, help="calibration crops")
    ap.add_argument("--data", type=Path, default=Path("/tmp/fresh-bench-mc"))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from fresh import models as fm
    from fresh import synth
    from fresh.dataset import Sequence

    target = "proc-satty"
    seqs = heldout_sequences(args.data, target, args.frames, 4000)
    # a training set labels every fifth frame
    train_spec = synth.plan_train(target, "close", frames=6 * args.calibration, seed=11)
    train_root = args.data / "train"
    train = Sequence(synth.ensure_made(train_root, train_spec))

    det = fm.load_default(target, "event", "detector", threads=1)
    assert isinstance(det, fm.Detector)
    nets: dict[tuple[str, str], fm.LandmarkRegressor] = {}
    for c in ("rgb", "event"):
        net = fm.load_default(target, c, "landmarks", threads=1)  # type: ignore[arg-type]
        assert isinstance(net, fm.LandmarkRegressor) and net.path is not None
        nets[c, "float32"] = net
        pick = np.random.default_rng(0).choice(len(train), args.calibration, replace=False)
        feeds = []
        for i in pick:
            img = train.rgb(int(i)) if c == "rgb" else train.event(int(i))
            crop, _ = net.preprocess(img, train.labels.bbox[int(i)].astype(np.float64))
            feeds.append({net.input_name: fm._to_input(crop[None], net.info)})
        for v in VARIANTS:
            q = quantize(net.path, args.data / "int8" / f"{net.path.stem}-{v}.onnx", v, feeds)
            nets[c, v] = fm.LandmarkRegressor(q, metadata=net.info.to_json(), threads=1)

    rows: list[dict[str, Any]] = []
    for s in seqs:
        seq = Sequence(s)
        for i in range(len(seq)):
            ev = seq.event(i)
            box = det.detect(ev).box
            if box is None:
                continue
            row: dict[str, Any] = {"seq": s.name, "frame": i, "far": s.name.endswith("far")}
            for c, img in (("rgb", seq.rgb(i)), ("event", ev)):
                ref = None
                for v in ("float32", *VARIANTS):
                    t0 = time.perf_counter()
                    kp = nets[c, v].predict(img, box).keypoints
                    row[f"t_{c}_{v}"] = time.perf_counter() - t0
                    err = np.linalg.norm(kp - seq.labels.keypoints[i], axis=1)
                    row[f"err_{c}_{v}"] = float(np.median(err))
                    if ref is None:
                        ref = kp
                    else:
                        row[f"shift_{c}_{v}"] = float(np.median(np.linalg.norm(kp - ref, axis=1)))
            rows.append(row)

    print(f"CPU: {cpu_model()}; {len(rows)} frames of {len(seqs)} sequences")
    print(
        f"{'channel':8s} {'net':8s} {'ms/predict':>10s} {'median err close':>17s} "
        f"{'median err far':>15s} {'shift vs fp32':>14s}"
    )
    summary: dict[str, Any] = {}
    for c in ("rgb", "event"):
        for v in ("float32", *VARIANTS):
            close = [r[f"err_{c}_{v}"] for r in rows if not r["far"]]
            far = [r[f"err_{c}_{v}"] for r in rows if r["far"]]
            shift = [r[f"shift_{c}_{v}"] for r in rows if f"shift_{c}_{v}" in r]
            s = {
                "ms_per_predict": 1e3 * float(np.median([r[f"t_{c}_{v}"] for r in rows])),
                "median_error_close_px": float(np.median(close)),
                "median_error_far_px": float(np.median(far)),
                "median_shift_px": float(np.median(shift)) if shift else 0.0,
            }
            summary[f"{c} {v}"] = s
            print(
                f"{c:8s} {v:8s} {s['ms_per_predict']:10.2f} {s['median_error_close_px']:17.2f} "
                f"{s['median_error_far_px']:15.2f} {s['median_shift_px']:14.2f}"
            )
    if args.json:
        out = {"cpu": cpu_model(), "summary": summary, "frames": rows}
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
