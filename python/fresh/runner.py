"""Running the pipeline over a FRESH-layout sequence and writing a run directory.

A run directory holds ``predictions.jsonl`` (one :class:`fresh.pipeline.FrameRecord`
per method and frame) and ``manifest.json`` (sequence, target, methods, options, models,
versions, seed, wall time), which ``fresh eval`` reads.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fresh.exceptions import FreshValueError
from fresh.pipeline import METHODS, FrameInputs, Pipeline, PipelineModels, PipelineOptions

__all__ = ["guess_target", "run_sequence"]

TARGETS = ("satty", "cassini", "soho")


def guess_target(sequence: Path) -> str:
    """The target of a sequence named ``<target>-<trajectory>-<distance>``."""
    name = sequence.name.split("-")[0].lower()
    if name not in TARGETS:
        raise FreshValueError(
            f"cannot tell the target from the sequence name {sequence.name!r}; pass target="
        )
    return name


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


def run_sequence(
    sequence: Path,
    out: Path,
    *,
    models: PipelineModels | None = None,
    target: str | None = None,
    methods: Sequence[str] = METHODS,
    options: PipelineOptions | None = None,
    labels_override: Path | None = None,
    progress: bool = True,
    max_frames: int | None = None,
) -> Path:
    """Runs ``methods`` on every frame pair of ``sequence``; returns the run directory."""
    from fresh.dataset import Sequence as FreshSequence

    seq = FreshSequence(sequence, labels_override=labels_override)
    labels = seq.labels
    target = target or guess_target(Path(sequence))
    models = models or PipelineModels.default(target)
    options = options or PipelineOptions()
    pipe = Pipeline(models, labels.landmarks_3d, labels.K, options=options, methods=methods)
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    indices: Any = range(n)
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc=f"{Path(sequence).name}", unit="frame")
    preds = out / "predictions.jsonl"
    with preds.open("w") as f:
        for i in indices:
            records = pipe.process(FrameInputs(seq.rgb(i), seq.event(i), index=i))
            for rec in records.values():
                f.write(json.dumps(rec.to_json()) + "\n")
    manifest = {
        "sequence": str(Path(sequence).resolve()),
        "labels_override": None if labels_override is None else str(labels_override),
        "target": target,
        "frames": n,
        "methods": list(methods),
        "options": options.to_dict(),
        "models": models.describe(),
        "versions": _versions(),
        "seed": options.seed,
        "wall_time_s": time.time() - started,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return out
