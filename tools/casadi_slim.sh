#!/usr/bin/env bash
# A small CasADi (the Python module and its core library, no solver plugins, ~22 MB) for a GPU machine
# without network, where tools/gpu_check.sh needs CasADi to build the reference and the kernels.
#   usage: bash tools/casadi_slim.sh [DEST]   (default build/casadi_slim; then PYTHONPATH=DEST)
# CASADI_VERSION picks the release (default: the one installed in .venv, else 3.8.2); PYTHON_VERSION the
# target interpreter of the GPU machine (default 3.12).
set -euo pipefail
dest=${1:-build/casadi_slim}
ver=${CASADI_VERSION:-$(.venv/bin/python -c 'import casadi; print(casadi.__version__)' 2>/dev/null || echo 3.8.2)}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version "${PYTHON_VERSION:-3.12}" \
  --platform manylinux2014_x86_64 -d "$work" "casadi==$ver"
python3 -m zipfile -e "$work"/casadi-*.whl "$work/wheel"
rm -rf "$dest/casadi" && mkdir -p "$dest/casadi"
cp "$work"/wheel/casadi/*.py "$work"/wheel/casadi/_casadi.so "$work"/wheel/casadi/libcasadi.so.[0-9]* "$dest/casadi/"
echo "CasADi $ver in $dest/casadi ($(du -sh "$dest/casadi" | cut -f1)); run with PYTHONPATH=$dest"
