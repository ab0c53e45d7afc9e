"""Evaluation of pipeline runs: the paper's Table 1 and Table 2, Kelvins scores, PnP
failure counts, and per-sequence error plots.

A run directory (written by ``fresh run``) holds ``predictions.jsonl`` (one
:class:`fresh.pipeline.FrameRecord` per line) and ``manifest.json`` (the sequence path,
methods, options, models, versions). Ground truth comes from the sequence's labels.

Failures follow the paper: a frame whose RANSAC failed never counts as a success; its
plotted errors are those of OpenCV's default zero pose (identity rotation, zero
translation), marked with a red cross. What counts as a failure is the run's RANSAC
preset's (``paper``: OpenCV's fewer than 4 inliers; ``fast``: also inliers no more than
chance explains).

A run made with ``--max-frames`` is scored on the frames it covers. Table 1's
"Event-only w. Alg. 1" replays Alg. 1 on the event detector's boxes alone; the boxes the
pipeline used (Alg. 1 with the RGB detector as fallback at the start) are their own
column, with the share of frames that took the RGB box.

The methods are in the paper's order: its test-time-adapted baselines (RGB-UDA,
Event-ζ), its four synthetic-only methods, then the tracked ones. Table 2 marks each Ω
and Θ row the paper's way: the method whose mean of its two cells (all frames, Ψ frames)
is the row's largest in bold, and the largest of the synthetic-only methods as the
paper's green cell (``†`` in Markdown, ``\\cellcolor{green!20}`` in LaTeX).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fresh import geometry
from fresh.exceptions import DatasetError
from fresh.pipeline import METHODS as SYNTHETIC_ONLY

__all__ = [
    "METHOD_TITLES",
    "MethodResult",
    "SequenceResult",
    "evaluate_run",
    "load_run",
    "report_methods",
    "table2_marks",
    "write_report",
]

METHOD_TITLES = {
    "rgb-uda": "RGB-UDA",
    "event-zeta": "Event-ζ",
    "rgb-only": "RGB-only",
    "event-only": "Event-only",
    "ransac-fusion-prime": "RANSAC-fusion'",
    "ransac-fusion": "RANSAC-fusion",
    "rgb-only-track": "RGB-only + tracker",
    "event-only-track": "Event-only + tracker",
    "ransac-fusion-track": "RANSAC-fusion + tracker",
}
"""Each method's title in the tables and figures, in the paper's order (Table 2's
columns), the tracked methods after."""
TABLE2_NOTE = (
    "bold: best of the row; †: best of the synthetic-only methods (the paper's green cells)"
)
"""The line under Table 2 (Markdown) that explains its marks."""


@dataclass
class MethodResult:
    """Per-frame errors and success rates of one method on one sequence."""

    method: str
    omega: npt.NDArray[np.float64]
    """Translation error per frame, labels' unit (mm)."""
    theta_deg: npt.NDArray[np.float64]
    failed: npt.NDArray[np.bool_]
    """Frames where RANSAC + PnP failed (scored with the zero pose)."""
    Omega: float
    Theta: float
    Omega_psi: float | None
    Theta_psi: float | None
    kelvins: float
    kelvins_spec2021: float
    u_rgb: npt.NDArray[np.float64]
    u_event: npt.NDArray[np.float64]
    branches: list[str]
    omega_3sigma: npt.NDArray[np.float64] | None = None
    """A tracker's 3σ bound on ω per frame, mm (``3 √trace Σ_t``; NaN without a state)."""
    theta_3sigma_deg: npt.NDArray[np.float64] | None = None
    """A tracker's 3σ bound on θ per frame, degrees (``3 √trace Σ_θ``)."""

    @property
    def failures(self) -> int:
        return int(self.failed.sum())


