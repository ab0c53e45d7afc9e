"""Writes the shipped head-MC twins: for every shipped deterministic landmark model
``<target>-<channel>-landmarks.onnx``, ``<target>-<channel>-landmarks-mc-head.onnx`` with
dropout (p = 0.1) on the input of its heatmap head as a graph input (fresh.mc_head), then
regenerates ``index.json`` from the files' metadata. Deterministic: the same inputs give
the same files.

    python scripts/make_head_mc.py [--models DIR] [--rate 0.1]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

try:  # the installed package (a wheel) when there is one, else this checkout's
    import fresh  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

from fresh import models as fm
from fresh.mc_head import write_head_mc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=fm.DEFAULT_MODELS_DIR)
    ap.add_argument("--rate", type=float, default=0.1)
    args = ap.parse_args()
    for src in sorted(args.models.glob("*-landmarks.onnx")):
        info = fm.read_info(src)
        if info.kind != "landmarks" or info.mc_dropout:
            continue
        dst = src.with_name(src.name.replace("-landmarks.onnx", "-landmarks-mc-head.onnx"))
        write_head_mc(src, dst, rate=args.rate)
        print(f"wrote {dst}")
    entries = [
        {"file": p.name, "metadata": fm.read_info(p).to_json()}
        for p in sorted(args.models.glob("*.onnx"))
    ]
    (args.models / "index.json").write_text(json.dumps({"models": entries}, indent=2) + "\n")
    print(f"wrote {args.models / 'index.json'} ({len(entries)} models)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
