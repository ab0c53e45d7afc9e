#!/usr/bin/env bash
# Runs every decoder fuzz target of fuzz/ for a few seconds; exits non-zero on a crash.
#   FUZZ_SECONDS=5 (per target), FUZZ_TARGETS="evt3 evt2 ..." to choose.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_PER_TARGET="${FUZZ_SECONDS:-5}"
TARGETS="${FUZZ_TARGETS:-evt3 evt2 dat aedat4 csv npy npz}"

if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi

if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
    FUZZ=(cargo +nightly fuzz)
    EXTRA=()
else
    # libFuzzer needs nightly flags; stable accepts them with RUSTC_BOOTSTRAP, without ASan.
    export RUSTC_BOOTSTRAP=1
    FUZZ=(cargo fuzz)
    EXTRA=(--sanitizer none)
fi

# One build of all targets (quick: no debug assertions beyond the defaults, 2 jobs).
CARGO_BUILD_JOBS="${FUZZ_JOBS:-2}" "${FUZZ[@]}" build "${EXTRA[@]}"

status=0
for t in $TARGETS; do
    echo "== fuzzing $t for ${SECONDS_PER_TARGET}s"
    mkdir -p "fuzz/corpus/$t"
    # Seed an empty corpus with the heads of the real recordings, when they are there.
    if [ -z "$(ls -A "fuzz/corpus/$t")" ] && [ -d ../shared/data/events ]; then
        case $t in
            evt3) seeds=(../shared/data/events/evt3_*.raw) ;;
            evt2) seeds=(../shared/data/events/evt2_*.raw) ;;
            dat) seeds=(../shared/data/events/*.dat) ;;
            aedat4) seeds=(../shared/data/events/*.aedat4) ;;
            *) seeds=() ;;
        esac
        for s in "${seeds[@]}"; do head -c 16384 "$s" > "fuzz/corpus/$t/seed-$(basename "$s")"; done
    fi
    if ! "${FUZZ[@]}" run "${EXTRA[@]}" "$t" "fuzz/corpus/$t" -- \
        -max_total_time="$SECONDS_PER_TARGET" -rss_limit_mb=2048 -max_len=65536 -timeout=10; then
        echo "!! fuzz target $t failed (crash artefacts under fuzz/artifacts/$t)" >&2
        status=1
    fi
done
exit $status
