"""Accuracy of fresh's models on held-out synthetic sequences (ONNX Runtime, one thread).

    python scripts/eval_models.py --seq DIR... [--models DIR] [--target satty]
        [--close-mm MM] [--include-psi] [--refine MODE] [--json OUT.json]
        [--update-defaults]

Measures, per channel, with the shipped models (or the models in ``--models``):

- detection: IoU of the detector's box with the label box; success rate IoU > 0.5
  (the issue's target: ≥ 95 % of frames);
- landmarks on the clean close frames (camera distance ‖t‖ ≤ ``--close-mm``, default
  the middle of the target's close and far distances: 500 mm for Satty, 1,000 mm for
  Cassini and SOHO), and the same measures on the far frames beside them: the
  median error in full-image pixels, with the detector's box (end to end) and with the
  label box (target: ≤ 6 px), and with the detector's box split into the landmarks in
  view and those the target's own body hides (``fresh.geometry.points_in_view`` on the
  labels' wireframe); keypoints decoded the way each model declares (``fresh.refine``;
  ``--refine`` overrides), with the authors' quarter-cell decoding of the same heatmaps
  reported beside it; for a symmetric target (SOHO) also under the relabelling of its
  landmarks that fits best (``fresh.targets.symmetric_errors``), since a keypoint of one
  landmark placed on its symmetric twin is the net seeing the object right;
- pose: OpenCV RANSAC + EPnP (10,000 iterations, 20 px, confidence 0.99) on one channel's
  keypoints, success when ≥ 4 inliers and ω < 10 mm and θ < 10° (target: ≥ half of the
  clean close frames);
- latency: ONNX Runtime per crop, per detector frame and per Q = 32 MC batch.

Frames inside a period of the sequence's ``periods.json`` (harsh lighting or low motion,
the paper's Ψ; ``fresh synth --kind test`` sequences have both) are left out of every
measure, since the targets are for clean frames; ``--include-psi`` keeps them.

``--update-defaults`` writes the measured numbers into each default model's
``fresh.accuracy`` metadata (needs ``onnx``) and regenerates ``index.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
try:  # the installed package (pip install . / -e .) has the compiled extension
    import fresh  # noqa: F401
except ImportError:  # not installed: the source tree's python/, extension built in place
    sys.path.insert(0, str(REPO / "python"))

import fresh.models as fm  # noqa: E402
from fresh.dataset import Sequence  # noqa: E402
from fresh.geometry import iou as box_iou  # noqa: E402
from fresh.geometry import points_in_view  # noqa: E402


def pose_errors(
    R: np.ndarray, t: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray
) -> tuple[float, float]:
    """(ω mm, θ deg)."""
    dR = R @ R_gt.T
    cos = np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)
    return float(np.linalg.norm(t - t_gt)), float(np.degrees(np.arccos(cos)))


def solve_pose(
    kp: np.ndarray, lm3d: np.ndarray, K: np.ndarray
) -> tuple[bool, np.ndarray, np.ndarray, int]:
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        lm3d.astype(np.float64),
        kp.astype(np.float64),
        K,
        np.zeros(5),
        iterationsCount=10000,
        reprojectionError=20.0,
        confidence=0.99,
        flags=cv2.SOLVEPNP_EPNP,
    )
    n = 0 if inl is None else len(inl)
    if not ok or n < 4:
        return False, np.eye(3), np.zeros(3), n
    return True, cv2.Rodrigues(rvec)[0], tvec.reshape(3), n


def find_model(
    models: list[fm.ModelInfo], target: str, channel: str, kind: str, mc: bool = False
) -> fm.ModelInfo | None:
    for m in models:
        if (
            m.target == target
            and m.channel == channel
            and m.kind == kind
            and (kind == "detector" or m.mc_dropout == mc)
        ):
            return m
    return None


def scan(directory: Path) -> list[fm.ModelInfo]:
    return [fm.read_info(p) for p in sorted(directory.glob("*.onnx"))]


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    models = scan(args.models) if args.models else fm.list_default()
    seqs = [Sequence(p, split="test") for p in args.seq]
    from fresh import targets

    symmetries: tuple[tuple[int, ...], ...] = ()
    if args.target in targets.BUILTIN:
        tdata = targets.load(args.target)
        symmetries = tdata.symmetries
        if args.close_mm is None:
            args.close_mm = 0.5 * (tdata.distances_mm["close"] + tdata.distances_mm["far"])
    if args.close_mm is None:
        args.close_mm = 650.0
    res: dict[str, Any] = {
        "target": args.target,
        "sequences": [s.name for s in seqs],
        "close_mm": args.close_mm,
        "refine": args.refine or "each model's own",
        "psi_frames_skipped": 0
        if args.include_psi
        else sum(len(s) - len(s.clean_frames()) for s in seqs),
        "channels": {},
    }
    # per sequence, frame and landmark: not hidden by the target's body (None: no wireframe)
    visible = [
        points_in_view(
            s.labels.landmarks_3d,
            s.labels.wireframe_points,
            s.labels.wireframe_faces,
            s.labels.camera_from_model,
        )
        if s.labels.wireframe_faces
        else None
        for s in seqs
    ]
    for channel in ("event", "rgb"):
        det_i = find_model(models, args.target, channel, "detector")
        lm_i = find_model(models, args.target, channel, "landmarks")
        # every MC twin of the channel, the pipeline's default pick first
        mc_all = fm.pick_mc(
            [
                m
                for m in models
                if m.target == args.target
                and m.channel == channel
                and m.kind == "landmarks"
                and m.mc_dropout
            ],
            "head",
        )
        if det_i is None and lm_i is None:
            continue
        det = fm.Detector(det_i.path, threads=1) if det_i and det_i.path else None
        lm = (
            fm.LandmarkRegressor(lm_i.path, threads=1, refine=args.refine)
            if lm_i and lm_i.path
            else None
        )
        ious: list[float] = []
        err_det: list[float] = []
        err_lab: list[float] = []
        err_quarter: list[float] = []  # detector box, the authors' quarter-cell decoding
        in_view: list[bool] = []  # per landmark of err_det: not hidden by the target's body
        pose_ok: list[bool] = []
        err_sym: list[float] = []  # detector box, best symmetric relabelling
        flips: list[bool] = []  # that relabelling is not the identity
        err_far: list[float] = []
        pose_ok_far: list[bool] = []
        n_close = 0
        t_det: list[float] = []
        t_lm: list[float] = []
        for seq, seen in zip(seqs, visible, strict=True):
            lab = seq.labels
            for i in range(len(seq)) if args.include_psi else seq.clean_frames():
                img = seq.rgb(i) if channel == "rgb" else seq.event(i)
                box_gt = lab.bbox[i].astype(np.float64)
                box = box_gt
                if det is not None:
                    t0 = time.perf_counter()
                    d = det.detect(img)
                    t_det.append(time.perf_counter() - t0)
                    if d.box is not None:
                        ious.append(float(box_iou(d.box, box_gt)))
                        box = d.box
                    else:
                        ious.append(0.0)
                close = float(np.linalg.norm(lab.translation[i])) <= args.close_mm
                if lm is None:
                    continue
                if not close:
                    kp = lm.predict(img, box).keypoints
                    err_far += list(np.linalg.norm(kp - lab.keypoints[i], axis=1))
                    ok, R, t, _ = solve_pose(kp, lab.landmarks_3d, lab.K)
                    if ok:
                        w, th = pose_errors(R, t, lab.rotation[i], lab.translation[i])
                        ok = w < 10.0 and th < 10.0
                    pose_ok_far.append(ok)
                    continue
                n_close += 1
                t0 = time.perf_counter()
                crop, A = lm.preprocess(img, box)
                hm = lm.heatmaps(crop[None])
                kp = lm.decode(hm, A)[0][0]
                t_lm.append(time.perf_counter() - t0)
                err_det += list(np.linalg.norm(kp - lab.keypoints[i], axis=1))
                if symmetries:
                    e_sym, which = targets.symmetric_errors(kp, lab.keypoints[i], symmetries)
                    err_sym += list(e_sym)
                    flips.append(which != 0)
                # the authors' decoding of the same maps, for comparison
                kp_q = lm.decode(hm, A, "quarter")[0][0]
                err_quarter += list(np.linalg.norm(kp_q - lab.keypoints[i], axis=1))
                if seen is not None:
                    in_view += list(seen[i])
                if det is not None:
                    o2 = lm.predict(img, box_gt)
                    err_lab += list(np.linalg.norm(o2.keypoints - lab.keypoints[i], axis=1))
                ok, R, t, _ = solve_pose(kp, lab.landmarks_3d, lab.K)
                if ok:
                    w, th = pose_errors(R, t, lab.rotation[i], lab.translation[i])
                    ok = w < 10.0 and th < 10.0
                pose_ok.append(ok)
        r: dict[str, Any] = {}
        if ious:
            v = np.asarray(ious)
            r["detector"] = {
                "file": det_i.path.name if det_i and det_i.path else None,
                "frames": len(v),
                "mean_iou": round(float(v.mean()), 4),
                "iou_success_0.5": round(float((v > 0.5).mean()), 4),
                "latency_ms": round(1000 * float(np.median(t_det)), 2),
            }
        if err_det:
            r["landmarks"] = {
                "file": lm_i.path.name if lm_i and lm_i.path else None,
                "refine": lm.refine if lm else None,
                "close_frames": n_close,
                "median_px_detector_box": round(float(np.median(err_det)), 3),
                "median_px_label_box": round(float(np.median(err_lab)), 3) if err_lab else None,
                "p90_px_detector_box": round(float(np.percentile(err_det, 90)), 3),
                "median_px_detector_box_quarter_decoding": round(float(np.median(err_quarter)), 3),
                # Precision against gross misplacement (label boxes, per landmark).
                "share_within_10px_label_box": (
                    round(float(np.mean(np.asarray(err_lab) <= 10.0)), 4) if err_lab else None
                ),
                "share_beyond_50px_label_box": (
                    round(float(np.mean(np.asarray(err_lab) > 50.0)), 4) if err_lab else None
                ),
                # Landmarks in view against those the target's body hides (inferred by
                # the net from the rest): fresh.geometry.points_in_view on the wireframe.
                **_split_by_view(err_det, in_view),
                "pnp_success_10mm_10deg": round(float(np.mean(pose_ok)), 4),
                **(
                    {
                        "median_px_detector_box_symmetric": round(float(np.median(err_sym)), 3),
                        "symmetric_flip_share": round(float(np.mean(flips)), 4),
                    }
                    if err_sym
                    else {}
                ),
                "far_frames": len(pose_ok_far),
                "far_median_px_detector_box": (
                    round(float(np.median(err_far)), 3) if err_far else None
                ),
                "far_pnp_success_10mm_10deg": (
                    round(float(np.mean(pose_ok_far)), 4) if pose_ok_far else None
                ),
                "latency_ms_per_crop": round(1000 * float(np.median(t_lm)), 2),
            }
        for k, info in enumerate(mc_all):
            if info.path is None or not seqs:
                continue
            mc = fm.LandmarkRegressor(info.path, threads=1)
            seq = seqs[0]
            img = seq.rgb(0) if channel == "rgb" else seq.event(0)
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                s = mc.predict_mc(img, seq.labels.bbox[0])
                times.append(time.perf_counter() - t0)
            entry = {
                "file": info.path.name,
                "mc_mask": info.mc_mask,
                "q": int(s.samples.shape[0]),
                "batch_latency_s": round(float(np.median(times)), 3),
                "uncertainty_px_factor3_frame0": round(s.uncertainty(3.0, "mean"), 3),
            }
            r.setdefault("mc_files", {})[info.path.name] = entry
            if k == 0:
                r["mc"] = entry
        res["channels"][channel] = r
    return res


def _split_by_view(err: list[float], in_view: list[bool]) -> dict[str, Any]:
    if len(in_view) != len(err):  # a sequence without a wireframe
        return {}
    e, v = np.asarray(err), np.asarray(in_view, dtype=bool)

    def med(x: np.ndarray) -> float | None:
        return round(float(np.median(x)), 3) if len(x) else None

    return {
        "share_in_view": round(float(v.mean()), 4),
        "median_px_in_view_detector_box": med(e[v]),
        "median_px_hidden_detector_box": med(e[~v]),
    }


def update_defaults(res: dict[str, Any], directory: Path) -> None:
    entries = []
    for p in sorted(directory.glob("*.onnx")):
        info = fm.read_info(p)
        if info.target != res["target"]:  # another target's model: kept as it is
            entries.append({"file": p.name, "metadata": info.to_json()})
            continue
        ch = res["channels"].get(info.channel, {})
        part = "detector" if info.kind == "detector" else ("mc" if info.mc_dropout else "landmarks")
        acc = dict(ch.get("mc_files", {}).get(p.name, {}) if part == "mc" else ch.get(part, {}))
        if info.kind == "landmarks" and info.mc_dropout:
            acc["landmarks_of_deterministic_twin"] = ch.get("landmarks", {})
        acc["sequences"] = res["sequences"]
        acc["close_mm"] = res["close_mm"]
        info = fm.write_metadata(p, {"accuracy": acc})
        entries.append({"file": p.name, "metadata": info.to_json()})
    (directory / "index.json").write_text(json.dumps({"models": entries}, indent=2) + "\n")


def markdown(res: dict[str, Any]) -> str:
    lines = [
        "| channel | det. IoU > 0.5 | mean IoU | median err. (det. box) | median err. (label box) | same, quarter decoding (det. box) | PnP 10 mm/10° | far: median (det. box) | far: PnP | crop ms | MC Q=32 s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ch, r in res["channels"].items():
        d, lm, mc = r.get("detector", {}), r.get("landmarks", {}), r.get("mc", {})
        lines.append(
            f"| {ch} | {d.get('iou_success_0.5', '–')} | {d.get('mean_iou', '–')} | "
            f"{lm.get('median_px_detector_box', '–')} px | {lm.get('median_px_label_box', '–')} px | "
            f"{lm.get('median_px_detector_box_quarter_decoding', '–')} px | "
            f"{lm.get('pnp_success_10mm_10deg', '–')} | {lm.get('far_median_px_detector_box', '–')} px | "
            f"{lm.get('far_pnp_success_10mm_10deg', '–')} | {lm.get('latency_ms_per_crop', '–')} | "
            f"{mc.get('batch_latency_s', '–')} |"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--seq", type=Path, nargs="+", required=True, help="held-out sequences (test.json)"
    )
    ap.add_argument(
        "--models",
        type=Path,
        default=None,
        help="folder of .onnx models (default: the shipped ones)",
    )
    ap.add_argument("--target", default="satty")
    ap.add_argument(
        "--close-mm",
        type=float,
        default=None,
        help="close frames: ‖t‖ ≤ this (default: the middle of the target's distances)",
    )
    ap.add_argument(
        "--include-psi",
        action="store_true",
        help="also measure the frames inside harsh-lighting and low-motion periods",
    )
    ap.add_argument(
        "--refine",
        choices=fm.REFINE_MODES,
        default=None,
        help="heatmap decoding (default: the one each model declares, fresh.refine)",
    )
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--update-defaults", action="store_true")
    args = ap.parse_args()
    res = evaluate(args)
    text = json.dumps(res, indent=2)
    print(text)
    print(markdown(res))
    if args.json:
        args.json.write_text(text + "\n")
    if args.update_defaults:
        update_defaults(res, args.models or fm.DEFAULT_MODELS_DIR)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
