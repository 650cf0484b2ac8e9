"""tools/gpu_report.py turns a gpu_check.sh run's files into the BENCHMARKS.md section, targets marked."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]


def _step(name, median, p99, samples=2600):
    return {"name": name, "samples": samples, "horizon": 50, "median_ms": median, "p99_ms": p99,
            "parts_median_ms": {"device": median * 0.9, "total": median}}


def test_the_report_names_the_card_and_marks_each_target(tmp_path):
    (tmp_path / "gpu.txt").write_text("name, driver_version\nNVIDIA H100 80GB HBM3, 580.1\n")
    ok = {"worst_cost_rel": 4.5e-6, "frac_cost_within_1e-3": 1.0, "traj_err": 2e-5, "ok": True}
    check = {"checks": {"cuda-float32": ok, "cuda-float32-split": ok},
             "timings": [{"name": "cuda-float32", "samples": 2600, "median_ms": 0.145, "p99_ms": 0.15},
                         {"name": "cuda-float32-split", "samples": 2600, "median_ms": 0.09, "p99_ms": 0.1}]}
    (tmp_path / "gpu_check.json").write_text(json.dumps(check))
    peer = {"name": "pytorch_mppi-cuda", "samples": 2600, "horizon": 50, "median_ms": 12.0, "p99_ms": 13.0,
            "ratio_to_mmppi": 40.0, "ours_mmppi": "mmppi-cuda-float32-graph-step"}
    bench = {"results": [_step("mmppi-cuda-float32-step", 2.9, 3.5),
                         _step("mmppi-cuda-float32-graph-step", 0.3, 0.35), peer]}
    (tmp_path / "bench.json").write_text(json.dumps(bench))
    (tmp_path / "bench_65536.json").write_text(json.dumps(
        {"results": [_step("mmppi-cuda-float32-graph-step", 1.2, 1.4, samples=65536)]}))
    tool = str(ROOT / "tools" / "gpu_report.py")
    out = subprocess.run([sys.executable, tool, str(tmp_path), "--commit", "abc1234"], capture_output=True,
                         text=True, check=True).stdout
    assert out.startswith("## NVIDIA H100 80GB HBM3 — commit abc1234")
    best = "mmppi-cuda-float32-graph-step"
    assert f"| full MMPPI step, K = 2600, median | {best} | 0.300 ms | 0.25 ms | **no** |" in out
    assert f"| full MMPPI step, K = 2600, p99 | {best} | 0.350 ms | 0.4 ms | yes |" in out
    assert f"| full MMPPI step, K = 65536, median | {best} | 1.200 ms | 1.5 ms | yes |" in out
    assert "| rollout, K = 2600, default precision | cuda-float32-split | 0.090 ms | 0.1 ms | yes |" in out
    assert f"| ratio to pytorch_mppi-cuda, mmppi | {best} | 40x | >= 20x | yes |" in out


def test_a_step_that_fell_back_is_never_timed_against_a_target(tmp_path):
    # a graph step that raised inside its capture falls back to braking at every step: fast, and wrong
    import tarfile

    (tmp_path / "gpu.txt").write_text("name\nNVIDIA H100 80GB HBM3\n")
    broken = {**_step("mmppi-cuda-float32-graph-step", 0.05, 0.06), "active_modes": 0,
              "error": "55 of 55 steps fell back: mmppi step failed"}
    rows = [_step("mmppi-cuda-float32-step", 2.9, 3.5), broken]
    packed = tmp_path / "pack"
    packed.mkdir()
    (packed / "bench.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))  # streamed rows
    with tarfile.open(tmp_path / "quick.tgz", "w:gz") as tar:
        tar.add(packed / "bench.jsonl", arcname="bench.jsonl")
    tool = str(ROOT / "tools" / "gpu_report.py")
    out = subprocess.run([sys.executable, tool, str(tmp_path), "--commit", "abc1234"], capture_output=True,
                         text=True, check=True).stdout
    eager = "mmppi-cuda-float32-step"
    assert f"| full MMPPI step, K = 2600, median | {eager} | 2.900 ms | 0.25 ms | **no** |" in out
    assert "* mmppi-cuda-float32-graph-step: 55 of 55 steps fell back" in out
    assert "Not measured (file missing or empty): gpu_check.json, bench_65536.json." in out


def test_a_bench_cut_short_is_read_from_its_streamed_rows_and_a_failed_kernel_meets_no_target(tmp_path):
    (tmp_path / "bench.json").write_text("")  # the shell made it; the bench was killed before printing
    (tmp_path / "bench.jsonl").write_text(json.dumps(_step("mmppi-cuda-float32-step", 2.9, 3.5)) + "\n")
    check = {"checks": {"cuda-float32-split": {"worst_cost_rel": 0.5, "frac_cost_within_1e-3": 0.2,
                                               "traj_err": 1.0, "ok": False}},
             "timings": [{"name": "cuda-float32-split", "samples": 2600, "median_ms": 0.05, "p99_ms": 0.06}],
             "errors": {}}
    (tmp_path / "gpu_check.json").write_text(json.dumps(check))
    tool = str(ROOT / "tools" / "gpu_report.py")
    out = subprocess.run([sys.executable, tool, str(tmp_path), "--commit", "abc1234"], capture_output=True,
                         text=True, check=True).stdout
    assert "| full MMPPI step, K = 2600, median | mmppi-cuda-float32-step | 2.900 ms |" in out
    assert "rollout, K = 2600" not in out  # the split kernel failed its check: its time is no result
