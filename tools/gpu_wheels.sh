#!/usr/bin/env bash
# The Python packages tools/gpu_check.sh needs that the GPU machine's image lacks, downloaded here as
# wheels into .whl/ (carry it: ["build/casadi_slim", "build/gpu_bundle", ".whl"]). The device has no
# network and Python 3.12. Add .whl/ to .git/info/exclude so it never lands in a commit.
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d .whl \
  dask==2026.11.0 distributed==2026.11.0 tornado==6.6.2 tblib==3.2.2 zict==3.0.0 partd==1.4.2 locket==1.0.0 \
  daqp==0.11.0 pytorch-mppi==0.9.1 arm-pytorch-utilities==0.5.0 pytorch-seed
du -sh .whl
