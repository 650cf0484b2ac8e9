"""The hand-written CUDA kernels of mmppi/kernels compile to PTX for sm_90 (no GPU needed, nvcc is)."""

import shutil
import subprocess
from pathlib import Path

import pytest

KERNELS = sorted((Path(__file__).parents[1] / "mmppi" / "kernels").glob("*.cu"))
NVCC = shutil.which("nvcc")


@pytest.mark.skipif(NVCC is None, reason="nvcc not installed")
@pytest.mark.parametrize("real", ["float", "double"])
@pytest.mark.parametrize("path", KERNELS, ids=lambda p: p.name)
def test_kernel_compiles_to_ptx(path, real, tmp_path):
    src = tmp_path / path.name
    src.write_text(f"#define REAL {real}\n" + path.read_text())
    out = tmp_path / "k.ptx"
    proc = subprocess.run([NVCC, "-ptx", "-arch=sm_90", "-o", str(out), str(src)], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    assert ".entry" in out.read_text()
