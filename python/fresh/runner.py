"""Running the pipeline over a FRESH-layout sequence and writing a run directory.

A run directory holds ``predictions.jsonl`` (one :class:`fresh.pipeline.FrameRecord`
per method and frame) and ``manifest.json`` (sequence, target, methods, options, models,
versions, seed, wall time), which ``fresh eval`` reads.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from fresh.exceptions import DatasetError, FreshValueError
from fresh.pipeline import (
    DEFAULT_METHODS,
    FrameInputs,
    FrameRecord,
    Pipeline,
    PipelineModels,
    PipelineOptions,
)
from fresh.targets import BUILTIN as TARGETS

__all__ = [
    "checked_frames",
    "cpu_model",
    "guess_target",
    "run_fingerprint",
    "run_manifest",
    "run_sequence",
    "write_manifest",
    "write_predictions",
]


def target_symmetries(target: str) -> tuple[tuple[int, ...], ...]:
    """The landmark relabellings of a known target (:mod:`fresh.targets`); none for the
    procedural fixtures and unknown names."""
    if target not in TARGETS:
        return ()
    from fresh import targets

    return targets.load(target).symmetries


def guess_target(sequence: Path) -> str:
    """The target of a sequence named ``<target>-<trajectory>-<distance>`` (or the
    authors' ``<target>-<trajectory>-<lux>-<distance>``): the longest known target name
    (shipped or procedural fixture) that starts the folder's name."""
    from fresh.synth import PROCEDURAL

    name = sequence.name.lower()
    known = sorted([*TARGETS, *PROCEDURAL], key=len, reverse=True)
    for t in known:
        if name.startswith(t + "-"):
            return t
    raise FreshValueError(
        f"cannot tell the target from the sequence name {sequence.name!r} (known: "
        f"{', '.join(sorted(known))}); pass target="
    )


def _versions() -> dict[str, str]:
    import numpy

    out = {"python": platform.python_version(), "numpy": numpy.__version__}
    from fresh import __version__

    out["fresh"] = __version__
    try:
        import onnxruntime

        out["onnxruntime"] = onnxruntime.__version__
    except ImportError:  # pragma: no cover - a dependency
        pass
    return out


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (or the platform's processor string), as
    benchmarks record it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def default_workers() -> int:
    """The cores this process may use: the default ``workers`` of the commands."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def model_threads(workers: int, threads: int | None) -> int | None:
    """ONNX Runtime threads per model: as asked, else one when frames run in parallel
    (the pool uses the cores), else ONNX Runtime's default."""
    if threads is not None:
        return threads
    return 1 if workers > 1 else None


def run_sequence(
    sequence: Path,
    out: Path,
    *,
    models: PipelineModels | None = None,
    target: str | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    options: PipelineOptions | None = None,
    labels_override: Path | None = None,
    progress: bool = True,
    max_frames: int | None = None,
    workers: int = 1,
    check_landmarks: bool = True,
    labels_unit: str = "auto",
    smooth: bool = False,
) -> Path:
    """Runs ``methods`` on every frame pair of ``sequence``; returns the run directory.

    ``workers`` > 1 runs the per-frame work after detection on that many threads
    (:meth:`Pipeline.run`); give the models one ONNX Runtime thread each then.
    ``check_landmarks=False`` runs models whose ``landmarks_3d`` differ from the
    labels' (:func:`fresh.pipeline.check_landmark_agreement`; refused by default).
    ``labels_unit`` is the label file's length unit (:func:`fresh.dataset.read_labels`).
    ``smooth``: the tracked methods' records get the offline smoother's poses
    (:meth:`Pipeline.smoothed`), written once the sequence is done."""
    from fresh.dataset import Sequence as FreshSequence

    seq = FreshSequence(
        sequence,
        labels_override=labels_override,
        labels_unit=labels_unit,  # type: ignore[arg-type]
    )
    labels = seq.labels
    target = target or guess_target(Path(sequence))
    models = models or PipelineModels.default(target)
    options = options or PipelineOptions()
    pipe = Pipeline(
        models,
        labels.landmarks_3d,
        labels.K,
        options=options,
        methods=methods,
        check_landmarks=check_landmarks,
        symmetries=target_symmetries(target),
        keep_track_log=smooth,
    )
    n = checked_frames(seq, max_frames)
    started = time.time()
    frames = (FrameInputs(seq.rgb(i), seq.event(i), index=i) for i in range(n))
    results: Any = pipe.run(frames, workers=workers)
    if progress:
        from tqdm import tqdm

        results = tqdm(results, total=n, desc=f"running {Path(sequence).name}", unit="frame")
    write_predictions(out, pipe, results, smooth=smooth)
    manifest = run_manifest(
        sequence,
        target=target,
        frames=n,
        methods=methods,
        options=options,
        models=models,
        labels_override=labels_override,
        labels_unit=labels_unit,
        check_landmarks=check_landmarks,
        smooth=smooth,
    )
    manifest.update(workers=workers, wall_time_s=time.time() - started)
    write_manifest(out, manifest)
    return out


def checked_frames(seq: Any, max_frames: int | None) -> int:
    """The frames a run of ``seq`` (a :class:`fresh.dataset.Sequence`) covers, after
    checking that the labels list some and that every frame file is there."""
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    if n == 0:
        raise DatasetError(f"{seq.path}: the labels list no frames")
    missing = [p for i in range(n) for p in seq.frame_paths(i) if not p.is_file()]
    if missing:
        raise DatasetError(
            f"{seq.path}: {len(missing)} of the {2 * n} frame files are missing "
            f"(the first: {missing[0]})"
        )
    return n


def write_predictions(
    out: Path, pipe: Pipeline, results: Iterable[dict[str, FrameRecord]], *, smooth: bool
) -> Path:
    """Writes ``predictions.jsonl`` from the per-frame records of ``pipe`` (in frame
    order), through a partial file renamed at the end; with ``smooth`` the tracked
    methods' records get the smoother's poses, written once every frame is in."""
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    preds = out / "predictions.jsonl"
    partial = out / "predictions.jsonl.partial"
    try:
        held: dict[str, list[Any]] = {m: [] for m in pipe.trackers} if smooth else {}
        with partial.open("w") as f:
            for records in results:
                for m, rec in records.items():
                    if m in held:
                        held[m].append(rec)
                    else:
                        f.write(json.dumps(rec.to_json()) + "\n")
            for m, recs in held.items():
                for rec, step in zip(recs, pipe.smoothed(m), strict=True):
                    if step.state is not None:
                        rec = replace(
                            rec,
                            rotation=step.state.rotation.reshape(-1).tolist(),
                            translation=step.state.translation.tolist(),
                            track_covariance=step.state.pose_covariance.reshape(-1).tolist(),
                            track_smoothed=True,
                        )
                    f.write(json.dumps(rec.to_json()) + "\n")
    except BaseException:
        # Nothing half-written stays: the partial file goes, and the folder if it is ours.
        partial.unlink(missing_ok=True)
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
    partial.replace(preds)
    return preds


def run_manifest(
    sequence: Path,
    *,
    target: str,
    frames: int,
    methods: Sequence[str],
    options: PipelineOptions,
    models: PipelineModels,
    labels_override: Path | None,
    labels_unit: str,
    check_landmarks: bool,
    smooth: bool,
) -> dict[str, Any]:
    """A run directory's ``manifest.json``, without the fields of how it ran (workers,
    wall time); ``job`` is the digest of what decides the records
    (:func:`run_fingerprint`), by which a rerun of a job recognises a finished run."""
    manifest: dict[str, Any] = {
        "sequence": str(Path(sequence).resolve()),
        "labels_override": None if labels_override is None else str(labels_override),
        "labels_unit": labels_unit,
        "target": target,
        "frames": frames,
        "methods": list(methods),
        "options": options.to_dict(),
        "models": models.describe(),
        "versions": _versions(),
        "seed": options.seed,
        "check_landmarks": check_landmarks,
        "smooth": smooth,
    }
    manifest["job"] = run_fingerprint(manifest)
    return manifest


def run_fingerprint(manifest: dict[str, Any]) -> str:
    """A digest of what decides a run's records: the sequence (its label file's and
    periods' bytes), the target, frames, methods, options, the model files' bytes (the
    adapted models' included), the landmark check, smoothing and the fresh version."""
    import hashlib

    h = hashlib.sha256()
    keys = ["sequence", "labels_override", "labels_unit", "target", "frames", "methods"]
    keys += ["options", "check_landmarks", "smooth"]
    h.update(json.dumps({k: manifest.get(k) for k in keys}, sort_keys=True).encode())
    h.update(str(manifest.get("versions", {}).get("fresh")).encode())
    seq = Path(manifest["sequence"])
    extra = manifest.get("labels_override")
    for p in (seq / "test.json", seq / "periods.json", *([Path(extra)] if extra else [])):
        h.update(p.name.encode())
        if p.is_file():
            h.update(hashlib.sha256(p.read_bytes()).digest())
    for name, path in sorted(manifest.get("models", {}).items()):
        h.update(name.encode())
        if path and Path(path).is_file():
            h.update(hashlib.sha256(Path(path).read_bytes()).digest())
    return h.hexdigest()[:16]


def write_manifest(out: Path, manifest: dict[str, Any]) -> Path:
    """Writes ``manifest.json`` (the last file of a run directory: a run with one is
    complete)."""
    path = out / "manifest.json"
    tmp = out / "manifest.json.partial"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.replace(path)
    return path
