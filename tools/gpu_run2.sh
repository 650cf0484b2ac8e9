#!/usr/bin/env bash
# Second device call: kernel check, option variants, CUDA tests (fast math included), controller bench
# (default and fast math), and a closed-loop campaign on the cuda backend. Carry build/casadi_slim and
# build/gpu_bundle. Writes to $OUT.
set -u
export PYTHONPATH="$PWD:$PWD/build/casadi_slim" PYTHONUNBUFFERED=1 MMPPI_CACHE_DIR=/tmp/mmppi_cache MPLBACKEND=Agg
OUT=${OUT:-/tmp/out}
nvidia-smi --query-gpu=name --format=csv,noheader
echo "== gpu_check"; python3 -m codegen.gpu_check --spec build/gpu_bundle --repeats 200 --large 65536 \
  > "$OUT/gpu_check.json" 2> "$OUT/gpu_check.err"; echo "rc=$?"; grep -E 'worst_cost_rel|traj_err|median_ms|"ok"' "$OUT/gpu_check.json"
echo "== variants"; python3 tools/gpu_variants.py build/gpu_bundle 2>&1 | grep -E 'block": 128'
echo "== cuda tests"; python3 -m pytest -q -p no:cacheprovider tests/test_mmppi_cuda.py 2>&1 | tail -5
echo "== bench"; python3 -m scenarios.cli bench --backend cuda --backend c --controller all --repeats 50 --json \
  > "$OUT/bench.json" 2> "$OUT/bench.err"; echo "rc=$?"; grep -E '"name"|"median_ms"' "$OUT/bench.json"
python3 -m scenarios.cli bench --backend cuda --controller mmppi --fast-math --repeats 50 --json \
  > "$OUT/bench_fast.json" 2> "$OUT/bench_fast.err"; echo "rc=$?"; grep -E '"name"|"median_ms"' "$OUT/bench_fast.json"
echo "== campaign"; python3 -m scenarios.cli campaign --seeds 2 --backend cuda --out "$OUT/camp" > "$OUT/camp.log" 2>&1
echo "rc=$?"; tail -12 "$OUT/camp.log"; cp "$OUT/camp/results.md" "$OUT/results_cuda.md" 2>/dev/null
