#!/bin/bash
# Trains a real target's models (docs/models.md: the recipe and where its runs stand; no
# real-target model is shipped yet) on the sets that scripts/make_model_data.sh makes,
# then exports, calibrates and measures them:
#
#   scripts/make_model_data.sh TARGET DATA          # the synthetic sets (once)
#   scripts/train_target_models.sh TARGET DATA RUNS [detectors|landmarks|ship|all]
#
#   RUNS/TARGET-{event,rgb}-detector     fresh train detector runs
#   RUNS/TARGET-{event,rgb}-landmarks    fresh train landmarks runs
#
# The two channels train side by side, one thread each (CHANNELS="rgb": one channel
# only; SEQUENTIAL=1: one after the
# other; CACHE_GB: decoded frames kept per run, default 4 for detectors and 8 for
# landmark nets; results do not depend on it); every run is checkpointed and
# continues where it stopped when the script is called again (--resume). `ship` exports
# the runs into python/fresh/default_models/ (scripts/ship_default_models.sh), fits the
# detectors' score calibration on the calibration sequences and measures everything on
# the held-out sets. INIT (default RUNS/init/, filled from the repository's history,
# below) holds the models the runs start from (--init, by file role; INIT= empty: from
# scratch). Needs the training environment (torch, onnx): PYTHON=/path/to/python.
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 TARGET DATA RUNS [detectors|landmarks|ship|all]" >&2; exit 2; }
TARGET=$1
DATA=$2
RUNS=$3
WHAT=${4:-all}
PY=${PYTHON:-python3}
REPO=$(cd "$(dirname "$0")/.." && pwd)
export PYTHONPATH=$REPO/python OMP_NUM_THREADS=1 RAYON_NUM_THREADS=1
mkdir -p "$RUNS/init"
INIT=${INIT-$RUNS/init}
# The shipped Satty models started from the convolution weights of the models shipped
# before them, trained for fresh-render's procedural Satty (their heads predicted other
# points): the files of commit INIT_REV, taken from the repository's history.
INIT_REV=${INIT_REV:-9379fa4}
if [ -n "$INIT" ] && [ "$INIT" = "$RUNS/init" ] && [ -z "$(ls -A "$RUNS/init")" ]; then
  for f in satty-event-detector satty-rgb-detector satty-event-landmarks satty-rgb-landmarks; do
    git -C "$REPO" show "$INIT_REV:python/fresh/default_models/$f.onnx" > "$RUNS/init/$f.onnx"
  done
fi

TRAIN_DET=("$DATA"/routine-close "$DATA"/random-31 "$DATA"/random-32 "$DATA"/random-35)
TRAIN_LM=("$DATA"/routine-close "$DATA"/random-31 "$DATA"/random-32)
VAL=("$DATA"/test-3000)

init_of() {  # the --init argument for channel $1, kind $2 (the file of the same role)
  local f
  [ -n "$INIT" ] || return 0
  f=$(ls "$INIT"/*-"$1"-"$2".onnx 2>/dev/null | head -1 || true)
  [ -n "$f" ] && echo "--init $f"
}

detectors() {
  for ch in ${CHANNELS:-event rgb}; do
    # shellcheck disable=SC2046
    "$PY" -m fresh.cli train detector --data "${TRAIN_DET[@]}" --val "${VAL[@]}" \
      --target "$TARGET" --channel "$ch" --out "$RUNS/$TARGET-$ch-detector" \
      --stages 160:0:400:0.0005 --batch 16 --seed 2 --antialias --precision fp32 --widths 8,16,24,32,48 \
      --cache-gb "${CACHE_GB:-4}" $(init_of "$ch" detector) --resume \
      > "$RUNS/$TARGET-$ch-detector.log" 2>&1 &
    [ -n "${SEQUENTIAL:-}" ] && wait
  done
  wait
}

# curriculum per channel: size:sigma:steps:peak_lr,... (LM_STAGES_EVENT, LM_STAGES_RGB).
# The event net fine-tunes the procedural Satty's event regressor at 256²; the RGB net
# starts from scratch with 128² crops and wide Gaussians (a step costs a quarter of a
# 256² one), then 256².
declare -A LM_STAGES=(
  [event]=${LM_STAGES_EVENT:-256:1.0:3000:0.0006}
  [rgb]=${LM_STAGES_RGB:-128:2:6000:0.002,256:1.0:3000:0.0006}
)

lm_run() {  # channel, then extra arguments
  local ch=$1
  shift
  # shellcheck disable=SC2046
  "$PY" -m fresh.cli train landmarks --data "${TRAIN_LM[@]}" --val "${VAL[@]}" \
    --target "$TARGET" --channel "$ch" --out "$RUNS/$TARGET-$ch-landmarks" \
    --stages "${LM_STAGES[$ch]}" --batch 16 --seed 51 --antialias --precision fp32 \
    --dropout-where stem --ema 0.999 --widths 16,32,48,64,96 --val-every 500 \
    --cache-gb "${CACHE_GB:-8}" --resume "$@" >> "$RUNS/$TARGET-$ch-landmarks.log" 2>&1
}

# LM_INIT_CHANNELS (default "event") start from their model in INIT, the others from
# scratch (docs/models.md): from the procedural Satty's weights the event net learnt the
# real Satty's landmarks and the RGB net did not (the landmarks are nearly alike under a
# quarter turn); from scratch the RGB net did, and the event net, at three times the
# steps, came out worse than from the fixture's weights.
landmarks() {
  for ch in ${CHANNELS:-event rgb}; do
    if [[ " ${LM_INIT_CHANNELS-event} " == *" $ch "* ]]; then
      # shellcheck disable=SC2046
      lm_run "$ch" $(init_of "$ch" landmarks) &
    else
      lm_run "$ch" &
    fi
    [ -n "${SEQUENTIAL:-}" ] && wait
  done
  wait
}

ship() {
  TARGET=$TARGET CKPT=${CKPT:-best.pt} PYTHON="$PY" bash "$REPO/scripts/ship_default_models.sh" "$RUNS" --calib "$DATA"/calib-3001/* -- \
    "$DATA"/test-4000/* "$DATA"/test-4001/*
}

case $WHAT in
  detectors) detectors ;;
  landmarks) landmarks ;;
  ship) ship ;;
  all) detectors; landmarks; ship ;;
  *) echo "unknown step $WHAT" >&2; exit 2 ;;
esac
