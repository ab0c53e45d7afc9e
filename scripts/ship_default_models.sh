#!/bin/bash
# Exports the trained checkpoints into python/fresh/default_models/ (deterministic and MC
# landmark variants from the same weights, detectors), then measures them on held-out
# synthetic sequences and writes the numbers into their metadata and index.json.
#
#   scripts/ship_default_models.sh CKPT_ROOT [--calib CALIB_SEQ... --] HELDOUT_SEQ...
#
# With --calib, the exported detectors' scores are calibrated on those sequences first
# (scripts/calibrate_detectors.py, stored as fresh.score_calibration: a logistic model on
# the score and the box's event contrast for an event detector, Platt scaling for RGB).
# CKPT_ROOT holds <target>-<channel>-{detector,landmarks}/last.pt (fresh train --out).
# Needs the training environment (torch, onnx): PYTHON=/path/to/python. CKPT=best.pt
# (or stage0.pt) ships that checkpoint of each run instead of last.pt (when it exists).
set -euo pipefail
PY=${PYTHON:-python3}
ROOT=$1; shift
CALIB=()
if [ "${1:-}" = "--calib" ]; then
  shift
  while [ $# -gt 0 ] && [ "$1" != "--" ]; do CALIB+=("$1"); shift; done
  [ "${1:-}" = "--" ] && shift
fi
REPO=$(cd "$(dirname "$0")/.." && pwd)
OUT=$REPO/python/fresh/default_models
mkdir -p "$OUT"
export PYTHONPATH=$REPO/python OMP_NUM_THREADS=1
for run in "$ROOT"/*-detector "$ROOT"/*-landmarks; do
  ck="$run/${CKPT:-last.pt}"
  [ -f "$ck" ] || ck="$run/last.pt"
  [ -f "$ck" ] || continue
  name=$(basename "$run")
  "$PY" -m fresh.cli train export "$ck" "$OUT/$name.onnx"
  case $name in *-landmarks) "$PY" -m fresh.cli train export "$ck" "$OUT/$name-mc.onnx" --mc ;; esac
done
if [ ${#CALIB[@]} -gt 0 ]; then
  "$PY" "$REPO/scripts/calibrate_detectors.py" --models "$OUT" --target "${TARGET:-satty}" --seq "${CALIB[@]}" --write
fi
"$PY" "$REPO/scripts/eval_models.py" --models "$OUT" --target "${TARGET:-satty}" --seq "$@" --update-defaults --json "$OUT/accuracy-${TARGET:-satty}.json"
du -ch "$OUT"/*.onnx | tail -1
