"""MPPI (baseline) and Multi-Modal MPPI on the batched rollout evaluator (c, cuda or casadi backend).

One control step of `MultiModalMPPI.step`:

1. mode activation: the most critical perceived obstacle's TCPA (`mmppi.modes`); below the threshold all
   four modes are active, else only the prior;
2. per-mode mean sequences: prior = previous solution shifted, brake / accel = jerk-limited ramps to the
   friction-limited extremes, evasive = the analytical swerve;
3. Sobol perturbations for all modes (one sampler call per mode block) and **one** rollout call for all
   K samples, each mode with its own cost variant (its own weight vector in `p`);
4. per-mode importance weights (own rho), weighted mean sequences and effective sample sizes;
5. combination: the mode means are re-rolled (noise-free) under the *nominal* weights, giving their true
   costs C_m; the blend sum_m a_m u_m with a_m = softmax(-(C_m - min C) / lambda_c) moves smoothly between
   strategies when their costs are close (cf. Zhang et al., RA-L 2024). Because blending two opposite
   manoeuvres (swerve left, swerve right) can average into the collision in between, the blend is
   re-rolled too and replaced by the best single mode mean whenever its true cost is higher;
6. the first input is applied; the combined sequence, shifted, is the next step's prior.

`MPPI.step` is the same loop with one pseudo-random Gaussian distribution around the shifted prior and
no combination (Testouri et al. 2023). On the GPU every array of the loop stays on the device; only the
Plan's small arrays come back.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from mmppi.evaluator import rollout_evaluator
from mmppi.modes import (
    MODES,
    acceleration_limit_mps2,
    braking_limit_mps2,
    evasive_mode,
    longitudinal_mode,
    most_critical,
    shifted,
)
from mmppi.plan import ModeResult, Plan
from mmppi.sampling import GaussianSampler, SobolSampler
from mmppi.settings import ControllerSettings
from mmppi.task import ControllerTask
from mmppi.weights import GpuModeWeights, effective_sample_size, importance_weights
from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, NX, Input


def default_mode_weights(nominal: CostWeights) -> dict[str, CostWeights]:
    """Cost variant of each mode, derived from the nominal weights (a weight vector per mode).

    * brake: no speed tracking and no low-speed penalty, so stopping before an obstacle is free;
    * accel: no speed tracking (exceeding the reference speed is the point);
    * evasive: a tenth of the contouring weight (leaving the lane centre is the point).
    """
    return {
        "prior": nominal,
        "brake": nominal.replace(velocity=0.0, low_speed=0.0),
        "accel": nominal.replace(velocity=0.0),
        "evasive": nominal.replace(contour=0.1 * nominal.contour),
    }


class _SamplingController(ControllerTask):
    """Shared machinery: parameters, evaluator, buffers, rollouts, weighting, re-rolls, fallback."""

    name = "base"

    def __init__(self, settings: ControllerSettings | None = None, vehicle: VehicleParams | None = None,
                 limits: Limits | None = None, weights: CostWeights | None = None,
                 path: ReferencePath | None = None, v_ref_mps: float = 20.0,
                 mode_weights: dict[str, CostWeights] | None = None, evaluator: Any = None) -> None:
        super().__init__(settings, vehicle, limits, weights, path, v_ref_mps)
        s = self.settings
        self.mode_weights = mode_weights or default_mode_weights(self.weights)
        if set(self.mode_weights) != set(MODES):
            raise ValueError(f"mode_weights needs exactly the modes {MODES}, got {sorted(self.mode_weights)}")
        self.ev = evaluator or rollout_evaluator(s.backend, s.dtype, s.horizon, s.n_obstacles,
                                                 s.n_path_segments, s.threads, s.cuda_fast_math)
        self.xp = np
        if s.backend == "cuda":
            import cupy as cp

            self.xp = cp
        self.u_lo, self.u_hi = self._dev(-self.rate_limits), self._dev(self.rate_limits)
        self.sigma = np.array([s.sigma_steer_rate_radps, s.sigma_jerk_mps3])
        self._groups: dict[tuple[int, ...], Any] = {}
        self._gpu_weights: GpuModeWeights | None = None
        self._plot_cache: dict[tuple[int, ...], np.ndarray] = {}
        self.reset()

    # --- small helpers ------------------------------------------------------------------------------
    def _dev(self, a: np.ndarray) -> Any:
        """Host array -> evaluator dtype on the evaluator's device."""
        return self.xp.asarray(np.ascontiguousarray(a, dtype=self.settings.dtype))

    @staticmethod
    def _host(a: Any) -> np.ndarray:
        return a.get() if hasattr(a, "get") else np.asarray(a)

    def reset(self, u_init: np.ndarray | None = None) -> None:
        """Forget the previous solution (last plan = zeros, or the given (T, nu) sequence)."""
        T = self.settings.horizon
        self.u_last = np.zeros((T, NU)) if u_init is None else np.array(u_init, dtype=float).reshape(T, NU)
        self._shift = True

    def prior(self) -> np.ndarray:
        """Mean of the prior mode: the last plan shifted one step (or as it is for a repeated iteration)."""
        return shifted(self.u_last) if self._shift else self.u_last.copy()

    def _group_index(self, counts: tuple[int, ...]) -> Any:
        if counts not in self._groups:
            self._groups[counts] = self.xp.asarray(np.repeat(np.arange(len(counts), dtype=np.int32), counts))
        return self._groups[counts]

    def _fallback(self, x: np.ndarray, why: str, t0: float) -> Plan:
        """Maximum braking with the steering held, flagged; the next prior is that braking sequence."""
        u = self._braking_sequence(x)
        self.u_last = u
        T = self.settings.horizon
        empty = np.full((0, T + 1, NX), np.nan)
        return Plan(u_applied=u[0].copy(), u_plan=u, x_plan=np.full((T + 1, NX), np.nan), cost=float("nan"),
                    modes=(), selected="fallback", rollouts=empty, rollout_modes=np.zeros(0, int),
                    fallback=True, status=why, timings_ms={"total": 1e3 * (time.perf_counter() - t0)})

    # --- the sampling core --------------------------------------------------------------------------
    def _sample_and_weight(self, x: np.ndarray, means: list[np.ndarray], p_rows: np.ndarray,
                           counts: list[int], sampler: Any, timings: dict[str, float]):
        """One rollout call for all modes (mean sequences, parameter rows and sample counts per mode).

        Returns (per mode: (weights, rho, ESS, weighted mean (T, nu), sample slice) or None when all its
        costs are non-finite; the rollout result)."""
        xp, s = self.xp, self.settings
        t = time.perf_counter()
        eps = sampler.sample(counts, out=self._eps)
        # the first sample of each mode is its unperturbed mean, so the best sample is never worse than it
        eps[:, :, np.cumsum([0, *counts[:-1]])] = 0
        timings["sample"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        group = self._group_index(tuple(counts))
        res = self.ev(self._dev(x), self._dev(np.stack(means)), eps, group, self._dev(p_rows), self.u_lo,
                      self.u_hi, want_u=True, out=self._out)
        if xp is not np:
            xp.cuda.get_current_stream().synchronize()
        timings["rollout"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        T, K = s.horizon, s.samples
        u_flat = res.u_used.reshape(T * NU, K)
        if xp is not np:  # two fused kernels and one copy instead of a dozen small ones and syncs
            per_mode = self._gpu_weighting(res.cost, counts, u_flat)
            timings["weights"] = 1e3 * (time.perf_counter() - t)
            return per_mode, res
        per_mode, start = [], 0
        for n in counts:
            sl = slice(start, start + n)
            start += n
            w, rho = importance_weights(res.cost[sl], s.temperature)
            if w is None:
                per_mode.append(None)
                continue
            mean = (u_flat[:, sl] @ w).reshape(T, NU)
            per_mode.append((w, rho, effective_sample_size(w), mean, sl))
        timings["weights"] = 1e3 * (time.perf_counter() - t)
        return per_mode, res

    def _gpu_weighting(self, costs: Any, counts: list[int], u_flat: Any) -> list:
        if self._gpu_weights is None:
            self._gpu_weights = GpuModeWeights(self.settings.dtype)
        w, rho, ess, means = self._gpu_weights(costs, counts, self.settings.temperature, u_flat)
        per_mode, start = [], 0
        for i, n in enumerate(counts):
            sl = slice(start, start + n)
            start += n
            finite = np.isfinite(rho[i])
            per_mode.append((w[sl], float(rho[i]), float(ess[i]), means[i].reshape(-1, NU), sl)
                            if finite else None)
        return per_mode

    def _reroll(self, x: np.ndarray, seqs: list[Any], p_nominal: np.ndarray, plot_u: Any = None):
        """Noise-free rollouts of `seqs` (+ the plot samples' inputs) under the nominal weights.

        Returns (costs (len(seqs),), trajectories (len(seqs), T+1, nx), plot trajectories (n, T+1, nx)).
        """
        xp, T = self.xp, self.settings.horizon
        n_seq = len(seqs)
        n_plot = 0 if plot_u is None else int(plot_u.shape[2])
        means = xp.stack([xp.asarray(q, dtype=self.settings.dtype) for q in seqs]
                         + [xp.zeros((T, NU), dtype=self.settings.dtype)])
        eps = xp.zeros((T, NU, n_seq + n_plot), dtype=self.settings.dtype)
        if n_plot:
            eps[:, :, n_seq:] = plot_u
        group = xp.asarray(np.r_[np.arange(n_seq), np.full(n_plot, n_seq)].astype(np.int32))
        p_rows = self._dev(np.repeat(p_nominal[None, :], n_seq + 1, axis=0))
        res = self.ev(self._dev(x), means, eps, group, p_rows, self.u_lo, self.u_hi, want_traj=True)
        cost = self._host(res.cost).astype(float)
        traj = np.moveaxis(self._host(res.traj).astype(float), 2, 0)  # (n, T+1, nx)
        return cost[:n_seq], traj[:n_seq], traj[n_seq:]

    def _plot_indices(self, counts: list[int]) -> np.ndarray:
        key = tuple(counts)
        if key not in self._plot_cache:
            self._plot_cache[key] = self._make_plot_indices(counts)
        return self._plot_cache[key]

    def _make_plot_indices(self, counts: list[int]) -> np.ndarray:
        idx, start = [], 0
        for n in counts:
            k = min(self.settings.plot_rollouts, n)
            idx.append(start + np.linspace(0, n - 1, k).astype(int) if k else np.zeros(0, int))
            start += n
        return np.concatenate(idx)

    def _alloc(self, sampler: Any) -> None:
        self._eps = sampler.empty(self.settings.samples)
        self._out = self.ev.alloc(self.settings.samples, want_u=True) if hasattr(self.ev, "alloc") else None

    def step(self, x: np.ndarray, obstacles: Any = (), path: ReferencePath | None = None,
             v_ref_mps: float | None = None, shift: bool = True) -> Plan:
        """One control step from state x (nx,) with perceived obstacles (n, 5) `(x, y, vx, vy, radius)`.

        `shift=False` re-optimises from the last plan unshifted: a further iteration at the same time
        (open-loop studies); in a closed loop each step is one dt later, so the default shifts.
        """
        t0 = time.perf_counter()
        self._shift = shift
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,):
            raise ValueError(f"state must have shape ({NX},) = [X, Y, psi, vx, vy, r, theta, delta, ax], "
                             f"got {x.shape}")
        if not np.all(np.isfinite(x)):
            return self._fallback(x, "non-finite state", t0)
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 5)
        try:
            return self._step(x, obstacles, path, v_ref_mps, t0)
        except FloatingPointError as err:  # never raise inside the control loop for numerics
            return self._fallback(x, f"numerical failure: {err}", t0)

    def _step(self, x, obstacles, path, v_ref_mps, t0) -> Plan:  # pragma: no cover - abstract
        raise NotImplementedError

    def _finish(self, x: np.ndarray, u_plan: np.ndarray, x_plan: np.ndarray, cost: float,
                modes: tuple[ModeResult, ...], selected: str, rollouts: np.ndarray, rollout_modes: np.ndarray,
                timings: dict[str, float], t0: float, encounter=None) -> Plan:
        u_plan = np.clip(u_plan, -self.rate_limits, self.rate_limits)  # host copy: no device sync
        self.u_last = u_plan
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        return Plan(u_applied=u_plan[0].copy(), u_plan=u_plan, x_plan=x_plan, cost=cost, modes=modes,
                    selected=selected, rollouts=rollouts, rollout_modes=rollout_modes, timings_ms=timings,
                    critical_obstacle=None if encounter is None else encounter.index,
                    tcpa_s=math.inf if encounter is None else encounter.tcpa_s)


