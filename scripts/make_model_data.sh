#!/bin/bash
# Makes the synthetic sets that the shipped satty models were trained, selected and
# measured on (docs/models.md), with the same `fresh synth` commands and seeds:
#
#   scripts/make_model_data.sh OUT [JOBS]
#
#   OUT/full/satty-train-close                  training routine, close (6,480 frames)
#   OUT/full-far/satty-train-far                training routine, far (detectors)
#   OUT/tumble-2{1..5}/satty-train-tumble-close tumbling training sets (5 x 3,600)
#   OUT/test-3000/satty-1-close                 validation sequence (model selection)
#   OUT/test-400{0,1}/satty-{1,2,4}-{close,far} held-out set (scripts/eval_models.py)
#   OUT/routine-400{0,1}/satty-*                held-out set under the routine's light
#
# JOBS `fresh synth` calls run at once (default: the cores), one renderer thread each.
# Each call that finishes is listed in OUT/made.txt and not made again, so an
# interrupted run continues where it stopped (the call it was in is made again, from
# the start). About 30 core-minutes in all on a 2-core AVX-512 Xeon. Needs fresh
# installed (pip install .), or PYTHON with PYTHONPATH set.
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: $0 OUT [JOBS]" >&2; exit 2; }
OUT=$1
JOBS=${2:-$(nproc)}
PY=${PYTHON:-python3}
mkdir -p "$OUT"
export RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 OUT PY

touch "$OUT/made.txt"

# one line per `fresh synth` call: its output folder, then its arguments
{
  echo "full --kind train --distance close --seed 11"
  echo "full-far --kind train --distance far --seed 12"
  for s in 21 22 23 24 25; do
    echo "tumble-$s --kind train --motion tumble --distance close --seed $s"
  done
  echo "test-3000 --kind test --trajectory 1 --distance close --seed 3000"
  for s in 4000 4001; do
    for t in 1 2 4; do
      for d in close far; do
        echo "test-$s --kind test --trajectory $t --distance $d --seed $s"
      done
    done
    echo "routine-$s --kind test --lighting routine --trajectory all --distance all --seed $s"
  done
} | xargs -P "$JOBS" -L 1 bash -c '
  call="$0 $*"
  if grep -qxF -- "$call" "$OUT/made.txt"; then echo "kept: $call"; exit 0; fi
  "$PY" -m fresh.cli synth --no-progress --out "$OUT/$0" "$@" && echo "$call" >> "$OUT/made.txt"
'
