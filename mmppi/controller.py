"""MPPI (the paper's baseline) and Multi-Modal MPPI on the batched rollout evaluator (c, cuda or casadi).

One control step of `MultiModalMPPI.step` is a pipeline of short calls:

1. prepare: the model's parameter vector `p` with the most critical perceived obstacles (`ControllerTask`);
   mode activation: an encounter starts at TCPA < 2 s and latches until it is over (`mmppi.modes`);
2. mode means (T x nu): prior = the previous combined plan shifted (at standstill with the way clear, its
   jerk releases a held braking demand: `prior`); during an encounter also brake /
   accel = jerk-limited ramps to the friction-limited extremes and evasive = the analytical swerve, all
   recomputed every step;
3. sample: Sobol perturbations for every active mode's block (the first sample of each block is its
   unperturbed mean) and **one** rollout call for all K samples, each scored by its own mode's cost
   variant (its own weight vector in `p`, `default_mode_weights`) while an obstacle lies on the path, else
   by the nominal cost (`mode_relief`, `plain_mode_weights`);
4. weigh: one softmax over all K samples with one rho = the lowest cost of any sample (eq. 1), computed per
   block as the block's own weights and its share a_m of the total weight (`mmppi.weights`);
5. combine: u = sum_k w_k u_k = sum_m a_m ubar_m (Zhang et al., RA-L 2024, M3P2I). A guard re-rolls the
   combination and every mode mean on the *safety* terms only (obstacle, road edge, friction, sideslip, yaw
   rate; `SAFETY_TERMS`): if the combination is less safe than the safest mode mean by more than
   `guard_tolerance` (two opposite swerves averaged into the obstacle between them), the mode mean with the
   largest share among the safe ones replaces it. Velocity tracking never enters the guard, so it cannot
   undo braking;
6. finish: the first input is applied; the applied plan, shifted, is the next step's prior.

Steps 3-5 up to the guard's choice are one `RolloutWorkspace.evaluate` call (`mmppi.workspace`); on cuda
with `cuda_graph` that is one upload, one CUDA graph replay and one download (`mmppi.device_step`).

`combination = "nominal-reroll"` keeps the earlier rule as an ablation: the mode means are re-rolled under
the *nominal* weights and blended by softmax(-(C_m - min C) / combine_temperature), the blend kept only if
its nominal cost is no higher than the best mode mean's.

`MPPI.step` is the paper's standard MPPI: one pseudo-random Gaussian distribution around the shifted
previous solution, nothing more (no zero-noise sample, no modes); same model, cost, K, T, sigma and
temperature rule. `MPPIZero` adds the unperturbed mean as one sample (an ablation).

A step never raises for bad numbers or a failed evaluation: it returns a flagged braking fallback with the
reason (`Plan.fallback`, `Plan.status`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from mmppi.evaluator import rollout_evaluator
from mmppi.evasive import evasive_mode
from mmppi.modes import (
    MODES,
    STOP_SPEED_MPS,
    ModeActivation,
    acceleration_limit_mps2,
    blocks_path,
    braking_limit_mps2,
    jerk_to,
    longitudinal_mode,
    most_critical,
    shifted,
)
from mmppi.plan import ModeResult, ModeStats, Plan
from mmppi.sampling import GaussianSampler, SobolSampler
from mmppi.settings import MPPISettings
from mmppi.task import ControllerTask, input_sequence, obstacle_rows, state_vector, warn_caller
from mmppi.weights import TemperatureRule, overall_ess
from mmppi.workspace import RolloutWorkspace, to_host
from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, NX, Input, State

#: The modes whose cost variant applies only while an obstacle lies on the path (`mode_relief`).
RELIEVED_MODES = ("brake", "accel", "evasive")
#: Cost terms the guard judges a combined plan by (identical in every mode's cost variant).
SAFETY_TERMS = ("obstacle", "road_edge", "friction_limit", "sideslip_limit", "yaw_rate_limit")


def default_mode_weights(nominal: CostWeights) -> dict[str, CostWeights]:
    """Cost variant of each mode: the nominal weights without the terms its analytical solution must
    violate (docs/model.md); every safety term (`SAFETY_TERMS`) stays as it is.

    * brake: no penalty for being slower than the reference, no low-speed penalty and no jerk penalty, so
      stopping before an obstacle -- ramped at the jerk limit -- costs no tracking or comfort;
    * accel: no penalty for being faster than the reference, so exceeding it costs nothing; being slower
      still costs as in the nominal cost, so accelerating back up after braking earns no bonus;
    * evasive: no penalty for being slower than the reference (the swerve brakes with the friction it
      leaves). Its lane change costs the contouring error as the prior's does, so the evasion is not
      preferred merely for leaving the lane (with a tenth of the contouring weight the swerves went wide
      and 4 of 5 runs on dlc-ttc2.0 left the road; docs/model.md).

    They serve a manoeuvre before or around an obstacle, so the controller applies them only while one
    lies on the reference path (`MPPISettings.mode_relief`); otherwise `plain_mode_weights`.
    """
    return {
        "prior": nominal,
        "brake": nominal.replace(velocity_slow=0.0, low_speed=0.0, jerk=0.0),
        "accel": nominal.replace(velocity_fast=0.0),
        "evasive": nominal.replace(velocity_slow=0.0),
    }


def plain_mode_weights(nominal: CostWeights) -> dict[str, CostWeights]:
    """Each mode's cost while no obstacle lies on the reference path (`mode_relief = "blocking"`): the
    nominal weights, the brake mode's without the jerk term (its ramp at the jerk limit). Braking,
    accelerating and swerving are still explored, but their speed errors cost what they cost the prior, so
    an extra mode wins only where its manoeuvre is the cheapest plan under the nominal cost."""
    return {"prior": nominal, "brake": nominal.replace(jerk=0.0), "accel": nominal, "evasive": nominal}


def safety_weights(nominal: CostWeights) -> CostWeights:
    """The nominal weights of `SAFETY_TERMS`, every other term zero (the guard's cost)."""
    return nominal.replace(**{name: 0.0 for name in nominal.field_names() if name not in SAFETY_TERMS})


#: [m] |X| or |Y| beyond which a float32 controller warns (once) that its kernels lose accuracy
FLOAT32_FAR_M = 10_000.0


class _SamplingController:
    """Shared machinery: task, evaluator, buffers, sampling, rollouts, weighting, re-rolls, fallback."""

    name = "base"
    zero_noise = False  # the first sample of every mode block is the block's unperturbed mean
    #: True: an error inside a step raises (developing an override) instead of the braking fallback
    raise_errors = False

    def __init__(self, settings: MPPISettings | None = None, vehicle: VehicleParams | None = None,
                 limits: Limits | None = None, weights: CostWeights | None = None,
                 path: ReferencePath | None = None, v_ref_mps: float = 20.0,
                 mode_weights: dict[str, CostWeights] | None = None, evaluator: Any = None) -> None:
        self.settings = s = settings or MPPISettings()
        if not isinstance(s, MPPISettings):
            raise TypeError(f"{type(self).__name__} needs MPPISettings, got {type(s).__name__}")
        self.task = ControllerTask(vehicle, limits, weights, path, v_ref_mps, s.n_obstacles,
                                   s.n_path_segments, s.dt_s)
        self.mode_weights = mode_weights or default_mode_weights(self.task.weights)
        if set(self.mode_weights) != set(MODES):
            raise ValueError(f"mode_weights needs exactly the modes {MODES}, got {sorted(self.mode_weights)}")
        self.p_safety_weights = safety_weights(self.task.weights)
        self.plain_weights = plain_mode_weights(self.task.weights)
        self.ev = evaluator or rollout_evaluator(s.backend, s.dtype, s.horizon, s.n_obstacles,
                                                 s.n_path_segments, s.threads, s.cuda_fast_math,
                                                 s.cuda_rollout == "split")
        self.sigma = np.array([s.sigma_steer_rate_radps, s.sigma_jerk_mps3])
        self._warned: set[str] = set()
        self.activation = ModeActivation(s.tcpa_threshold_s, s.dcpa_gate, s.dt_s)
        self.reset()

    # --- the task, held ---------------------------------------------------------------------------
    @property
    def vehicle(self) -> VehicleParams:
        return self.task.vehicle

    @property
    def limits(self) -> Limits:
        return self.task.limits

    @property
    def path(self) -> ReferencePath:
        return self.task.path

    @property
    def layout(self) -> Any:
        return self.task.layout

    # --- small helpers ----------------------------------------------------------------------------
    def reset(self, u_init: np.ndarray | None = None) -> None:
        """Forget the previous solution (last plan zeros, or the given (T, nu) sequence) and any encounter."""
        T = self.settings.horizon
        self.u_last = np.zeros((T, NU)) if u_init is None else input_sequence(u_init, T)
        self._shift = True
        self.activation.reset()
        self._relief = True  # the mode rows hold mode_weights, as the workspace starts
        if getattr(self, "ws", None) is not None:
            for m in RELIEVED_MODES:
                self.ws.set_mode_weights(m, self.mode_weights[m].values())

    def prior(self, x: np.ndarray | None = None, obstacles: np.ndarray | None = None,
              path: ReferencePath | None = None, v_ref_mps: float | None = None) -> np.ndarray:
        """Mean of the prior mode: the last plan shifted one step (or as it is for a repeated iteration).

        Drive-off: with the state x given, at standstill (speed below `STOP_SPEED_MPS`) with a braking
        demand (a_x < 0) and no obstacle on the path within the horizon's reach (`blocks_path` up to the
        distance the horizon covers at the reference speed, plus a body length), its jerk releases the
        brake to a_x = 0 at the jerk limit. At rest the brakes fade out of the prediction, so every sample
        around a held braking demand predicts the same standstill: the cost is flat in the jerk and the car
        never drove off again after a stop with the way clear (a_x rose from -8.4 to -5.9 m/s^2 in 3 s).
        Without the reach, a parked car 400 m down the road held a car stopped for a crossing pedestrian
        for good (a review found it).
        """
        u = shifted(self.u_last) if self._shift else self.u_last.copy()
        if x is not None and self._standstill_with_brake(x):
            obs = np.zeros((0, 5)) if obstacles is None else obstacles
            horizon_s = self.settings.horizon * self.settings.dt_s
            v_ref = self.task.v_ref_mps if v_ref_mps is None else float(v_ref_mps)
            reach_m = v_ref * horizon_s + self.vehicle.body_length_m
            if not blocks_path(x, obs, path or self.path, self.vehicle, horizon_s=horizon_s,
                               ahead_m=reach_m).any():
                u[:, Input.JERK] = jerk_to(x[State.AX], 0.0, len(u), self.settings.dt_s,
                                           self.limits.max_jerk_mps3)
        return u

    @staticmethod
    def _standstill_with_brake(x: np.ndarray) -> bool:
        return math.hypot(x[State.VX], x[State.VY]) < STOP_SPEED_MPS and x[State.AX] < 0

    def _fallback(self, x: np.ndarray, why: str, t0: float) -> Plan:
        """Maximum braking with the steering held, flagged; the next prior is that braking sequence."""
        u = self.task.braking_sequence(x, self.settings.horizon)
        self.u_last = u.copy()  # the caller may edit the plan's arrays: never the next warm start
        T = self.settings.horizon
        empty = np.full((0, T + 1, NX), np.nan)
        return Plan(u_applied=u[0].copy(), u_plan=u, x_plan=np.full((T + 1, NX), np.nan), cost=float("nan"),
                    modes=(), selected="fallback", rollouts=empty, rollout_modes=np.zeros(0, int),
                    fallback=True, status=why, timings_ms={"total": 1e3 * (time.perf_counter() - t0)})

    # --- the sampling core (`mmppi.workspace`) ------------------------------------------------------
    def _alloc(self, sampler: Any) -> None:
        """The workspace: each mode's cost variant in its sample rows, nominal and safety re-roll rows."""
        s = self.settings
        self.sampler = sampler
        self.temperature_rule = TemperatureRule(s.temperature_rule, s.temperature, s.elite_fraction,
                                                s.spread_scale)
        self.ws = RolloutWorkspace(
            self.ev, sampler, self.layout, {m: self.mode_weights[m].values() for m in MODES},
            {"nominal": self.task.weights.values(), "safety": self.p_safety_weights.values()},
            s.samples, s.horizon, -self.task.rate_limits, self.task.rate_limits, s.plot_rollouts,
            reroll_slots=len(MODES) + 1, graph=s.cuda_graph and self.ev.backend == "cuda")

    def step(self, x: np.ndarray, obstacles: Any = (), path: ReferencePath | None = None,
             v_ref_mps: float | None = None, shift: bool = True) -> Plan:
        """One control step from state x (nx,) with perceived obstacles (n, 5) `(x, y, vx, vy, radius)`.

        `path` and `v_ref_mps` override the task's for this step. `shift=False` re-optimises from the last
        plan unshifted: a further iteration at the same time (open-loop studies); in a closed loop each
        step is one dt later, so the default shifts.
        """
        t0 = time.perf_counter()
        self._shift = shift
        x = state_vector(x)
        obstacles = obstacle_rows(obstacles)
        self.task.check_task(path, v_ref_mps)
        if (self.settings.dtype == "float32" and "far" not in self._warned
                and max(abs(x[State.X]), abs(x[State.Y])) > FLOAT32_FAR_M):
            warn_caller(f"{self.name}: the state lies at ({x[State.X]:.0f}, {x[State.Y]:.0f}) m; float32 "
                        f"kernels lose accuracy beyond {FLOAT32_FAR_M / 1e3:g} km of the origin (5 cm at "
                        "100 km, more in the plans): re-centre your frame near the car (as the CommonRoad "
                        "import does) or use dtype float64")
            self._warned.add("far")
        if not np.all(np.isfinite(x)):
            return self._fallback(x, "non-finite state", t0)
        try:
            return self._step(x, obstacles, path, v_ref_mps, t0)
        except Exception as err:  # noqa: BLE001 - the control loop must go on: flagged braking fallback
            if self.raise_errors:
                raise
            why = f"{type(err).__name__}: {err}"
            if type(err).__name__ not in self._warned:
                warn_caller(f"{self.name} step failed, braking fallback: {why}")
                self._warned.add(type(err).__name__)
            return self._fallback(x, why, t0)

    def _step(self, x, obstacles, path, v_ref_mps, t0) -> Plan:  # pragma: no cover - abstract
        raise NotImplementedError

    def _finish(self, u_plan: np.ndarray, x_plan: np.ndarray, cost: float, modes: tuple[ModeResult, ...],
                selected: str, rollouts: np.ndarray, rollout_modes: np.ndarray, timings: dict[str, float],
                t0: float, encounter: Any = None, rows: np.ndarray | None = None, lam: float = float("nan"),
                ess: float = float("nan"), guard: str = "", mode_relief: bool = False) -> Plan:
        """The plan; `rows`: each held obstacle row's index in the caller's obstacles (the encounter's
        index is into the held rows)."""
        rate = self.task.rate_limits
        u_plan = np.clip(u_plan, -rate, rate)  # host copy: no device sync
        reason = encounter.reason if encounter is not None and encounter.critical else ""
        self.u_last = u_plan.copy()  # the caller may edit the plan's arrays: never the next warm start
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        return Plan(u_applied=u_plan[0].copy(), u_plan=u_plan, x_plan=x_plan, cost=cost, modes=modes,
                    selected=selected, rollouts=rollouts, rollout_modes=rollout_modes, timings_ms=timings,
                    critical_obstacle=None if encounter is None else int(rows[encounter.index]),
                    tcpa_s=math.inf if encounter is None else encounter.tcpa_s,
                    modes_active_reason=reason,
                    temperature=lam, ess=ess, guard=guard, mode_relief=mode_relief)


class MPPI(_SamplingController):
    """The paper's standard MPPI: pseudo-random Gaussian samples around the shifted prior, nothing more."""

    name = "mppi"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        self._alloc(GaussianSampler(s.horizon, self.sigma, s.backend if s.backend != "casadi" else "numpy",
                                    s.dtype, s.seed))

    def _step(self, x, obstacles, path, v_ref_mps, t0) -> Plan:
        s, timings = self.settings, {}
        obs, rows = self.task.select_obstacles(x, obstacles)
        p = self.task.pack(obs, path, v_ref_mps)
        encounter = most_critical(x, obs, self.vehicle, self.limits, s.tcpa_threshold_s, s.dcpa_gate)
        if encounter is not None:  # its TCPA and obstacle are reported; it has no modes to activate
            encounter = dataclasses.replace(encounter, critical=False, reason="")
        counts = [s.samples]
        self.ws.load(x, p, {"prior": self.prior(x, obs, path, v_ref_mps)})
        ev = self.ws.evaluate(["prior"], counts, self.zero_noise, self.temperature_rule, timings)
        if not ev.ok:
            return self._fallback(x, "every rollout cost is non-finite", t0)
        st = ev.stats[0]
        mean, traj, cost = ev.seqs[1], ev.traj[1], float(ev.nominal[1])  # the one mean, re-rolled
        mode = ModeResult("prior", True, counts[0], mean, traj, st.rho, 1.0, st.ess,
                          safety_cost=float(ev.safety[1]), nominal_cost=cost)
        return self._finish(mean, traj, cost, (mode,), "prior", ev.plot, ev.plot_blocks, timings, t0,
                            encounter, rows, ev.lam, st.ess)


class MPPIZero(MPPI):
    """Ablation: the baseline plus one zero-noise sample (the shifted prior itself)."""

    name = "mppi-zero"
    zero_noise = True


class MultiModalMPPI(_SamplingController):
    """Four-mode, Sobol-sampled MPPI (module docstring)."""

    name = "mmppi"
    zero_noise = True  # each mode's analytical mean (and the prior) is one of its samples

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        s = self.settings
        backend = s.backend if s.backend != "casadi" else "numpy"
        largest = max(max(s.mode_counts((True, False, False, False))),
                      max(s.mode_counts(tuple(share > 0 for share in s.mode_split))))
        if s.sampler == "sobol":
            self._alloc(SobolSampler(s.horizon, self.sigma, largest, backend, s.dtype, s.seed))
        else:
            self._alloc(GaussianSampler(s.horizon, self.sigma, backend, s.dtype, s.seed))

    def mode_means(self, x: np.ndarray, obstacles: np.ndarray, encounter: Any,
                   path: ReferencePath | None = None,
                   v_ref_mps: float | None = None) -> dict[str, np.ndarray]:
        """Mean sequence (T, nu) of every active mode (a mode with sample share 0 is never active)."""
        s, veh, lim = self.settings, self.vehicle, self.limits
        means = {"prior": self.prior(x, obstacles, path, v_ref_mps)}
        if encounter is not None and encounter.critical:
            share = dict(zip(MODES, s.mode_split, strict=True))
            if share["brake"] > 0:
                means["brake"] = longitudinal_mode(x, braking_limit_mps2(veh, lim), s.horizon, s.dt_s, lim)
            if share["accel"] > 0:
                means["accel"] = longitudinal_mode(x, acceleration_limit_mps2(veh, lim), s.horizon, s.dt_s,
                                                   lim)
            if share["evasive"] > 0:
                others = np.delete(obstacles, encounter.index, axis=0)  # rows that may block beside it
                means["evasive"], _ = evasive_mode(x, obstacles[encounter.index], path or self.path, veh, lim,
                                                   s.horizon, s.dt_s, s.evasive_lateral_share, others)
        return means

    def _step(self, x, obstacles, path, v_ref_mps, t0) -> Plan:
        s, timings = self.settings, {}
        obs, rows = self.task.select_obstacles(x, obstacles)
        p = self.task.pack(obs, path, v_ref_mps)
        encounter = self.activation.update(x, obs, self.vehicle, self.limits)
        means = self.mode_means(x, obs, encounter, path, v_ref_mps)
        relief = len(means) > 1 and self._set_mode_relief(x, obs, path)
        names = [m for m in MODES if m in means]
        counts_all = s.mode_counts(tuple(m in means for m in MODES))
        counts = [counts_all[MODES.index(m)] for m in names]
        self.ws.load(x, p, means)
        if s.combination == "paper":
            ev = self.ws.evaluate(names, counts, self.zero_noise, self.temperature_rule, timings)
            ok = [ev.stats[i] for i in ev.ok]
            if not ok:
                return self._fallback(x, "every rollout cost is non-finite", t0)
            t = time.perf_counter()
            u_plan, x_plan, plan_cost, guard = self._guard(ev, ok)
            lam, shares, means_h, trajs = ev.lam, ev.shares, ev.seqs[1:], ev.traj[1:]
            plot, blocks = ev.plot, ev.plot_blocks
            costs = {"nominal": ev.nominal[1:], "safety": ev.safety[1:]}
        else:
            stats, lam = self.ws.sample_and_weigh(names, counts, self.zero_noise, self.temperature_rule,
                                                  timings)
            ok = [st for st in stats if st is not None]
            if not ok:
                return self._fallback(x, "every rollout cost is non-finite", t0)
            t = time.perf_counter()
            plot_u, blocks = self.ws.plot_samples(names, counts)
            means_h = to_host(self.ws.xp.stack([st.mean for st in ok])).astype(float)  # one copy for all
            u_plan, x_plan, plan_cost, shares, costs, trajs, plot, guard = self._combine_nominal_reroll(
                ok, means_h, lam, plot_u)
        plot_modes = np.array([MODES.index(names[b]) for b in blocks], dtype=int)
        timings["combine"] = 1e3 * (time.perf_counter() - t)
        by_name = {st.name: i for i, st in enumerate(ok)}
        results = []
        for m in MODES:
            if m not in names:
                results.append(ModeResult(m, False, 0))
            elif m not in by_name:
                results.append(ModeResult(m, True, counts[names.index(m)]))
            else:
                i, st = by_name[m], ok[by_name[m]]
                results.append(ModeResult(m, True, counts[names.index(m)], means_h[i], trajs[i], st.rho,
                                          float(shares[i]), st.ess, float(costs["safety"][i]),
                                          float(costs["nominal"][i])))
        ess = overall_ess(shares, [st.ess for st in ok]) if s.combination == "paper" else float("nan")
        selected = ok[int(np.argmax(shares))].name
        return self._finish(u_plan, x_plan, plan_cost, tuple(results), selected, plot, plot_modes, timings,
                            t0, encounter, rows, lam, ess, guard, mode_relief=relief)

    def _set_mode_relief(self, x: np.ndarray, obs: np.ndarray, path: ReferencePath | None) -> bool:
        """Score the extra modes with their cost variants (`mode_weights`) when their manoeuvres have a
        purpose -- `mode_relief = "always"`, or an obstacle lies on the reference path (`blocks_path`) --
        else with `plain_mode_weights`; returns whether the variants apply."""
        s = self.settings
        relief = (s.mode_relief == "always"
                  or bool(blocks_path(x, obs, path or self.path, self.vehicle,
                                      horizon_s=s.horizon * s.dt_s).any()))
        if relief != self._relief:
            for m in RELIEVED_MODES:
                weights = self.mode_weights[m] if relief else self.plain_weights[m]
                self.ws.set_mode_weights(m, weights.values())
            self._relief = relief
        return relief

    def _guard(self, ev: Any, ok: list[ModeStats]) -> tuple[np.ndarray, np.ndarray, float, str]:
        """The combination sum_m a_m ubar_m unless it is less safe than the safest mode mean by more than
        `guard_tolerance`; then the mode mean with the largest share among the safe enough ones.
        Returns (plan (T, nu), its trajectory, its nominal cost, the replacing mode's name or "")."""
        if not np.isfinite(ev.safety).any():  # nothing to judge safety by: the step's braking fallback
            raise FloatingPointError("the combination and every mode mean have a non-finite safety cost")
        order = [0, *(1 + np.argsort(-ev.shares, kind="stable"))]
        finite = np.where(np.isfinite(ev.safety), ev.safety, np.inf)
        pick = next((i for i in order if finite[i] <= finite.min() + self.settings.guard_tolerance), 0)
        guard = "" if pick == 0 else ok[pick - 1].name
        return ev.seqs[pick], ev.traj[pick], float(ev.nominal[pick]), guard

    def _combine_nominal_reroll(self, ok: list[ModeStats], means_h: np.ndarray, lam: float,
                                plot_u: Any):
        """Ablation: re-roll the mode means under the nominal weights and blend them by those costs."""
        s = self.settings
        n = len(means_h)
        raw_nominal, safety, traj, plot = self.ws.reroll_scored(means_h, plot_u)
        nominal = np.where(np.isfinite(raw_nominal), raw_nominal, np.inf)
        if not np.isfinite(nominal).any():
            raise FloatingPointError("every mode mean has a non-finite cost")
        alpha = np.exp(-(nominal - nominal.min()) / s.combine_temperature)
        alpha /= alpha.sum()
        best = int(np.argmin(nominal))
        u_plan, x_plan, plan_cost = means_h[best], traj[best], float(nominal[best])
        if n > 1 and alpha.max() < 1.0 - 1e-9:
            blend = np.tensordot(alpha, means_h, axes=1)
            b_cost, b_traj, _ = self.ws.reroll(blend[None], ["nominal"])
            if np.isfinite(b_cost[0]) and b_cost[0] <= plan_cost:
                u_plan, x_plan, plan_cost = blend, b_traj[0], float(b_cost[0])
        costs = {"nominal": raw_nominal, "safety": safety}
        return u_plan, x_plan, plan_cost, alpha, costs, traj, plot, ""


__all__ = ["MPPI", "MPPIZero", "MultiModalMPPI", "Input", "RELIEVED_MODES", "SAFETY_TERMS",
           "default_mode_weights", "plain_mode_weights", "safety_weights"]