class MPPI(_SamplingController):
    """Standard single-mode MPPI: pseudo-random Gaussian samples around the shifted prior."""

    name = "mppi"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        self.sampler = GaussianSampler(s.horizon, self.sigma, s.backend if s.backend != "casadi" else "numpy",
                                       s.dtype, s.seed)
        self._alloc(self.sampler)

    def _step(self, x, obstacles, path, v_ref_mps, t0) -> Plan:
        timings: dict[str, float] = {}
        p, _ = self._params(x, obstacles, path, v_ref_mps)
        counts = [self.settings.samples]
        prior = self.prior()
        per_mode, res = self._sample_and_weight(x, [prior], p[None, :], counts, self.sampler,
                                                timings)
        if per_mode[0] is None:
            return self._fallback(x, "every rollout cost is non-finite", t0)
        w, rho, ess, mean, _ = per_mode[0]
        t = time.perf_counter()
        idx = self._plot_indices(counts)
        cost, traj, plot = self._reroll(x, [mean], p, res.u_used[:, :, self.xp.asarray(idx)])
        timings["reroll"] = 1e3 * (time.perf_counter() - t)
        mean_h = self._host(mean).astype(float)
        mode = ModeResult("prior", True, counts[0], mean_h, traj[0], float(cost[0]), rho, 1.0, ess)
        return self._finish(x, mean_h, traj[0], float(cost[0]), (mode,), "prior", plot,
                            np.zeros(len(idx), int), timings, t0)


