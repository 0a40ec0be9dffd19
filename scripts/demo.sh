#!/usr/bin/env bash
# The main job on the built-in default (no data needed): the catalog figures, one targeted
# corruption per modality, and a small curriculum dataset of Parquet shards that is then verified.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${VENV:-.venv}/bin
OUT=${OUT:-demo-out}
mkdir -p "$OUT"
"$BIN/corruptkit" catalog
"$BIN/corruptkit" render --catalog --seed 0 --out "$OUT/catalog"
"$BIN/corruptkit" render --mode frustum_occlusion --K 0.6 --seed 0 --out "$OUT/render"
"$BIN/corruptkit" render --mode camera/local_occlusion --K 30% --seed 1 --out "$OUT/render"
# same command again resumes (or no-ops on) a finished dataset, so the demo can be re-run
"$BIN/corruptkit" generate --source synthetic --split train --n 24 --phase 3 --seed 0 --rows-per-shard 16 --out "$OUT/shards/train"
"$BIN/corruptkit" generate --source synthetic --split eval --n 8 --seed 0 --rows-per-shard 16 --out "$OUT/shards/eval"
"$BIN/corruptkit" inspect "$OUT/shards/train"
"$BIN/corruptkit" verify "$OUT/shards/train"
echo "demo: figures in $OUT/catalog and $OUT/render, shards in $OUT/shards"
