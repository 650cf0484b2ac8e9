"""One sampling-controller step on the GPU as one CUDA graph: one upload, one replay, one download.

`RolloutWorkspace.evaluate` on cuda with `graph=True` (`MPPISettings.cuda_graph`) runs here. The host has
staged the step (`load`: state, mode means, p) and the sampler's random words; then

1. one host-to-device copy of the staging buffer (pinned memory, asynchronous on a private stream);
2. one replay of a graph captured from these launches on fixed buffers (`mmppi/kernels/step.cu` and the
   kernels of `mmppi.sampling`, `mmppi.weights` and the rollout):
   parameter rows <- p outside each row's weight block; Sobol or pseudo-random perturbations from the staged
   words; the unperturbed first sample of each block; the rollout of all K samples; the temperature
   (the "spread" rule's radix select); every block's rho, eta, ESS and weighted mean; the shares a_m and
   the combination sum_m a_m ubar_m, written with the block means into the re-roll slots; the plot samples'
   applied inputs; the noise-free re-roll of [combination, means] under the nominal and the safety
   weights and of the plot samples;
3. one device-to-host copy of everything the host decides on (`StepEval`).

No host synchronisation happens between 1 and 3: every per-step scalar (lambda, the seeds) lives in device
memory, so the replayed launches never need new arguments. A graph is captured per sample split (which
modes are active and how many samples each has): two for MMPPI, one for MPPI. The first step of a split
runs the launches eagerly (that compiles and loads every kernel) and captures them for the next steps.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from codegen.arrays import RolloutResult
from mmppi.plan import ModeStats, StepEval
from model.vehicle import NU, NX

_KERNELS = Path(__file__).with_name("kernels")
_STEP_KERNELS = ("fill_rows", "zero_columns", "gather_columns", "temperature_spread", "shares_blend")


class DeviceStep:
    """The captured-graph step of one `RolloutWorkspace` on cuda (module docstring)."""

    def __init__(self, ws: Any) -> None:
        from codegen.backend_cuda import load_module

        self.ws, self.cp = ws, ws.xp
        real = "float" if ws.dtype == "float32" else "double"
        source = f"#define REAL {real}\n" + (_KERNELS / "step.cu").read_text()
        self.k = dict(zip(_STEP_KERNELS, load_module(source, _STEP_KERNELS, f"mmppi_step_{ws.dtype}"),
                          strict=True))
        weigher = ws._weigher  # the workspace's GpuModeWeights: the same loaded weights module
        self.k["mode_weights_at"], self.k["weighted_means"] = weigher.weights_at, weigher.weighted_means
        self.stream = self.cp.cuda.Stream(non_blocking=True)
        self._graphs: dict[tuple, dict[str, Any]] = {}

    # --- building one split's buffers and graph ------------------------------------------------------
    def _buffers(self, names: tuple[str, ...], counts: tuple[int, ...], rule: Any) -> dict[str, Any]:
        import cupyx

        cp, ws = self.cp, self.ws
        split = ws._split_cache(names, counts)
        M, T, K, S = len(names), ws.T, ws.K, ws.S
        D = T * NU
        if M + 1 > S:
            raise ValueError(f"{M} modes need {M + 1} re-roll slots per role, the workspace has {S}")
        n_plot = len(split["plot_blocks"])
        n_cols = 2 * (M + 1) + n_plot
        sizes = {"lam": 1, "rho": M, "ess": M, "eta": M, "shares": M, "means": M * D, "blend": D,
                 "cost": n_cols, "traj": (T + 1) * NX * n_cols}
        total = sum(sizes.values())
        dl = cp.zeros(total, dtype=ws.dtype)
        host = cupyx.empty_pinned((total,), dtype=ws.dtype)
        dev, hv, at = {}, {}, 0
        for name, n in sizes.items():
            dev[name], hv[name] = dl[at:at + n], host[at:at + n]
            at += n
        if rule.rule == "fixed":
            dev["lam"].fill(rule.value)  # written once; no kernel touches it
        elif rule.rule != "spread":
            raise ValueError(f"temperature rule {rule.rule!r} has no device version")
        r_group = np.concatenate([np.arange(M + 1), S + np.arange(M + 1), np.full(n_plot, 2 * S)])
        return {
            "split": split, "M": M, "D": D, "n_plot": n_plot, "n_cols": n_cols, "dl": dl, "host": host,
            "dev": dev, "hv": hv, "w": cp.empty(K, dtype=ws.dtype),
            "start": cp.asarray(split["starts"].astype(np.int32)),
            "r_eps": cp.zeros((T, NU, n_cols), dtype=ws.dtype),
            "r_group": cp.asarray(r_group.astype(np.int32)),
            "r_out": RolloutResult(dev["cost"], None, dev["traj"].reshape(T + 1, NX, n_cols)),
        }

    def _launch(self, b: dict[str, Any], counts: tuple[int, ...], zero_noise: bool, rule: Any) -> None:
        """The step's launches on the current stream: fixed buffers, fixed arguments, no host transfer."""
        ws, k = self.ws, self.k
        i32, f32 = np.int32, np.float32
        M, D, K, n_p = b["M"], b["D"], ws.K, ws.layout.size
        w0, w1 = ws._w.start, ws._w.stop
        for rows in (ws.p_rows, ws.r_p_rows):
            k["fill_rows"]((-(-n_p // 256), rows.shape[0]), (256,),
                           (ws._p_dev, rows, i32(n_p), i32(w0), i32(w1)))
        ws.sampler.launch(list(counts), ws.eps, ws.words)
        if zero_noise:
            k["zero_columns"]((M,), (128,), (ws.eps, i32(D), i32(K), b["split"]["first"]))
        res = ws.ev(ws.x, ws.means, ws.eps, b["split"]["group"], ws.p_rows, ws.u_lo, ws.u_hi, want_u=True,
                    out=ws.out)
        dev, u_flat = b["dev"], res.u_used.reshape(D, K)
        if rule.rule == "spread":
            k["temperature_spread"]((1,), (256,), (res.cost, i32(K), i32(rule.n_elite(K)), f32(rule.value),
                                                   f32(rule.scale), dev["lam"]))
        k["mode_weights_at"]((M,), (256,), (res.cost, b["start"], dev["lam"], b["w"], dev["rho"], dev["ess"],
                                            dev["eta"]))
        k["weighted_means"]((M, D), (256,), (u_flat, i32(K), b["start"], b["w"], dev["means"]))
        k["shares_blend"]((1,), (128,), (dev["rho"], dev["eta"], dev["lam"], dev["means"], i32(M), i32(D),
                                         i32(ws.S), dev["shares"], dev["blend"], ws.r_means))
        if b["n_plot"]:
            k["gather_columns"]((b["n_plot"],), (128,), (u_flat, i32(K), b["split"]["plot"], b["r_eps"],
                                                         i32(b["n_cols"]), i32(2 * (M + 1)), i32(D)))
        ws.ev(ws.x, ws.r_means, b["r_eps"], b["r_group"], ws.r_p_rows, ws.u_lo, ws.u_hi, want_traj=True,
              out=b["r_out"])

    # --- one step ------------------------------------------------------------------------------------
    def evaluate(self, names: tuple[str, ...], counts: tuple[int, ...], zero_noise: bool, rule: Any,
                 timings: dict[str, float]) -> StepEval:
        ws, stream = self.ws, self.stream
        t = time.perf_counter()
        key = (names, counts, bool(zero_noise), rule)
        ws._words_h[: len(counts)] = ws.sampler.draw(list(counts))
        ws._stage.set(ws._stage_h, stream=stream)
        ws._dirty = False
        with stream:
            if key not in self._graphs:
                b = self._buffers(names, counts, rule)
                self._launch(b, counts, zero_noise, rule)  # this step, eagerly; loads every kernel
                stream.synchronize()
                stream.begin_capture()
                self._launch(b, counts, zero_noise, rule)
                b["graph"] = stream.end_capture()
                self._graphs[key] = b
            else:
                b = self._graphs[key]
                b["graph"].launch(stream=stream)
            b["dl"].get(stream=stream, out=b["host"])
        stream.synchronize()
        timings["device"] = 1e3 * (time.perf_counter() - t)
        return self._unpack(b, names, counts)

    def _unpack(self, b: dict[str, Any], names: tuple[str, ...], counts: tuple[int, ...]) -> StepEval:
        """The downloaded buffer as a `StepEval` (float64 host arrays, the ok blocks only)."""
        T, M = self.ws.T, b["M"]
        hv = {name: np.asarray(v, dtype=float) for name, v in b["hv"].items()}
        means = hv["means"].reshape(M, T, NU)
        with np.errstate(divide="ignore"):
            log_eta = np.log(hv["eta"])
        stats: list[ModeStats | None] = []
        for i, (name, sl) in enumerate(zip(names, b["split"]["slices"], strict=True)):
            finite = np.isfinite(hv["rho"][i])
            stats.append(ModeStats(name, sl, float(hv["rho"][i]), float(log_eta[i]), float(hv["ess"][i]),
                                   means[i].copy()) if finite else None)
        ok = [i for i, st in enumerate(stats) if st is not None]
        traj = np.moveaxis(hv["traj"].reshape(T + 1, NX, b["n_cols"]), 2, 0)
        rows = [0, *(1 + np.array(ok, dtype=int))]  # the combination, then the ok blocks' means
        shares = hv["shares"][ok]
        seqs = np.concatenate([hv["blend"].reshape(1, T, NU), means[ok]])
        cost = hv["cost"]
        return StepEval(stats, ok, float(hv["lam"][0]), shares / shares.sum() if len(ok) else shares,
                        seqs if ok else seqs[:0], cost[rows] if ok else cost[:0],
                        cost[[M + 1 + r for r in rows]] if ok else cost[:0],
                        traj[rows] if ok else traj[:0], traj[2 * (M + 1):].copy(),
                        b["split"]["plot_blocks"])