class MultiModalMPPI(_SamplingController):
    """Four-mode, Sobol-sampled MPPI (module docstring)."""

    name = "mmppi"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        backend = s.backend if s.backend != "casadi" else "numpy"
        largest = max(self.settings.mode_counts((True, False, False, False))[0],
                      max(self.settings.mode_counts((True,) * len(MODES))))
        if s.sampler == "sobol":
            self.sampler = SobolSampler(s.horizon, self.sigma, largest, backend, s.dtype, s.seed)
        else:
            self.sampler = GaussianSampler(s.horizon, self.sigma, backend, s.dtype, s.seed)
        self._alloc(self.sampler)

    def mode_means(self, x: np.ndarray, obstacles: np.ndarray, encounter) -> dict[str, np.ndarray]:
        """Mean sequence (T, nu) of every active mode."""
        s, veh, lim = self.settings, self.vehicle, self.limits
        means = {"prior": self.prior()}
        if encounter is not None and encounter.critical:
            means["brake"] = longitudinal_mode(x, braking_limit_mps2(veh, lim), s.horizon, s.dt_s, lim)
            means["accel"] = longitudinal_mode(x, acceleration_limit_mps2(veh, lim), s.horizon, s.dt_s, lim)
            means["evasive"], _ = evasive_mode(x, obstacles[encounter.index], self.path, veh, lim, s.horizon,
                                               s.dt_s, s.evasive_lateral_share)
        return means

    def combine(self, x: np.ndarray, means: list[np.ndarray], costs: np.ndarray, trajs: np.ndarray,
                p_nominal: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Guarded blend of the mode means (module docstring, step 5).

        Args:
            means: per mode (T, nu) weighted mean; costs (M,) their re-rolled nominal costs; trajs
                (M, T+1, nx) their re-rolled trajectories; p_nominal the nominal parameter vector.
        Returns:
            (u_plan (T, nu), x_plan (T+1, nx), cost, alpha (M,) the softmax weights of the modes).
        """
        c = np.where(np.isfinite(costs), costs, np.inf)
        alpha = np.exp(-(c - c.min()) / self.settings.combine_temperature)
        alpha /= alpha.sum()
        best = int(np.argmin(c))
        u_plan, x_plan, plan_cost = means[best], trajs[best], float(c[best])
        if len(means) > 1 and alpha.max() < 1.0 - 1e-9:
            blend = sum(a * m for a, m in zip(alpha, means, strict=True))
            b_cost, b_traj, _ = self._reroll(x, [blend], p_nominal)
            if np.isfinite(b_cost[0]) and b_cost[0] <= plan_cost:
                u_plan, x_plan, plan_cost = blend, b_traj[0], float(b_cost[0])
        return u_plan, x_plan, plan_cost, alpha

    def _step(self, x, obstacles, path, v_ref_mps, t0) -> Plan:
        s, xp = self.settings, self.xp
        timings: dict[str, float] = {}
        p, obs = self._params(x, obstacles, path, v_ref_mps)
        encounter = most_critical(x, obs, self.vehicle, self.limits, s.tcpa_threshold_s)
        means = self.mode_means(x, obs, encounter)
        active = tuple(m in means for m in MODES)
        counts_all = s.mode_counts(active)
        names = [m for m in MODES if m in means]
        counts = [c for c, a in zip(counts_all, active, strict=True) if a]
        p_rows = np.stack([self.layout.with_weights(p, self.mode_weights[m]) for m in names])
        per_mode, res = self._sample_and_weight(x, [means[m] for m in names], p_rows, counts,
                                                self.sampler, timings)
        ok = [i for i, r in enumerate(per_mode) if r is not None]
        if not ok:
            return self._fallback(x, "every rollout cost is non-finite", t0)
        t = time.perf_counter()
        idx = self._plot_indices(counts)
        plot_modes = np.concatenate([np.full(min(s.plot_rollouts, n), MODES.index(m))
                                     for m, n in zip(names, counts, strict=True)])
        mode_means = [per_mode[i][3] for i in ok]
        cost, traj, plot = self._reroll(x, mode_means, p, res.u_used[:, :, xp.asarray(idx)])
        finite = np.isfinite(cost)
        if not finite.any():
            return self._fallback(x, "every mode mean has a non-finite cost", t0)
        means_h = list(self._host(xp.stack(mode_means)).astype(float))  # one copy for all modes
        u_plan, x_plan, plan_cost, alpha = self.combine(x, means_h, cost, traj, p)
        timings["combine"] = 1e3 * (time.perf_counter() - t)
        results, j = [], 0
        for m in MODES:
            if m not in names:
                results.append(ModeResult(m, False, 0))
                continue
            i = names.index(m)
            if per_mode[i] is None:
                results.append(ModeResult(m, True, counts[i]))
                continue
            _, rho, ess, _, _ = per_mode[i]
            results.append(ModeResult(m, True, counts[i], means_h[j], traj[j], float(cost[j]), rho,
                                      float(alpha[j]), ess))
            j += 1
        selected = names[ok[int(np.argmax(alpha))]]
        return self._finish(x, u_plan, x_plan, plan_cost, tuple(results), selected, plot, plot_modes,
                            timings, t0, encounter)


__all__ = ["MPPI", "MultiModalMPPI", "Input", "default_mode_weights"]