@dataclass
class SequenceResult:
    """One run: every method on one sequence, plus the detection metrics."""

    name: str
    num_frames: int
    methods: dict[str, MethodResult]
    harsh: npt.NDArray[np.bool_]
    low_motion: npt.NDArray[np.bool_]
    detection: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Table 1 entries: name → (mean IoU, IoU success)."""
    fallback_share: float | None = None
    """Share of frames whose pipeline box was the RGB fallback's."""
    rho: float = 10.0
    """The translation threshold the rates were scored at, mm."""
    sigma_deg: float = 10.0
    """The rotation threshold, degrees."""


def load_run(run_dir: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The manifest and the prediction records of a run directory."""
    manifest_path = run_dir / "manifest.json"
    preds_path = run_dir / "predictions.jsonl"
    if not manifest_path.is_file() or not preds_path.is_file():
        raise DatasetError(
            f"{run_dir}: not a run directory (needs manifest.json and predictions.jsonl)"
        )
    manifest = json.loads(manifest_path.read_text())
    records = []
    with preds_path.open() as f:
        for i, line in enumerate(f, 1):
            if line.strip():
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise DatasetError(f"{preds_path}: line {i}: {e}") from e
    return manifest, records


def _zero_pose_errors(
    t_true: npt.NDArray[np.float64], r_true: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Errors of OpenCV's default pose (R = I, t = 0) per frame."""
    omega = np.linalg.norm(t_true, axis=1)
    eye = np.broadcast_to(np.eye(3), r_true.shape)
    theta = geometry.rotation_errors_deg(r_true, eye)
    return omega, np.asarray(theta, dtype=np.float64)


def _track_bounds(recs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The 3σ bounds of a tracker's records (their ``track_covariance``), or nothing."""
    if not any(r.get("track_covariance") for r in recs):
        return {}
    om = np.full(len(recs), np.nan)
    th = np.full(len(recs), np.nan)
    for i, r in enumerate(recs):
        c = r.get("track_covariance")
        if c:
            cov = np.reshape(np.asarray(c, dtype=np.float64), (6, 6))
            th[i] = 3.0 * np.degrees(np.sqrt(max(np.trace(cov[:3, :3]), 0.0)))
            om[i] = 3.0 * np.sqrt(max(np.trace(cov[3:, 3:]), 0.0))
    return {"omega_3sigma": om, "theta_3sigma_deg": th}


def evaluate_run(
    manifest: dict[str, Any],
    records: Sequence[dict[str, Any]],
    *,
    sequence_path: Path | None = None,
    rho: float = 10.0,
    sigma_deg: float = 10.0,
) -> SequenceResult:
    """Scores one run against its sequence's labels and periods."""
    from fresh.dataset import Sequence as FreshSequence

    path = Path(sequence_path or manifest["sequence"])
    seq = FreshSequence(
        path,
        labels_override=manifest.get("labels_override"),
        labels_unit=manifest.get("labels_unit", "auto"),
    )
    labels = seq.labels
    n = labels.num_frames
    run_frames = manifest.get("frames")
    if isinstance(run_frames, int) and 0 < run_frames < n:
        n = run_frames  # a run of the first frames only (--max-frames)
    t_true = labels.translation[:n]
    r_true = labels.rotation[:n]
    periods = seq.periods
    harsh = periods.mask("harsh_lighting", n)
    low = periods.mask("low_motion", n)
    psi = harsh | low
    zero_omega, zero_theta = _zero_pose_errors(t_true, r_true)
    by_method: dict[str, dict[int, dict[str, Any]]] = {}
    for r in records:
        by_method.setdefault(r["method"], {})[int(r["frame"])] = r
    methods: dict[str, MethodResult] = {}
    detection: dict[str, tuple[float, float]] = {}
    fallback_share: float | None = None
    for method, frames in by_method.items():
        missing = sorted(set(range(n)) - set(frames))
        if missing:
            raise DatasetError(
                f"{manifest.get('sequence')}: method {method} has no record for frames "
                f"{missing[:10]}{'…' if len(missing) > 10 else ''}"
            )
        recs = [frames[i] for i in range(n)]
        ok = np.array([bool(r["success"]) for r in recs])
        t_est = np.array([r["translation"] if r["success"] else [0.0, 0.0, 0.0] for r in recs])
        r_est = np.array(
            [np.reshape(r["rotation"], (3, 3)) if r["success"] else np.eye(3) for r in recs]
        )
        omega = np.where(ok, np.linalg.norm(t_true - t_est, axis=1), zero_omega)
        theta = np.where(ok, np.asarray(geometry.rotation_errors_deg(r_true, r_est)), zero_theta)
        q_true = geometry.quaternions_from_rotations(r_true)
        q_est = geometry.quaternions_from_rotations(r_est)
        kel, _ = geometry.kelvins_score(q_true, t_true, q_est, t_est)
        kel21, _ = geometry.kelvins_score(q_true, t_true, q_est, t_est, spec2021=True)
        has_psi = bool(psi.any())
        # A failure never counts as a success, whatever its zero pose happens to score.
        om_s = np.where(ok, omega, np.inf)
        th_s = np.where(ok, theta, np.inf)
        methods[method] = MethodResult(
            method=method,
            omega=omega,
            theta_deg=theta,
            failed=~ok,
            Omega=geometry.success_rate(om_s, rho),
            Theta=geometry.success_rate(th_s, sigma_deg),
            Omega_psi=geometry.success_rate(om_s, rho, psi) if has_psi else None,
            Theta_psi=geometry.success_rate(th_s, sigma_deg, psi) if has_psi else None,
            kelvins=kel,
            kelvins_spec2021=kel21,
            u_rgb=np.array([np.nan if r.get("u_rgb") is None else r["u_rgb"] for r in recs]),
            u_event=np.array([np.nan if r.get("u_event") is None else r["u_event"] for r in recs]),
            branches=[str(r.get("branch", "")) for r in recs],
            **_track_bounds(recs),
        )
        # rgb-only and rgb-uda may crop their own box (--rgb-only-box rgb)
        if not detection and method not in ("rgb-only", "rgb-uda"):
            gt = labels.bbox[:n].astype(np.float64)

            def boxes(
                key: str, recs: list[dict[str, Any]] = recs
            ) -> npt.NDArray[np.float64] | None:
                vals = [r.get(key) for r in recs]
                if key == "event_bbox_raw":  # None: the event detector found nothing
                    vals = [[] if v is None else v for v in vals]
                if any(v is None for v in vals):
                    return None
                # a frame without a box (no detection yet) scores IoU 0
                vals = [v if v is not None and len(v) == 4 else [0.0] * 4 for v in vals]
                return np.asarray(vals, dtype=np.float64).reshape(n, 4)

            for title, key in (
                ("RGB-only", "rgb_bbox"),
                ("Event-only", "event_bbox_raw"),
                ("Alg. 1 + RGB fallback", "bbox"),
            ):
                b = boxes(key)
                if b is not None:
                    detection[title] = geometry.iou_metrics(gt, b)
            ev = boxes("event_bbox_raw")
            raw = [r.get("event_score_raw") for r in recs]
            scores = [float(v) for v in raw if v is not None]
            if ev is not None and len(scores) == n:
                opts = manifest.get("options", {})
                gate = geometry.BoxGate(
                    float(opts.get("score_threshold", 0.98)),
                    float(opts.get("iou_threshold", 0.6)),
                )
                gated = np.array(
                    [gate.update(b, sc).bbox for b, sc in zip(ev, scores, strict=True)]
                )
                detection["Event-only w. Alg. 1"] = geometry.iou_metrics(gt, gated)
            fallback_share = float(np.mean([r.get("box_source") == "fallback" for r in recs]))
    return SequenceResult(
        name=path.name,
        num_frames=n,
        methods=methods,
        harsh=harsh,
        low_motion=low,
        detection=detection,
        fallback_share=fallback_share,
        rho=rho,
        sigma_deg=sigma_deg,
    )


def _fmt(v: float | None, digits: int = 2) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


Marks = dict[tuple[int, int], set[str]]
"""Table cells to mark, by (row, column): ``"bold"`` and/or ``"green"``."""


def _table(header: list[str], rows: list[list[str]], kind: str, marks: Marks | None = None) -> str:
    marks = marks or {}
    if kind == "md":

        def md(i: int, j: int, c: str) -> str:
            m = marks.get((i, j), set())
            c = f"**{c}**" if "bold" in m else c
            return f"{c} †" if "green" in m else c

        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        lines += [
            "| " + " | ".join(md(i, j, c) for j, c in enumerate(r)) + " |"
            for i, r in enumerate(rows)
        ]
        return "\n".join(lines) + "\n"
    if kind == "tex":
        cols = "l" + "c" * (len(header) - 1)

        def esc(s: str) -> str:
            return s.replace("_", r"\_").replace("%", r"\%").replace("Ψ", r"$\Psi$")

        def tex(i: int, j: int, c: str) -> str:
            m = marks.get((i, j), set())
            c = esc(c)
            c = r"\textbf{" + c + "}" if "bold" in m else c
            return r"\cellcolor{green!20}" + c if "green" in m else c

        body = [
            r"\begin{tabular}{" + cols + "}",
            r"\hline",
            " & ".join(map(esc, header)) + r" \\",
            r"\hline",
        ]
        body += [
            " & ".join(tex(i, j, c) for j, c in enumerate(r)) + r" \\" for i, r in enumerate(rows)
        ]
        body += [r"\hline", r"\end{tabular}"]
        return "\n".join(body) + "\n"
    raise ValueError(kind)


def report_methods(methods: Sequence[str]) -> list[str]:
    """``methods`` in the paper's order (:data:`METHOD_TITLES`'s), others after as
    given."""
    known = [m for m in METHOD_TITLES if m in methods]
    return known + [m for m in dict.fromkeys(methods) if m not in METHOD_TITLES]


def table2_rows(
    results: Sequence[SequenceResult], methods: Sequence[str]
) -> tuple[list[str], list[list[str]]]:
    """Table 2: Ω and Θ per sequence × method, all frames and Ψ frames, with averages,
    Kelvins scores and PnP failures."""
    header = ["metric", "sequence"]
    for m in methods:
        t = METHOD_TITLES.get(m, m)
        header += [f"{t}", f"{t} Ψ"]
    rows: list[list[str]] = []
    for metric in ("Omega", "Theta"):
        sums: dict[str, list[float]] = {}
        for r in results:
            row = ["Ω" if metric == "Omega" else "Θ", r.name]
            for m in methods:
                mr = r.methods.get(m)
                a = None if mr is None else getattr(mr, metric)
                p = None if mr is None else getattr(mr, metric + "_psi")
                row += [_fmt(a), _fmt(p)]
                if a is not None:
                    sums.setdefault(m, []).append(a)
                if p is not None:
                    sums.setdefault(m + "/psi", []).append(p)
            rows.append(row)
        avg = ["Ω" if metric == "Omega" else "Θ", "average"]
        for m in methods:
            a = sums.get(m)
            p = sums.get(m + "/psi")
            avg += [_fmt(float(np.mean(a)) if a else None), _fmt(float(np.mean(p)) if p else None)]
        rows.append(avg)
    for label, attr in (
        ("Kelvins", "kelvins"),
        ("Kelvins SPEC2021", "kelvins_spec2021"),
        ("PnP failures", "failures"),
    ):
        for r in results:
            row = [label, r.name]
            for m in methods:
                mr = r.methods.get(m)
                v = None if mr is None else getattr(mr, attr)
                row += ["–" if v is None else (str(v) if isinstance(v, int) else f"{v:.3f}"), ""]
            rows.append(row)
    return header, rows


def table2_marks(rows: Sequence[Sequence[str]], methods: Sequence[str]) -> Marks:
    """The paper's marks of Table 2 (:func:`table2_rows`' rows, methods in the same
    order), per Ω and Θ row, the average rows included: both cells of the method whose
    mean of its two cells (all frames and Ψ frames; without a Ψ cell, the all-frames cell)
    is the row's largest are bold, and both cells of the largest among the synthetic-only
    methods present (:data:`fresh.pipeline.METHODS`) are the paper's green cells. The
    values are compared as printed; tied methods are all marked, a "–" cell never is."""

    def value(c: str) -> float | None:
        try:
            return float(c)
        except ValueError:
            return None

    marks: Marks = {}
    for i, row in enumerate(rows):
        if row[0] not in ("Ω", "Θ"):
            continue
        scores: dict[int, float] = {}
        for j in range(len(methods)):
            a, p = value(row[2 + 2 * j]), value(row[3 + 2 * j])
            if a is not None:
                scores[j] = a if p is None else (a + p) / 2
        for mark, among in (
            ("bold", list(scores)),
            ("green", [j for j in scores if methods[j] in SYNTHETIC_ONLY]),
        ):
            if not among:
                continue
            best = max(scores[j] for j in among)
            for j in among:
                if scores[j] >= best - 1e-9:
                    for col in (2 + 2 * j, 3 + 2 * j):
                        if value(row[col]) is not None:
                            marks.setdefault((i, col), set()).add(mark)
    return marks


def table1_rows(results: Sequence[SequenceResult]) -> tuple[list[str], list[list[str]]]:
    """Table 1: mean IoU ξ̄ and IoU success Ξ averaged over sequences, for the RGB and
    event detectors, Alg. 1 on the event boxes alone, and the pipeline's boxes (Alg. 1
    with the RGB fallback), whose row "RGB fallback frames" says how often the RGB box
    was taken. Three decimals: the columns differ in the second."""
    names = ["RGB-only", "Event-only", "Event-only w. Alg. 1", "Alg. 1 + RGB fallback"]
    header = ["", *names]
    rows = []
    for i, sym in enumerate(("mean IoU", "IoU success (>0.5)")):
        row = [sym]
        for nme in names:
            vals = [r.detection[nme][i] for r in results if nme in r.detection]
            row.append(_fmt(float(np.mean(vals)) if vals else None, 3))
        rows.append(row)
    shares = [r.fallback_share for r in results if r.fallback_share is not None]
    row = ["RGB fallback frames", "–", "–", "–"]
    row.append(_fmt(float(np.mean(shares)) if shares else None, 3))
    rows.append(row)
    return header, rows


def _spans(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    spans = []
    i = 0
    n = len(mask)
    while i < n:
        if mask[i]:
            j = i
            while j + 1 < n and mask[j + 1]:
                j += 1
            spans.append((i, j))
            i = j + 1
        else:
            i += 1
    return spans


def plot_sequence(
    result: SequenceResult,
    out: Path,
    methods: Sequence[str],
    *,
    rho: float | None = None,
    sigma_deg: float | None = None,
) -> Path:
    """The paper's error figure: ω and θ over frames per method, harsh-lighting periods
    pink, low-motion purple, failures as red crosses, a tracker's 3σ bounds dashed in its
    colour, the success thresholds (``rho`` mm,
    ``sigma_deg`` °; default: those the result was scored at) dashed, U_rgb / U_event on a
    second axis; integer frame ticks."""
    rho = result.rho if rho is None else rho
    sigma_deg = result.sigma_deg if sigma_deg is None else sigma_deg
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    frames = np.arange(result.num_frames)
    colors = {
        "rgb-uda": "gold",
        "event-zeta": "navy",
        "rgb-only": "tab:orange",
        "event-only": "tab:blue",
        "ransac-fusion-prime": "tab:olive",
        "ransac-fusion": "tab:green",
        "rgb-only-track": "tab:brown",
        "event-only-track": "tab:purple",
        "ransac-fusion-track": "tab:cyan",
    }
    from matplotlib.ticker import MaxNLocator

    for ax, key, label, thr in (
        (axes[0], "omega", "ω (mm)", rho),
        (axes[1], "theta_deg", "θ (°)", sigma_deg),
    ):
        for a, b in _spans(result.harsh):
            ax.axvspan(a - 0.5, b + 0.5, color="pink", alpha=0.5, lw=0)
        for a, b in _spans(result.low_motion):
            ax.axvspan(a - 0.5, b + 0.5, color="mediumpurple", alpha=0.3, lw=0)
        for m in methods:
            mr = result.methods.get(m)
            if mr is None:
                continue
            y = getattr(mr, key)
            ax.plot(frames, y, lw=1.0, color=colors.get(m), label=METHOD_TITLES.get(m, m))
            ax.plot(frames[mr.failed], y[mr.failed], "x", color="red", ms=4)
            bound = mr.omega_3sigma if key == "omega" else mr.theta_3sigma_deg
            if bound is not None:  # a tracker's 3σ bound, dashed in its colour
                ax.plot(
                    frames,
                    bound,
                    ls="--",
                    lw=0.7,
                    color=colors.get(m, "grey"),
                    label=f"{METHOD_TITLES.get(m, m)} 3σ",
                )
        ax.axhline(thr, color="black", ls="--", lw=0.8, label=f"threshold {thr:g}")
        ax.set_ylabel(label)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0.0)  # errors are ≥ 0: no negative symlog ticks
        ax.set_xlim(-0.5, result.num_frames - 0.5)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        fused = result.methods.get("ransac-fusion")
        if fused is not None and np.isfinite(fused.u_rgb).any():
            ax2 = ax.twinx()
            ax2.plot(frames, fused.u_rgb, ":", color="tab:red", lw=0.8, label="U_rgb")
            ax2.plot(frames, fused.u_event, ":", color="tab:purple", lw=0.8, label="U_event")
            ax2.set_ylabel("uncertainty (px)")
            ax2.xaxis.set_major_locator(MaxNLocator(integer=True))
            if ax is axes[0]:
                ax2.legend(loc="upper right", fontsize=7)
    axes[0].legend(loc="upper left", fontsize=7, ncol=5)
    axes[1].set_xlabel("frame")
    axes[0].set_title(f"{result.name}: pink = harsh lighting, purple = low motion, × = PnP failure")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_report(
    results: Sequence[SequenceResult], out: Path, methods: Sequence[str] | None = None
) -> dict[str, Path]:
    """Writes Table 1 and Table 2 as Markdown, CSV and LaTeX, and one figure per
    sequence; returns the paths by name. The methods (default: those of the results)
    are in the paper's order (:func:`report_methods`); Table 2's Markdown and LaTeX carry
    its marks (:func:`table2_marks`), the CSV the plain values."""
    out.mkdir(parents=True, exist_ok=True)
    if methods is None:
        seen: list[str] = []
        for r in results:
            seen += [m for m in r.methods if m not in seen]
        methods = seen
    methods = report_methods(methods)
    paths: dict[str, Path] = {}
    for name, (header, rows) in (
        ("table1", table1_rows(results)),
        ("table2", table2_rows(results, methods)),
    ):
        marks = table2_marks(rows, methods) if name == "table2" else None
        for kind in ("md", "tex"):
            p = out / f"{name}.{kind}"
            text = _table(header, rows, kind, marks)
            if name == "table2" and kind == "md":
                text += f"\n{TABLE2_NOTE}\n"
            elif name == "table2":
                text = (
                    "% bold: best of the row; green cells (\\cellcolor, needs "
                    "\\usepackage[table]{xcolor}): best of the synthetic-only methods\n" + text
                )
            p.write_text(text)
            paths[f"{name}.{kind}"] = p
        p = out / f"{name}.csv"
        with p.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)
        paths[f"{name}.csv"] = p
    for r in results:
        paths[f"figure:{r.name}"] = plot_sequence(r, out / "figures" / f"{r.name}.png", methods)
    return paths
