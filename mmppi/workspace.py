"""`RolloutWorkspace`: the persistent buffers of one sampling controller, on its evaluator's device.

It is the one place that knows numpy from CuPy. Everything a control step needs is allocated once, at
construction:

* a staging buffer `[x | mode means (M, T, nu) | p | random words]` (pinned on the host, one upload per step
  on the GPU; on the CPU it *is* the evaluator's input). The random words are the sampler's per-block
  digital shifts (Sobol) or seeds (pseudo-random), drawn on the host so that CPU and GPU runs of one seed
  draw the same ones;
* the sample parameter rows (M, np), one per mode, whose weight blocks (each mode's cost variant) are
  written once -- a step writes only the rest of `p` (obstacles, path, reference speed);
* the perturbations eps (T, nu, K), the rollout outputs, the group (mode) index of every sample and the
  plot-sample indices, cached per sample split;
* the re-roll buffers: `2 S + 1` mean slots and parameter rows -- S slots under the nominal weights,
  S under the safety weights and one for the plot samples -- so a re-roll uploads only its sequences.

A step is `load(x, p, means)` and `evaluate(...)`: sampling, one rollout of all K samples, the temperature,
every mode's weights and share, the combination sum_m a_m ubar_m, and noise-free re-rolls of the
combination, of every mode mean and of the plot samples (`StepEval`). On the c and casadi backends and on
cuda without a graph this is `sample_and_weigh` + `mode_shares` + `reroll`; on cuda with `graph=True` it
is one upload, one replay of a captured CUDA graph of the whole step and one download
(`mmppi.device_step`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mmppi.plan import ModeStats, StepEval
from mmppi.weights import CpuModeWeights, GpuModeWeights, block_stats, mode_shares
from model.layout import ParamLayout
from model.vehicle import NU, NX


class RolloutWorkspace:
    """Buffers and the sample / weigh / re-roll calls of one controller (module docstring).

    Args:
        ev: the rollout evaluator (`codegen.RolloutEvaluator`); its backend decides numpy or CuPy.
        sampler: fills eps (`mmppi.sampling`).
        layout: the parameter layout of `p`.
        mode_weights: weight vector of each mode's cost variant, in sample-block order (mode index = order).
        role_weights: weight vectors of the re-roll roles, `{"nominal": ..., "safety": ...}`.
        samples: K; horizon: T.
        u_lo, u_hi: (nu,) input bounds [steer rate rad/s, jerk m/s^3].
        plot_rollouts: sampled rollouts per mode kept for figures.
        reroll_slots: S, the most sequences re-rolled per role in one call.
        graph: cuda only: `evaluate` replays a captured CUDA graph of the whole step (`mmppi.device_step`).
    """

    def __init__(
        self,
        ev: Any,
        sampler: Any,
        layout: ParamLayout,
        mode_weights: dict[str, np.ndarray],
        role_weights: dict[str, np.ndarray],
        samples: int,
        horizon: int,
        u_lo: np.ndarray,
        u_hi: np.ndarray,
        plot_rollouts: int = 16,
        reroll_slots: int = 5,
        graph: bool = False,
    ) -> None:
        from codegen import RolloutEvaluator

        if not isinstance(ev, RolloutEvaluator):
            raise TypeError(
                f"evaluator {type(ev).__name__} is not a codegen.RolloutEvaluator: it needs "
                "backend, dtype, horizon, nx, nu, np, alloc() and __call__ "
                "(codegen/evaluator.py)"
            )
        self.ev, self.sampler, self.layout = ev, sampler, layout
        self.backend, self.dtype = ev.backend, ev.dtype
        self.xp = np
        if self.backend == "cuda":
            import cupy as cp

            self.xp = cp
        xp, dt = self.xp, self.dtype
        self.modes = tuple(mode_weights)
        self.roles = tuple(role_weights)
        self.K, self.T = int(samples), int(horizon)
        self.plot_rollouts, self.S = int(plot_rollouts), int(reroll_slots)
        n_p, M = layout.size, len(self.modes)
        self._w = layout.slice("weights")
        # staging: [x | means | p | words] bytes on the host (pinned on cuda) and its device copy (the same
        # array on the CPU); every part 8-byte aligned
        item, words = np.dtype(dt).itemsize, M * sampler.words_per_block
        parts = {"x": NX * item, "means": M * self.T * NU * item, "p": n_p * item, "words": words * 4}
        offsets, size = {}, 0
        for name, nbytes in parts.items():
            offsets[name] = size
            size += -(-nbytes // 8) * 8
        if xp is np:
            self._stage_h = self._stage = np.zeros(size, dtype=np.uint8)
        else:
            import cupyx

            self._stage_h = cupyx.empty_pinned((size,), dtype=np.uint8)
            self._stage_h[:] = 0
            self._stage = xp.zeros(size, dtype=np.uint8)

        def views(buf: Any) -> list[Any]:
            def part(name: str, dtype: Any) -> Any:
                return buf[offsets[name]:offsets[name] + parts[name]].view(dtype)

            return [part("x", dt), part("means", dt).reshape(M, self.T, NU), part("p", dt),
                    part("words", np.uint32).reshape(M, sampler.words_per_block)]

        self._x_h, self._means_h, self._p_h, self._words_h = views(self._stage_h)
        self.x, self.means, self._p_dev, self.words = views(self._stage)
        self._dirty = False  # cuda: the host stage holds a step the device has not seen yet
        self.p_rows = self._rows([mode_weights[m] for m in self.modes])
        roles = [role_weights[r] for r in self.roles for _ in range(self.S)]
        self.r_p_rows = self._rows(roles + [role_weights[self.roles[0]]])  # last row: the plot samples
        self.r_means = xp.zeros((len(self.roles) * self.S + 1, self.T, NU), dtype=dt)
        self._r_means_h = self.r_means if xp is np else np.zeros(self.r_means.shape, dtype=dt)
        self.u_lo, self.u_hi = xp.asarray(np.asarray(u_lo, dt)), xp.asarray(np.asarray(u_hi, dt))
        self.eps = sampler.empty(self.K)
        self.out = ev.alloc(self.K, want_u=True)
        self._r_buffers: dict[int, tuple[Any, Any]] = {}  # per column count: (eps, outputs) of a re-roll
        self._split: dict[tuple, dict[str, Any]] = {}
        self._weigher: Any = None
        if self.backend == "cuda":
            self._weigher = GpuModeWeights(dt)
        elif self.backend == "c":
            self._weigher = CpuModeWeights(dt)
        if graph and self.backend != "cuda":
            raise ValueError(f"graph=True needs the cuda backend, not {self.backend!r}")
        self._device: Any = None
        if graph:
            from mmppi.device_step import DeviceStep

            self._device = DeviceStep(self)

    def _rows(self, weight_vectors: Sequence[np.ndarray]) -> Any:
        rows = np.zeros((len(weight_vectors), self.layout.size), dtype=self.dtype)
        rows[:, self._w] = np.asarray(weight_vectors, dtype=float)
        return self.xp.asarray(rows)

    def set_mode_weights(self, name: str, weights: np.ndarray) -> None:
        """Replace mode `name`'s cost variant (its row's weight block) from the next evaluation on; on the GPU
        a small upload, so call it only when the variant changes."""
        row = np.asarray(weights, dtype=self.dtype)
        if self.xp is np:
            self.p_rows[self.modes.index(name), self._w] = row
            return
        self.p_rows[self.modes.index(name), self._w] = self.xp.asarray(row)
        # the graph step replays on its own non-blocking stream, which does not wait for this (the current)
        # one: finish the write before any later launch can read the row
        self.xp.cuda.get_current_stream().synchronize()

    # --- per step -------------------------------------------------------------------------------------
    def load(self, x: np.ndarray, p: np.ndarray, means: dict[str, np.ndarray]) -> None:
        """Stage this step's state (nx,), nominal parameter vector (np,) and the active modes' means
        {mode: (T, nu)}; on the GPU one host-to-device copy, which the graph step defers to `evaluate`
        (there it also carries the random words). The weight block of `p` is ignored (each row keeps its
        mode's)."""
        self._x_h[:] = x
        for name, u in means.items():
            self._means_h[self.modes.index(name)] = u
        self._p_h[:] = p
        if self.xp is np:
            self._fill_rows()
        else:
            self._dirty = True
            if self._device is None:
                self._sync()

    def _fill_rows(self) -> None:
        """Every parameter row gets the staged `p` outside its own weight block."""
        w, pd = self._w, self._p_dev
        for rows in (self.p_rows, self.r_p_rows):
            rows[:, : w.start] = pd[: w.start]
            rows[:, w.stop :] = pd[w.stop :]

    def _sync(self) -> None:
        """cuda, eager path: upload the staged step (if not yet) and fill the parameter rows."""
        if self._dirty:
            self._stage.set(self._stage_h)
            self._fill_rows()
            self._dirty = False

    def _split_cache(self, names: tuple[str, ...], counts: tuple[int, ...]) -> dict[str, Any]:
        """Group index, block starts and plot-sample columns of one sample split (built once)."""
        key = (names, counts)
        if key not in self._split:
            xp = self.xp
            starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
            idx, blocks = [], []
            for b, n in enumerate(counts):
                k = min(self.plot_rollouts, n)
                idx.append(starts[b] + np.linspace(0, n - 1, k).astype(int) if k else np.zeros(0, int))
                blocks.append(np.full(k, b))
            self._split[key] = {
                "group": xp.asarray(np.repeat([self.modes.index(m) for m in names], counts).astype(np.int32)),
                "starts": starts,
                "first": xp.asarray(starts[:-1].astype(np.int64)),
                "slices": [slice(int(s), int(e)) for s, e in zip(starts[:-1], starts[1:], strict=True)],
                "plot": xp.asarray(np.concatenate(idx).astype(np.int64)),
                "plot_blocks": np.concatenate(blocks),
            }
        return self._split[key]

    def sample_and_weigh(
        self,
        names: Sequence[str],
        counts: Sequence[int],
        zero_noise: bool,
        temperature: Callable[[Any], float],
        timings: dict[str, float] | None = None,
    ) -> tuple[list[ModeStats | None], float]:
        """Perturb every active mode's block around its mean, roll all K samples out in one call (each
        under its own mode's row), and weigh them: (per block its `ModeStats`, None when no cost is finite;
        lambda). `zero_noise`: the first sample of each block is its unperturbed mean."""
        self._sync()
        timings = {} if timings is None else timings
        names, counts = tuple(names), tuple(int(c) for c in counts)
        split = self._split_cache(names, counts)
        t = time.perf_counter()
        eps = self.sampler.sample(list(counts), out=self.eps)
        if zero_noise:
            eps[:, :, split["first"]] = 0
        timings["sample"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        res = self.ev(
            self.x,
            self.means,
            eps,
            split["group"],
            self.p_rows,
            self.u_lo,
            self.u_hi,
            want_u=True,
            out=self.out,
        )
        if self.xp is not np:
            self.xp.cuda.get_current_stream().synchronize()
        timings["rollout"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        lam = temperature(res.cost)
        u_flat = res.u_used.reshape(self.T * NU, self.K)
        stats: list[ModeStats | None] = []
        if self._weigher is not None:
            _, rho, log_eta, ess, means = self._weigher(res.cost, list(counts), lam, u_flat)
            means = means.copy()  # the weigher's buffers are reused by the next step
            for i, (name, sl) in enumerate(zip(names, split["slices"], strict=True)):
                stats.append(
                    ModeStats(
                        name,
                        sl,
                        float(rho[i]),
                        float(log_eta[i]),
                        float(ess[i]),
                        means[i].reshape(self.T, NU),
                    )
                    if np.isfinite(rho[i])
                    else None
                )
        else:  # casadi backend: numpy only, no compiler needed
            for name, sl in zip(names, split["slices"], strict=True):
                st = block_stats(res.cost[sl], lam)
                mean = None if st is None else (u_flat[:, sl] @ st[0]).reshape(self.T, NU)
                stats.append(None if st is None else ModeStats(name, sl, st[1], st[2], st[3], mean))
        timings["weights"] = 1e3 * (time.perf_counter() - t)
        return stats, lam

    def plot_samples(self, names: Sequence[str], counts: Sequence[int]) -> tuple[Any, np.ndarray]:
        """(applied inputs (T, nu, n) of the last rollout's plot samples, each one's block index)."""
        split = self._split_cache(tuple(names), tuple(int(c) for c in counts))
        return self.out.u_used[:, :, split["plot"]], split["plot_blocks"]

    def reroll(
        self, seqs: np.ndarray, roles: Sequence[str], plot_u: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free rollouts of `seqs` (n, T, nu), sequence i under role roles[i]'s weights, and of the
        plot samples' applied inputs (T, nu, n_plot) under the first role's.

        Returns (costs (n,), trajectories (n, T+1, nx), plot trajectories (n_plot, T+1, nx)) on the host.
        """
        self._sync()
        xp, S = self.xp, self.S
        seqs = np.asarray(seqs, dtype=float).reshape(-1, self.T, NU)
        n, n_plot = len(seqs), 0 if plot_u is None else int(plot_u.shape[2])
        slots, used = np.empty(n, dtype=np.int32), dict.fromkeys(self.roles, 0)
        for i, role in enumerate(roles):
            if used[role] >= S:
                raise ValueError(f"more than {S} sequences under role {role!r} in one re-roll")
            slots[i] = self.roles.index(role) * S + used[role]
            used[role] += 1
        self._r_means_h[slots] = seqs  # the other slots are not referenced by this call's groups
        if xp is not np:
            self.r_means.set(self._r_means_h)
        cols = n + n_plot
        if cols not in self._r_buffers:
            self._r_buffers[cols] = (
                xp.zeros((self.T, NU, cols), dtype=self.dtype),
                self.ev.alloc(cols, want_traj=True),
            )
        eps, out = self._r_buffers[cols]
        eps[:, :, :n] = 0
        if n_plot:
            eps[:, :, n:] = plot_u
        group = np.concatenate([slots, np.full(n_plot, len(self.roles) * S, dtype=np.int32)])
        res = self.ev(
            self.x,
            self.r_means,
            eps,
            xp.asarray(group),
            self.r_p_rows,
            self.u_lo,
            self.u_hi,
            want_traj=True,
            out=out,
        )
        cost = to_host(res.cost).astype(float)
        traj = np.moveaxis(to_host(res.traj).astype(float), 2, 0)  # (n + n_plot, T+1, nx)
        return cost[:n], traj[:n], traj[n:]


    def evaluate(
        self,
        names: Sequence[str],
        counts: Sequence[int],
        zero_noise: bool,
        temperature: Any,
        timings: dict[str, float] | None = None,
    ) -> StepEval:
        """The whole sampling step up to the host's decision (module docstring): sample and weigh every
        block, combine by the shares, re-roll the combination and every block mean under the nominal and
        the safety weights, and the plot samples. `temperature`: a `mmppi.weights.TemperatureRule`."""
        timings = {} if timings is None else timings
        names, counts = tuple(names), tuple(int(c) for c in counts)
        if self._device is not None:
            return self._device.evaluate(names, counts, zero_noise, temperature, timings)
        stats, lam = self.sample_and_weigh(names, counts, zero_noise, temperature, timings)
        t = time.perf_counter()
        plot_u, blocks = self.plot_samples(names, counts)
        ev = self.combine(stats, lam, plot_u, blocks)
        timings["reroll"] = 1e3 * (time.perf_counter() - t)
        return ev

    def combine(self, stats: Sequence[ModeStats | None], lam: float, plot_u: Any = None,
                plot_blocks: np.ndarray | None = None) -> StepEval:
        """The host half of `evaluate` from the blocks' stats: the shares, the combination and the
        re-rolls of [combination, block means] under both roles (and of `plot_u`'s samples)."""
        blocks = np.zeros(0, int) if plot_blocks is None else plot_blocks
        ok = [i for i, st in enumerate(stats) if st is not None]
        if not ok:
            empty = np.zeros(0)
            return StepEval(list(stats), ok, lam, empty, np.zeros((0, self.T, NU)), empty, empty,
                            np.zeros((0, self.T + 1, NX)), np.zeros((0, self.T + 1, NX)), blocks)
        means_h = np.stack([to_host(stats[i].mean) for i in ok]).astype(float)
        shares = mode_shares([stats[i].rho for i in ok], [stats[i].log_eta for i in ok], lam)
        seqs = np.concatenate([np.tensordot(shares, means_h, axes=1)[None], means_h])
        nominal, safety, traj, plot = self.reroll_scored(seqs, plot_u)
        host = list(stats)
        for j, i in enumerate(ok):
            host[i] = dataclasses.replace(stats[i], mean=means_h[j])
        return StepEval(host, ok, lam, shares, seqs, nominal, safety, traj, plot, blocks)

    def reroll_scored(self, seqs: np.ndarray, plot_u: Any = None):
        """Each sequence (n, T, nu) re-rolled under the nominal and under the safety weights, in one call:
        (nominal costs (n,), safety costs (n,), trajectories (n, T+1, nx), plot trajectories)."""
        n = len(seqs)
        cost, traj, plot = self.reroll(np.concatenate([seqs, seqs]), ["nominal"] * n + ["safety"] * n, plot_u)
        return cost[:n], cost[n:], traj[:n], plot


def to_host(a: Any) -> np.ndarray:
    """A numpy array of `a` (numpy or CuPy)."""
    return a.get() if hasattr(a, "get") else np.asarray(a)
