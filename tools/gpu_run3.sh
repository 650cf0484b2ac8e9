#!/usr/bin/env bash
# Third device call: closed-loop campaign on the cuda backend with the current weights. Carry build/casadi_slim.
set -u
export PYTHONPATH="$PWD:$PWD/build/casadi_slim" PYTHONUNBUFFERED=1 MMPPI_CACHE_DIR=/tmp/mmppi_cache MPLBACKEND=Agg
OUT=${OUT:-/tmp/out}
nvidia-smi --query-gpu=name --format=csv,noheader
python3 -m scenarios.cli campaign --seeds 3 --backend cuda --out "$OUT/camp" > "$OUT/camp.log" 2>&1
echo "rc=$?"; cat "$OUT/camp.log"
