#!/usr/bin/env bash
# Everything that needs a GPU, in one device call: kernel correctness vs the C float64 reference,
# CUDA tests, rollout and controller timings. Run on the device machine from the repo root with
# build/gpu_bundle (python -m mmppi.bench --gpu-bundle build/gpu_bundle) and build/casadi_slim
# (../shared/tools/casadi-slim build/casadi_slim) carried. Writes to $OUT.
set -u
export PYTHONPATH="$PWD:$PWD/build/casadi_slim" PYTHONUNBUFFERED=1 MMPPI_CACHE_DIR=/tmp/mmppi_cache
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import cupy, numpy, scipy; print('cupy', cupy.__version__, 'numpy', numpy.__version__)"
echo "== gpu_check"; python3 -m codegen.gpu_check --spec build/gpu_bundle --repeats 200 --large 65536 \
  > "$OUT/gpu_check.json" 2> "$OUT/gpu_check.err"; echo "rc=$?"; tail -c 3000 "$OUT/gpu_check.json"
echo "== cuda tests"; python3 -m pytest -q -p no:cacheprovider tests/test_codegen_cuda.py tests/test_mmppi_cuda.py \
  2>&1 | tee "$OUT/pytest_cuda.txt" | tail -25
echo "== bench"; python3 -m scenarios.cli bench --backend cuda --backend c --controller all --repeats 50 --json \
  > "$OUT/bench.json" 2> "$OUT/bench.err"; echo "rc=$?"; tail -c 2500 "$OUT/bench.json"; tail -5 "$OUT/bench.err"
echo "== variants"; python3 tools/gpu_variants.py build/gpu_bundle > "$OUT/variants.jsonl" 2> "$OUT/variants.err"; echo "rc=$?"
cat "$OUT/variants.jsonl"; tail -3 "$OUT/variants.err"
