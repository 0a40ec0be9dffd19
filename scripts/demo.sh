#!/usr/bin/env bash
# The main job on the built-in default: render the catalogs and one targeted corruption.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${VENV:-.venv}/bin
OUT=${OUT:-demo-out}
mkdir -p "$OUT"
"$BIN/corruptkit" catalog
"$BIN/corruptkit" render --catalog --out "$OUT/catalog"
"$BIN/corruptkit" render --mode camera/local_occlusion --K 0.3 --seed 1 --out "$OUT/render"
echo "demo: outputs in $OUT/"
