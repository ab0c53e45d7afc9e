#!/bin/bash
# Makes the synthetic sets that a target's shipped models are trained, selected and
# measured on (docs/models.md), with fixed `fresh synth` commands and seeds:
#
#   scripts/make_model_data.sh TARGET OUT [JOBS]        TARGET: satty, cassini or soho
#
#   OUT/routine-close/T-train-close            the paper's training routine, close, its first
#                                              9 of 18 sweeps (x = 0..160 deg; 3,240 frames)
#   OUT/random-3{1,2}/T-train-random-close     domain-randomised sets, close (2 x 1,800)
#   OUT/random-35/T-train-random-far           a domain-randomised set, far (1,800)
#   OUT/test-3000/T-1-close                    validation sequence (model selection)
#   OUT/calib-3001/T-{1,2,3,4}-{close,far}     detector score calibration
#   OUT/test-400{0,1}/T-{1,2,4}-{close,far}    held-out set (scripts/eval_models.py)
#
# JOBS `fresh synth` calls run at once (default: the cores), one renderer thread each.
# Each call that finishes is listed in OUT/made.txt and not made again, so an
# interrupted run continues where it stopped (the call it was in is made again, from
# the start). Needs fresh installed (pip install .), or PYTHON with PYTHONPATH set.
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: $0 TARGET OUT [JOBS]" >&2; exit 2; }
TARGET=$1
OUT=$2
JOBS=${3:-$(nproc)}
PY=${PYTHON:-python3}
mkdir -p "$OUT"
export RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 OUT PY

touch "$OUT/made.txt"

# one line per `fresh synth` call: its output folder, then its arguments
{
  echo "routine-close --target $TARGET --kind train --distance close --seed 11 --frames 3240"
  for s in 31 32; do
    echo "random-$s --target $TARGET --kind train --motion random --distance close --seed $s"
  done
  echo "random-35 --target $TARGET --kind train --motion random --distance far --seed 35"
  echo "test-3000 --target $TARGET --kind test --trajectory 1 --distance close --seed 3000"
  echo "calib-3001 --target $TARGET --kind test --trajectory all --distance all --seed 3001"
  for s in 4000 4001; do
    for t in 1 2 4; do
      for d in close far; do
        echo "test-$s --target $TARGET --kind test --trajectory $t --distance $d --seed $s"
      done
    done
  done
} | xargs -P "$JOBS" -L 1 bash -c '
  call="$0 $*"
  if grep -qxF -- "$call" "$OUT/made.txt"; then echo "kept: $call"; exit 0; fi
  "$PY" -m fresh.cli synth --no-progress --out "$OUT/$0" "$@" && echo "$call" >> "$OUT/made.txt"
'
