"""GPU experiment (run on the device): cuda-float32 rollout timings of the bundle's kernel under NVRTC
option sets, block sizes and the fused or split kernels, with the cost error against the C float64
reference. Prints JSON."""

import json
import sys

import numpy as np

import codegen
import codegen.backend_cuda as bc
from codegen.bench import cuda_timing

root = sys.argv[1] if len(sys.argv) > 1 else "build/gpu_bundle"
data = dict(np.load(f"{root}/reference.npz"))
names = ("x0", "u_mean", "eps", "group", "p", "u_lo", "u_hi")
args = [data[n] for n in names]
out = []
for label, opts in [("ieee", bc.IEEE_NVRTC_OPTIONS),
                    ("ftz+approx-div-sqrt (default)", bc.NVRTC_OPTIONS),
                    ("fast-math", bc.IEEE_NVRTC_OPTIONS + bc.FAST_MATH_OPTIONS)]:
    bc.NVRTC_OPTIONS = opts
    for block, split in ((32, False), (64, False), (128, False), (None, True), (128, True)):
        ev = codegen.load_rollout(root, backend="cuda", dtype="float32", horizon=int(data["horizon"]),
                                  split=split)
        ev.block_threads = block
        cp = ev.cupy
        res = ev(*[cp.asarray(a) for a in args])
        cost = cp.asnumpy(res.cost).astype(float)
        rel = np.abs(cost - data["ref_cost"]) / np.maximum(np.abs(data["ref_cost"]), 1.0)
        t = cuda_timing(ev, args, 100, 5, "cuda-float32")
        out.append({"options": label, "block": block, "split": split, "median_ms": t["median_ms"],
                    "p99_ms": t["p99_ms"], "worst_cost_rel": float(rel.max()),
                    "frac_within_1e-3": float(np.mean(rel < 1e-3))})
        print(json.dumps(out[-1]), flush=True)
