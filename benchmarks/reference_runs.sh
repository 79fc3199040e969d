#!/usr/bin/env bash
# Small synthetic sets and the locate/evaluate runs whose outputs benchmarks/compare_outputs.py
# compares between two versions of the code (a refactor must leave every result bit-identical).
# Every run starts from an empty cache (OUT/cache): nothing is replayed from an earlier version.
# usage: benchmarks/reference_runs.sh OUT [egoloc command...]
#   e.g. benchmarks/reference_runs.sh /tmp/after .venv/bin/egoloc
#        benchmarks/reference_runs.sh /tmp/before env PYTHONPATH=/tmp/ref .venv/bin/python -m egoloc
set -euo pipefail
OUT=$1; shift
EGOLOC=("$@")
[ ${#EGOLOC[@]} -gt 0 ] || EGOLOC=(egoloc)
TRIALS=${TRIALS:-2}
export EGOLOC_CACHE="$OUT/cache"
mkdir -p "$OUT/data"
run() { echo "+ egoloc $*" >&2; "${EGOLOC[@]}" "$@" >/dev/null; }
[ -d "$OUT/data/f30" ] || run synth "$OUT/data/f30" --clips 4 --fps 30 --seed 31 --size 160x120
[ -d "$OUT/data/f5" ] || run synth "$OUT/data/f5" --clips 4 --fps 5 --seed 31 --size 160x120
[ -d "$OUT/data/multi" ] || run synth "$OUT/data/multi" --clips 2 --interactions 3 --hand both --seed 32 --size 160x120
for set in f30 f5; do
  for vlm in heuristic sim; do
    for sampling in fast adaptive paper; do
      run evaluate "$OUT/data/$set" --out "$OUT/eval/$set-$vlm-$sampling" --vlm "$vlm" \
        --sampling "$sampling" --methods egoloc,egoloc-2d,tpivot,greedy --trials "$TRIALS" --seed 0
    done
  done
done
for vlm in heuristic sim; do
  run evaluate "$OUT/data/multi" --out "$OUT/eval/multi-$vlm-all" --vlm "$vlm" --interactions all \
    --methods egoloc,egoloc-long-published --trials "$TRIALS" --seed 0
done
# locate (the batch path: result.json, summary.csv) with each method and sampling
for m in egoloc egoloc-2d tpivot greedy; do
  for sampling in fast adaptive paper; do
    run locate "$OUT/data/f30" --out "$OUT/locate/f30-$m-$sampling" --vlm heuristic --method "$m" \
      --sampling "$sampling" --trials "$TRIALS" --no-report --quiet
  done
done
run locate "$OUT/data/multi" --out "$OUT/locate/multi-all" --vlm heuristic --interactions all --no-report --quiet
run locate "$OUT/data/multi" --out "$OUT/locate/multi-published" --vlm sim --method egoloc-long-published \
  --no-report --quiet
