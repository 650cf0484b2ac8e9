#!/usr/bin/env bash
# Second device call: CUDA tests (fast math included), fast-math controller bench, and a closed-loop
# campaign on the cuda backend. Carry build/casadi_slim. Writes to $OUT.
set -u
export PYTHONPATH="$PWD:$PWD/build/casadi_slim" PYTHONUNBUFFERED=1 MMPPI_CACHE_DIR=/tmp/mmppi_cache MPLBACKEND=Agg
OUT=${OUT:-/tmp/out}
nvidia-smi --query-gpu=name --format=csv,noheader
echo "== cuda tests"; python3 -m pytest -q -p no:cacheprovider tests/test_mmppi_cuda.py 2>&1 | tail -5
echo "== bench"; python3 -m scenarios.cli bench --backend cuda --controller mmppi --fast-math --repeats 50 --json \
  > "$OUT/bench_fast.json" 2> "$OUT/bench_fast.err"; echo "rc=$?"; grep -E '"name"|median_ms' "$OUT/bench_fast.json"
echo "== campaign"; python3 -m scenarios.cli campaign --seeds 2 --backend cuda --out "$OUT/camp" > "$OUT/camp.log" 2>&1
echo "rc=$?"; tail -12 "$OUT/camp.log"; cp "$OUT/camp/results.md" "$OUT/results_cuda.md" 2>/dev/null
