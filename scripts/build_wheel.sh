#!/bin/bash
# Builds the release wheel and checks it (`make wheel`):
#
#   scripts/build_wheel.sh [OUT]            OUT: folder of the wheel (default dist/)
#
# One wheel for every CPython >= 3.10 (abi3) on x86-64 Linux with glibc >= 2.17
# (manylinux2014): maturin compiles the extension in release mode and links it with zig
# (`--zig`), whose C library headers target glibc 2.17, so the wheel does not depend on
# the glibc of the machine that built it. auditwheel then reads the wheel's ELF symbols
# and must find the wheel consistent with the tag it carries; a wheel that needs more
# (a newer glibc symbol, an external shared library) fails here, not on a user's machine.
#
# Needs maturin, ziglang and auditwheel (pip install maturin ziglang auditwheel).
set -euo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd)
OUT=${1:-$REPO/dist}
PY=${PYTHON:-python3}
POLICY=manylinux_2_17_x86_64
for mod in maturin ziglang auditwheel; do
  "$PY" -c "import $mod" 2>/dev/null || {
    echo "build_wheel.sh: $PY lacks $mod: pip install maturin ziglang auditwheel" >&2
    exit 2
  }
done
mkdir -p "$OUT"
rm -f "$OUT"/fresh-*.whl
cd "$REPO"
# the zig of the ziglang package (maturin's own lookup asks whichever python3 is on PATH)
CARGO_ZIGBUILD_ZIG_PATH=$("$PY" -c 'import os, ziglang; print(os.path.join(os.path.dirname(ziglang.__file__), "zig"))')
export CARGO_ZIGBUILD_ZIG_PATH
"$PY" -m maturin build --release --zig --compatibility manylinux2014 --out "$OUT"
wheel=$(ls "$OUT"/fresh-*.whl)
report=$("$PY" -m auditwheel show "$wheel")
echo "$report"
if ! tr -s ' \n' ' ' <<<"$report" | grep -qF "consistent with the following platform tag: \"$POLICY\""; then
  echo "build_wheel.sh: $wheel is not consistent with $POLICY (above)" >&2
  exit 1
fi
case $(basename "$wheel") in
  *-cp310-abi3-*"$POLICY"*.whl) ;;
  *) echo "build_wheel.sh: unexpected wheel tags: $(basename "$wheel")" >&2; exit 1 ;;
esac
echo "wheel: $wheel"
