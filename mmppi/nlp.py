"""NLP MPC baseline: multiple shooting on the smooth model cost, solved by IPOPT (with generated derivatives,
`mmppi.nlp_derivatives`), by one real-time SQP iteration per step (`mmppi.nlp_rti`) or by FATROP.

The problem (`mmppi.nlp_problem`) is built once, parametric in the initial state and the parameter vector
`p` of `model.layout`, and solved every control step warm-started from the previous solution shifted one
step (primal and dual). A failed solve (infeasible, non-finite, an error) gives the previous plan shifted,
flagged `fallback=True` with the solver's status; without a previous plan, maximum braking with the
steering held. A solve that stops at IPOPT's iteration or time limit (`NLPSettings.unconverged = "best"`,
the default) applies the better of its last iterate and that fallback, both rolled out from the state on
the model: an overlap-free one before an overlapping one, then the lower smooth cost; an applied iterate
is flagged `converged=False`, not `fallback`; either way the next solve starts from that iterate. An RTI
step whose line search kept its guess is judged alike, the guess against maximum braking, and the next
step starts from the plan applied: the same guess would give the same QP and the plan would never change
(`_stalled_step`). With
`max_wall_time_s` at the control period this is IPOPT as a real-time controller
(`examples/nlp_realtime.toml`). The step returns the same `Plan` as the MPPI controllers. See docs/nlp.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mmppi.modes import most_critical, shifted
from mmppi.nlp_problem import make_solver, transcribe
from mmppi.plan import ModeResult, Plan
from mmppi.settings import ControllerSettings
from mmppi.task import ControllerTask, input_sequence, obstacle_rows, state_vector
from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, NX

SOLVERS = ("ipopt", "sqp-rti", "fatrop")
#: "generated": IPOPT's derivatives from per-stage functions compiled to C (`mmppi.nlp_derivatives`);
#: "casadi": CasADi's AD of the whole SX NLP, evaluated in its virtual machine (no compiler needed)
DERIVATIVES = ("generated", "casadi")
#: iterations per solve when `NLPSettings.max_iter` is None (IPOPT: a cold solve from zero inputs before an
#: obstacle 2 s ahead takes 105 iterations with the low-speed kinematic model, 77 before it)
DEFAULT_ITERATIONS = {"ipopt": 200, "sqp-rti": 1, "fatrop": 100}
#: IPOPT / FATROP return statuses that count as a solution (besides stats["success"])
ACCEPTED_STATUS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: IPOPT statuses of a solve stopped by its limits: its last iterate may still be applied (`unconverged`)
LIMIT_STATUS = ("Maximum_Iterations_Exceeded", "Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")
#: what a solve stopped by its limits applies (`NLPSettings.unconverged`)
UNCONVERGED = ("best", "fallback")


@dataclass(frozen=True)
class NLPSettings(ControllerSettings):
    """Settings of `NLPController`: the shared `ControllerSettings` plus its solver (units in the names).

    solver: "ipopt" (interior point, the converged reference), "sqp-rti" (one QP per control step,
        `mmppi.nlp_rti`; max_iter and the tolerances do not apply) or "fatrop" (structure-exploiting
        interior point for optimal control; penalties only, `hard_obstacles=False`,
        `derivatives="casadi"`; prints its log whatever print_level).
    derivatives: "generated" (compiled per-stage functions, cached; needs gcc) or "casadi" (see DERIVATIVES).
    max_iter: iterations per solve; None: 200 (IPOPT), 100 (FATROP).
    max_wall_time_s, max_cpu_time_s: time limit of one solve (IPOPT's own limits; fatrop has none: a solve
        that took longer than max_wall_time_s is treated as failed); inf: none.
    mu_strategy: IPOPT's barrier update, "adaptive" (default) or "monotone" (IPOPT's own default; measured
        in docs/nlp.md).
    tol, acceptable_tol: convergence tolerances (IPOPT `tol`, `acceptable_tol`; FATROP `tol` only).
    print_level: solver output, 0 quiet (IPOPT 0..12).
    warm_start: start from the previous solution shifted; warm_start_duals: its multipliers too.
    rti_hessian_floor: "sqp-rti": smallest eigenvalue of each stage's cost Hessian in the QP.
    rti_slack_weight: "sqp-rti": L1 weight of the slack of a linearised collision constraint [1/m^2].
    hard_obstacles: no overlap of an ego circle with an obstacle as hard constraints (besides the cost's
        safety-distance penalty); False: the obstacles are penalties only (docs/nlp.md).
    unconverged: what an IPOPT solve stopped at its iteration or time limit applies: "best" (default) the
        better of its last iterate and the fallback (module docstring), "fallback" always the fallback.
        Likewise an RTI step whose line search kept its guess: the better of the guess and maximum
        braking, or braking.
    """

    TOML_TABLE: ClassVar[str] = "nlp"

    solver: str = "ipopt"
    derivatives: str = "generated"
    max_iter: int | None = None
    max_wall_time_s: float = 1.0
    max_cpu_time_s: float = math.inf
    mu_strategy: str = "adaptive"
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    print_level: int = 0
    warm_start: bool = True
    warm_start_duals: bool = True
    hard_obstacles: bool = True
    rti_hessian_floor: float = 1e-6
    rti_slack_weight: float = 1e4
    unconverged: str = "best"

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = self._bad
        if self.solver not in SOLVERS:
            raise bad("solver", f"one of {SOLVERS}")
        if self.mu_strategy not in ("adaptive", "monotone"):
            raise bad("mu_strategy", "'adaptive' or 'monotone'")
        if self.unconverged not in UNCONVERGED:
            raise bad("unconverged", f"one of {UNCONVERGED}")
        if self.derivatives not in DERIVATIVES:
            raise bad("derivatives", f"one of {DERIVATIVES}")
        if self.solver == "fatrop" and self.derivatives != "casadi":
            raise bad("derivatives", "'casadi' with solver 'fatrop' (it reads the structure of the SX NLP)")
        it = self.max_iter
        if it is not None and (not isinstance(it, int) or isinstance(it, bool) or it < 1):
            raise bad("max_iter", "None or an integer >= 1")
        if self.solver == "sqp-rti" and it not in (None, 1):
            raise bad("max_iter", "None or 1 with solver 'sqp-rti' (one QP per control step)")
        if self.solver == "sqp-rti" and self.warm_start is not True:
            # one QP step from zero inputs each time, inside a trust region of a third of the limits
            raise bad("warm_start", "true with solver 'sqp-rti' (each step improves the previous plan)")
        for name in ("max_wall_time_s", "max_cpu_time_s", "tol", "acceptable_tol", "rti_hessian_floor",
                     "rti_slack_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and not isinstance(value, bool) and value > 0
                    and not math.isnan(value)):
                raise bad(name, "a number > 0 (inf allowed for the time limits)")
        for name in ("tol", "acceptable_tol"):
            if not math.isfinite(getattr(self, name)):
                raise bad(name, "finite")
        if not isinstance(self.print_level, int) or not 0 <= self.print_level <= 12:
            raise bad("print_level", "an integer in [0, 12]")
        for name in ("warm_start", "warm_start_duals", "hard_obstacles"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "a bool")
        if self.solver == "fatrop" and self.hard_obstacles:
            # FATROP's structure detection rejects the stage-wise collision inequalities (docs/nlp.md)
            raise bad("hard_obstacles", "False with solver 'fatrop'")

    @property
    def iterations(self) -> int:
        return DEFAULT_ITERATIONS[self.solver] if self.max_iter is None else self.max_iter


def prefer_iterate(iterate_free: bool, iterate_cost: float, fallback_free: bool,
                   fallback_cost: float) -> bool:
    """Whether an unconverged solve's last iterate beats the fallback: overlap-free before overlapping, then
    the lower smooth cost (a non-finite cost never wins; both rolled out from the same state)."""
    if not math.isfinite(iterate_cost):
        return False
    if iterate_free != fallback_free:
        return iterate_free
    return not math.isfinite(fallback_cost) or iterate_cost < fallback_cost


def _shift_rows(a: np.ndarray) -> np.ndarray:
    """Rows shifted one up, the last repeated (stage-wise warm start of states, inputs, multipliers)."""
    return np.concatenate([a[1:], a[-1:]], axis=0)


class NLPController:
    """Multiple-shooting NLP MPC on the smooth model cost (module docstring); `step` as the MPPI ones."""

    name = "nlp"

    def __init__(self, settings: NLPSettings | None = None, vehicle: VehicleParams | None = None,
                 limits: Limits | None = None, weights: CostWeights | None = None,
                 path: ReferencePath | None = None, v_ref_mps: float = 20.0) -> None:
        self.settings = s = settings or NLPSettings()
        if not isinstance(s, NLPSettings):
            raise TypeError(f"NLPController needs NLPSettings, got {type(s).__name__}")
        self.task = ControllerTask(vehicle, limits, weights, path, v_ref_mps, s.n_obstacles,
                                   s.n_path_segments, s.dt_s)
        self.vehicle, self.limits = self.task.vehicle, self.task.limits
        self.problem = tr = transcribe(s.horizon, s.n_obstacles, s.n_path_segments, s.hard_obstacles)
        self.solver = make_solver(tr, s)
        hi = self.task.rate_limits
        self.u_lo, self.u_hi = -hi, hi
        self.lbw, self.ubw = np.full(tr.n_w, -np.inf), np.full(tr.n_w, np.inf)
        self.lbw[tr.iu], self.ubw[tr.iu] = -hi, hi
        self.reset()

    def reset(self, u_init: np.ndarray | None = None) -> None:
        """Forget the previous solution (none, or the given (T, nu) input sequence as the next guess)."""
        T = self.settings.horizon
        self.u_last = None if u_init is None else input_sequence(u_init, T)
        self.x_last: np.ndarray | None = None
        self.lam_w: np.ndarray | None = None
        self.lam_g: np.ndarray | None = None
        self.solved_last = False
        # a stopped solve whose iterate lost to the fallback: (states, inputs, lam_x, lam_g) of that iterate,
        # the next solve's start instead of the applied fallback (IPOPT goes on where it stopped)
        self._resume: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    # --- parameters, guesses, fallback --------------------------------------------------------------
    def _fallback_inputs(self, x: np.ndarray, shift: bool) -> np.ndarray:
        """The previous plan shifted (or as it is), else maximum braking with the steering held."""
        if self.u_last is None:
            return self.task.braking_sequence(x, self.settings.horizon)
        return shifted(self.u_last) if shift else self.u_last.copy()

    def _guess(self, x: np.ndarray, p: np.ndarray, shift: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Initial point w0 and (if kept) multipliers: the previous solution shifted, x_0 = the new state."""
        tr, ns = self.problem, self.settings
        x_last, u_last, lam_x, lam_g_all, solved = self.x_last, self.u_last, self.lam_w, self.lam_g, \
            self.solved_last
        if self._resume is not None:
            x_last, u_last, lam_x, lam_g_all = self._resume
            solved, self._resume = True, None
        if ns.warm_start and x_last is not None and u_last is not None:
            X, U = x_last.copy(), u_last.copy()
            if shift:
                X, U = _shift_rows(X), _shift_rows(U)
                if ns.solver != "sqp-rti":  # the RTI takes the last stage's gap into its QP (0.6 ms saved)
                    X_end, _ = tr.roll(X[-1], U[-1:].repeat(tr.horizon, 0), p)  # one step past the old end
                    X[-1] = X_end[1]
            X[0] = x
            duals: dict[str, np.ndarray] = {}
            if ns.warm_start_duals and lam_g_all is not None and lam_x is not None and solved:
                lam_g, lam_h, lam_u = lam_g_all[tr.ig], lam_g_all[tr.ih], lam_x[tr.iu]
                if shift:
                    lam_g, lam_u = _shift_rows(lam_g), _shift_rows(lam_u)
                    lam_h = _shift_rows(lam_h) if lam_h.size else lam_h
                lg, lw = np.zeros(tr.n_g), np.zeros(tr.n_w)
                lg[tr.ig], lg[tr.ih], lw[tr.iu] = lam_g, lam_h, lam_u
                duals = {"lam_g0": lg, "lam_x0": lw}
            return tr.pack(X, U), duals
        U = np.zeros((tr.horizon, NU)) if self.u_last is None or not ns.warm_start else self.u_last
        X, _ = tr.roll(x, U, p)
        if not np.all(np.isfinite(X)):
            X = np.repeat(x[None, :], tr.horizon + 1, axis=0)
        return tr.pack(X, U), {}

    def _plan(self, x: np.ndarray, obs: np.ndarray, U: np.ndarray, X: np.ndarray, cost: float,
              fallback: bool, status: str, timings: dict[str, float], t0: float,
              converged: bool = True) -> Plan:
        s = self.settings
        U = np.clip(U, self.u_lo, self.u_hi)
        self.u_last, self.x_last = U.copy(), X.copy()  # the caller may edit the plan's arrays
        enc = most_critical(x, obs, self.vehicle, self.limits, s.tcpa_threshold_s, s.dcpa_gate)
        mode = ModeResult("nlp", True, 0, U, X, cost, 0.0 if fallback else 1.0, nominal_cost=cost)
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        return Plan(u_applied=U[0].copy(), u_plan=U, x_plan=X, cost=cost, modes=(mode,),
                    selected="fallback" if fallback else "nlp",
                    rollouts=np.zeros((0, s.horizon + 1, NX)), rollout_modes=np.zeros(0, int),
                    fallback=fallback, status=status, timings_ms=timings, converged=converged,
                    critical_obstacle=None if enc is None else int(self._rows[enc.index]),
                    tcpa_s=math.inf if enc is None else enc.tcpa_s)

    def _fallback(self, x: np.ndarray, obs: np.ndarray, p: np.ndarray | None, status: str, shift: bool,
                  timings: dict[str, float], t0: float,
                  rolled: tuple[np.ndarray, np.ndarray, float] | None = None) -> Plan:
        """The fallback plan; `rolled`: its inputs, states and cost when already rolled out from x."""
        if rolled is not None:
            U, X, cost = rolled
        else:
            U = np.clip(self._fallback_inputs(x, shift), self.u_lo, self.u_hi)
            X, cost = np.full((self.settings.horizon + 1, NX), np.nan), float("nan")
            if p is not None and np.all(np.isfinite(x)):
                X, cost = self.problem.roll(x, U, p)
        self.lam_w = self.lam_g = None
        self.solved_last = False
        self._resume = None
        plan = self._plan(x, obs, U, X, cost, True, status, timings, t0)
        if not np.all(np.isfinite(X)):
            self.x_last = None  # no usable primal guess: the next solve starts from a rollout
        return plan

    # --- the control step ---------------------------------------------------------------------------
    def step(self, x: np.ndarray, obstacles: Any = (), path: ReferencePath | None = None,
             v_ref_mps: float | None = None, shift: bool = True) -> Plan:
        """One control step from state x (nx,) with perceived obstacles (n, 5) `(x, y, vx, vy, radius)`.

        `shift=False` re-solves from the last solution unshifted (a further solve at the same time).
        """
        t0 = time.perf_counter()
        ns = self.settings
        timings: dict[str, float] = {}
        x = state_vector(x)
        obstacles = obstacle_rows(obstacles)
        self.task.check_task(path, v_ref_mps)
        self._rows = np.zeros(0, int)  # this step's held obstacle rows' indices in `obstacles` (`_plan`)
        if not np.all(np.isfinite(x)):
            return self._fallback(x, np.zeros((0, 5)), None, "non-finite state", shift, timings, t0)
        obs, self._rows = self.task.select_obstacles(x, obstacles)
        p = self.task.pack(obs, path, v_ref_mps)
        w0, duals = self._guess(x, p, shift)
        timings["setup"] = 1e3 * (time.perf_counter() - t0)
        t = time.perf_counter()
        try:
            res = self.solver(x0=w0, p=np.r_[x, p], lbx=self.lbw, ubx=self.ubw, lbg=self.problem.lbg,
                              ubg=self.problem.ubg, **duals)
            stats = self.solver.stats()
        except (RuntimeError, np.linalg.LinAlgError) as err:  # never raise inside the control loop for a
            # solver error (IPOPT's, or the RTI's eigen-decomposition on an extreme state)
            timings["solve"] = 1e3 * (time.perf_counter() - t)
            return self._fallback(x, obs, p, f"solver error: {err}", shift, timings, t0)
        timings["solve"] = 1e3 * (time.perf_counter() - t)
        status, ok = self._status(stats, timings["solve"])
        w = np.asarray(res["x"]).ravel()
        cost = float(res["f"])
        if ok and not (np.all(np.isfinite(w)) and math.isfinite(cost)):
            status, ok = "non-finite solution", False
        timings["iterations"] = float(stats.get("iter_count", float("nan")))
        for phase in ("preparation", "feedback"):  # sqp-rti
            if f"t_{phase}_ms" in stats:
                timings[phase] = float(stats[f"t_{phase}_ms"])
        if not ok and ns.solver == "ipopt" and ns.unconverged == "best" and status in LIMIT_STATUS \
                and np.all(np.isfinite(w)):
            return self._stopped_solve(x, obs, p, w, res, status, shift, timings, t0)
        if ok and ns.solver == "sqp-rti" and stats.get("step_size") == 0.0:
            return self._stalled_step(x, obs, p, w, status, timings, t0)
        if not ok:
            return self._fallback(x, obs, p, status, shift, timings, t0)
        X, U = self.problem.unpack(w)
        self._keep_duals(res)
        return self._plan(x, obs, U, X, cost, False, status, timings, t0)

    def _keep_duals(self, res: dict[str, Any]) -> None:
        self.lam_w, self.lam_g = np.asarray(res["lam_x"]).ravel(), np.asarray(res["lam_g"]).ravel()
        self.solved_last = True

    def _stalled_step(self, x: np.ndarray, obs: np.ndarray, p: np.ndarray, w: np.ndarray, status: str,
                      timings: dict[str, float], t0: float) -> Plan:
        """An RTI step whose line search kept its guess (every QP step raised the merit). The same guess
        would give the same QP at the next step, so the plan would never change again: the guess is judged
        against maximum braking (steering held) as a stopped solve's iterate against the fallback
        (`prefer_iterate`; `unconverged = "fallback"`: braking), and the next step starts from the plan
        applied."""
        _, U_guess = self.problem.unpack(w)
        U_brake = self.task.braking_sequence(x, self.settings.horizon)
        better, (U_guess, X_g, J_g), (U_brake, X_b, J_b) = self._judge(x, p, U_guess, U_brake)
        status = f"{status}: every step raised the merit"
        if not (self.settings.unconverged == "best" and better):
            return self._fallback(x, obs, p, f"{status}; braking applied (cost {J_b:.4g} against the "
                                  f"guess's {J_g:.4g})", True, timings, t0, rolled=(U_brake, X_b, J_b))
        self.solved_last = False
        return self._plan(x, obs, U_guess, X_g, J_g, False, f"{status}; the guess is kept (cost {J_g:.4g} "
                          f"against braking's {J_b:.4g})", timings, t0, converged=False)

    def _judge(self, x: np.ndarray, p: np.ndarray, U_candidate: np.ndarray,
               U_alternative: np.ndarray) -> tuple:
        """(whether the candidate is the better plan, (U, X, J) of the candidate, (U, X, J) of the
        alternative): both clipped to the rate limits and rolled out from x on the model, ranked by
        `prefer_iterate` (overlap-free first, then the lower smooth cost; a non-finite rollout never wins)."""
        tr, rolled = self.problem, []
        for U in (U_candidate, U_alternative):
            U = np.clip(U, self.u_lo, self.u_hi)
            X, J = tr.roll(x, U, p)
            rolled.append((U, X, J))
        (U_c, X_c, J_c), (_, X_a, J_a) = rolled
        if not np.all(np.isfinite(X_c)):
            J_c = math.nan
        better = prefer_iterate(tr.min_overlap_margin(X_c, p) >= 0, J_c,
                                tr.min_overlap_margin(X_a, p) >= 0, J_a)
        return better, (U_c, X_c, J_c), rolled[1]

    def _stopped_solve(self, x: np.ndarray, obs: np.ndarray, p: np.ndarray, w: np.ndarray,
                       res: dict[str, Any], status: str, shift: bool, timings: dict[str, float],
                       t0: float) -> Plan:
        """The plan of a solve stopped at its limits: the better of its last iterate and the fallback
        (module docstring), both rolled out from x on the model, so the applied plan is never the worse of
        the two on the model. Either way the next solve starts from the iterate and its multipliers
        (IPOPT goes on where it stopped)."""
        X_iter, U_iter = self.problem.unpack(w)
        better, (U_iter, X_it, J_it), (U_fb, X_fb, J_fb) = self._judge(x, p, U_iter,
                                                                     self._fallback_inputs(x, shift))
        if not better:
            plan = self._fallback(x, obs, p, f"{status}; its last iterate was the worse plan", shift, timings,
                                  t0, rolled=(U_fb, X_fb, J_fb))
            lam_x, lam_g = np.asarray(res["lam_x"]).ravel(), np.asarray(res["lam_g"]).ravel()
            self._resume = (X_iter, U_iter, lam_x, lam_g)
            return plan
        self._keep_duals(res)
        plan = self._plan(x, obs, U_iter, X_it, J_it, False,
                          f"{status}; last iterate applied "
                          f"(cost {J_it:.4g} against the fallback's {J_fb:.4g})",
                          timings, t0, converged=False)
        self.x_last = X_iter  # IPOPT's own iterate (with its defects) continues best with its multipliers
        return plan

    def _status(self, stats: dict[str, Any], solve_ms: float) -> tuple[str, bool]:
        """(the solver's return status, whether the result counts as a solution)."""
        ns = self.settings
        status = str(stats.get("return_status", "unknown"))
        ok = bool(stats.get("success")) or status in ACCEPTED_STATUS
        if ok and ns.solver != "ipopt" and solve_ms > 1e3 * ns.max_wall_time_s:
            status, ok = f"{status}; time limit exceeded ({solve_ms:.1f} ms)", False
        return status, ok


__all__ = ["NLPController", "NLPSettings", "SOLVERS", "prefer_iterate"]
