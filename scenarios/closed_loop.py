"""Closed loop: the plant at 1 kHz, a controller at 20 Hz, perception, metrics and the run's trace.

Per control period (50 plant steps of 1 ms):
1. state estimate: the plant's X, Y, psi, vx, vy, r; theta = the arc length of the path point closest to
   the car (a projection, so that a swerve does not leave theta running ahead of the car); delta and ax
   per `actuation` (`scenarios.actuation`): the measured actuator outputs ("lead", the default) or the
   controller's own command integrators ("integrate"). Optional Gaussian measurement noise.
2. perceived obstacles (latched reveal, `scenarios.world.Perception`);
3. `plan = controller.step(x_est, obstacles)`; "integrate": the applied rates (steer rate, jerk) are held
   for the period and integrated at 1 kHz into the steer-angle and acceleration commands; "lead": the
   commands are the plan's steer angle and acceleration one actuator lag ahead (both clipped to the
   limits). In latency mode the new plan takes effect only after the measured solve time; otherwise the
   plant waits for the controller (lockstep).
4. checks every 5 ms: collision (an ego collision circle overlaps an obstacle's true shape), off road (a
   body corner beyond a road edge), loss of control (the plant's spin flag).
The run ends at the goal (passed `goal_s_m`), a safe stop (speed < 0.1 m/s held 0.5 s, no collision),
a collision, loss of control, or the time-out. Deterministic per seed.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from mmppi.modes import MODES
from mmppi.settings import ControllerSettings
from model.params import Limits
from model.vehicle import NX, Input, State
from scenarios.actuation import DEFAULT_ACTUATION, Actuation
from scenarios.catalog import Scenario
from scenarios.faults import NOISE_STD, Faults
from scenarios.metrics import (
    StandingCheck,
    StopDetector,
    clearance_m,
    comes_towards,
    corridor_obstacles,
    drives_away,
    nearest_obstacle,
    path_blocked,
)
from scenarios.metrics import first_obstacle_s as first_obstacle_s_of
from scenarios.metrics import off_road as is_off_road
from scenarios.plant_params import PlantParams
from scenarios.prediction_params import prediction_vehicle

if TYPE_CHECKING:
    from scenarios.plant import Plant

PLANT_DT_S = 1e-3
NOISE_SCALE = np.array([NOISE_STD[k] for k in ("x_m", "y_m", "psi_rad", "vx_mps", "vy_mps")])
#: The default control period (a run uses its controller's `settings.dt_s`).
CONTROL_DT_S = ControllerSettings().dt_s
CHECK_EVERY = 5  # plant steps between collision / off-road checks
SIDESLIP_MIN_SPEED_MPS = 2.0
CONTROLLERS = ("mmppi", "mppi", "mppi-zero", "mmppi-reroll", "nlp")
TRACE_FIELDS = ("t_s", "x_m", "y_m", "psi_rad", "vx_mps", "vy_mps", "r_radps", "steer_rad", "ax_mps2",
                "ay_mps2", "friction_use", "sideslip_rad", "theta_m", "cmd_steer_rad", "cmd_ax_mps2",
                "u_steer_rate_radps", "u_jerk_mps3", "solve_ms", "tcpa_s", "n_perceived", "fallback",
                "unconverged", *(f"w_{m}" for m in MODES), "modes_active", "guard", "mode_relief", "ess",
                "temperature", "plan_cost")


@dataclass
class RunResult:
    """Everything a run produced: the summary (keys: docs/closed_loop.md), 20 Hz trace, plans for figures."""

    summary: dict[str, Any]
    trace: dict[str, np.ndarray]
    plans_xy: np.ndarray  # (n_steps, T+1, 2) planned positions per control step
    rollouts_xy: list[np.ndarray] = field(default_factory=list)  # per step (n, T+1, 2)
    rollout_modes: list[np.ndarray] = field(default_factory=list)
    selected: list[str] = field(default_factory=list)
    reveal_step: int | None = None
    events: dict[str, float] = field(default_factory=dict)


def make_controller(name: str, scenario: Scenario, backend: str | None = None, seed: int | None = None,
                    samples: int | None = None, settings: Any = None, task: Any = None) -> Any:
    """A controller for the scenario: prediction model from the plant vehicle (`prediction_params`), the
    scenario's friction known, reference speed = scenario speed.

    `name`: "mmppi", "mppi" (the paper's baseline), "mppi-zero" (the baseline plus a zero-noise sample),
    "mmppi-reroll" (MMPPI with the "nominal-reroll" combination) or "nlp". `settings`: `MPPISettings` for the
    sampling controllers (backend, seed and samples as `run_settings` resolves them), `NLPSettings` for
    "nlp". `task`: a `scenarios.user_files.Task` (a vehicle file's prediction-model fields, limits and
    weights).
    """
    from mmppi.settings import MPPISettings

    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    kwargs = task_kwargs(scenario, task)
    if name == "nlp":
        from mmppi.nlp import NLPController, NLPSettings

        return NLPController(settings if isinstance(settings, NLPSettings) else NLPSettings(), **kwargs)
    from mmppi.controller import MPPI, MPPIZero, MultiModalMPPI

    backend, seed, samples = run_settings(settings, backend, seed, samples)
    s = settings if isinstance(settings, MPPISettings) else MPPISettings(backend=backend, seed=seed,
                                                                         samples=samples)
    if name == "mmppi-reroll":
        return MultiModalMPPI(s.replace(combination="nominal-reroll"), **kwargs)
    return {"mmppi": MultiModalMPPI, "mppi": MPPI, "mppi-zero": MPPIZero}[name](s, **kwargs)


def run_faults(scenario: Scenario, faults: Faults | None = None) -> Faults:
    """The faults a run injects: the scenario's own `[faults]` with `faults` (the command's) over them."""
    return scenario.faults.merged(**(faults.changes if faults else {}))


def check_friction_belief(faults: Faults, task: Any = None) -> None:
    """ValueError when a vehicle file's `mu` (`task`) and a fault's `mu_estimate` (`faults`, `run_faults`)
    both set the controller's belief about the friction: the file's would silently win. Checked by the
    commands before they write anything, and by every run."""
    file_vehicle = dict(getattr(task, "vehicle", ()) or ())
    if faults.mu_estimate is not None and "mu" in file_vehicle:
        raise ValueError(f"the vehicle file sets mu = {file_vehicle['mu']!r} and a fault sets the "
                         f"controller's friction estimate mu_estimate = {faults.mu_estimate!r}: use one")


#: backend, seed and samples of a run without settings that say otherwise
RUN_DEFAULTS = {"backend": "c", "seed": 0, "samples": 2600}


def run_settings(settings: Any, backend: str | None, seed: int | None,
                 samples: int | None) -> tuple[str, int, int]:
    """(backend, seed, samples) of a run: those given, else the sampling controller's `settings`' (an
    `MPPISettings`), else `RUN_DEFAULTS`; a value given that differs from the settings' is a ValueError."""
    from mmppi.settings import MPPISettings

    given = {"backend": backend, "seed": seed, "samples": samples}
    out = {}
    for key, value in given.items():
        own = getattr(settings, key) if isinstance(settings, MPPISettings) else None
        if value is not None and own is not None and value != own:
            raise ValueError(f"{key}={value!r} and settings.{key} = {own!r} disagree: give one (leave "
                             f"{key} out to use the settings', or settings.replace({key}=...))")
        out[key] = value if value is not None else own if own is not None else RUN_DEFAULTS[key]
    return out["backend"], out["seed"], out["samples"]


def task_kwargs(scenario: Scenario, task: Any = None) -> dict[str, Any]:
    """The controller's task for the scenario: the prediction vehicle (the plant car on the road's friction,
    with a vehicle file's fields), limits and weights (the file's, else the defaults), path and speed."""
    vehicle = task.prediction_vehicle(scenario.mu) if task is not None else prediction_vehicle(scenario.mu)
    out = dict(vehicle=vehicle, path=scenario.path, v_ref_mps=scenario.speed_mps)
    if task is not None:
        out.update(limits=task.limits, weights=task.weights)
    return out


def plant_steps_per_period(dt_s: float) -> int:
    """Plant steps per control period; ValueError unless `dt_s` is a positive multiple of the plant step
    (a shorter period would freeze the plant, another would be rounded silently)."""
    steps = round(dt_s / PLANT_DT_S)
    if steps < 1 or abs(dt_s - steps * PLANT_DT_S) > 1e-9:
        raise ValueError(f"dt_s = {dt_s!r}: the control period must be a positive multiple of the plant's "
                         f"{PLANT_DT_S * 1e3:g} ms step (0.05 = 20 Hz)")
    return steps


def plant_params(steer_rate_scale: float = 1.0) -> PlantParams:
    """The plant's parameters; `steer_rate_scale` scales its steering actuator's rate limit (a fault)."""
    params = PlantParams()
    if steer_rate_scale != 1.0:
        steering = dataclasses.replace(params.steering,
                                       rate_limit_per_s=params.steering.rate_limit_per_s * steer_rate_scale)
        params = dataclasses.replace(params, steering=steering)
    return params


def make_plant(kind: str, scenario: Scenario, steer_rate_scale: float = 1.0) -> Any:
    """The plant on the scenario's road; `steer_rate_scale` scales its steering actuator's rate limit."""
    params = plant_params(steer_rate_scale)
    if kind == "double-track":
        from scenarios.plant import DoubleTrackPlant

        return DoubleTrackPlant(params, mu=scenario.mu)
    if kind == "commonroad-std":
        from scenarios.commonroad_plant import CommonRoadPlant

        return CommonRoadPlant(params, mu=scenario.mu)
    raise ValueError(f"unknown plant {kind!r}; choose double-track or commonroad-std")


class Controller(Protocol):
    """What the closed loop needs from a controller (`MultiModalMPPI`, `MPPI`, `NLPController`, or your own):
    `settings.dt_s` (its period and prediction step [s]), `settings.horizon`, and `step(x, obstacles)` with
    x the (nx,) state estimate `model.vehicle.State` and obstacles the (n, 5) perceived rows
    `(x, y, vx, vy, radius)`, returning an `mmppi.plan.Plan` (`u_applied`, `u_plan`, `x_plan` and
    `selected` are what the loop uses; the rest may keep their defaults). An optional `name` labels it."""

    settings: Any

    def step(self, x: np.ndarray, obstacles: Any = ()) -> Any: ...


def run_closed_loop(scenario: Scenario, controller: str | Controller = "mmppi", backend: str | None = None,
                    seed: int | None = None, samples: int | None = None, plant: str | Plant = "double-track",
                    latency: bool = False,
                    progress: Any = None, settings: Any = None, faults: Faults | None = None,
                    actuation: str = DEFAULT_ACTUATION, optimality: bool = False,
                    task: Any = None) -> RunResult:
    """Run one scenario closed loop; `progress(text)` is called about once per simulated second.

    `faults` (`scenarios.faults`) are added to the scenario's own `[faults]`. `actuation`: how plans become
    actuator commands, "integrate" or "lead" (`scenarios.actuation`). `optimality`: score every applied
    plan against the converged NLP optimum from the same state (`scenarios.optimality`; not for "nlp").

    `controller` and `plant` are names (`CONTROLLERS`; "double-track", "commonroad-std") or instances
    following `Controller` and `scenarios.plant.Plant`. An instance is used as it is: a controller instance
    keeps its own prediction model (a friction fault's belief does not reach it), and a plant instance gets
    the scenario's road friction as its `mu`; the actuation's lead uses the plant's `params` if it has them
    (`scenarios.plant_params.PlantParams`), else the default plant's actuators.

    `backend`, `seed`, `samples` (None: c, 0, 2600): with `settings` (`MPPISettings`) given, None takes the
    settings' value and another value than theirs is a ValueError (a seed loop over one settings object
    would otherwise run one seed many times); `seed` also seeds the perception noise.
    """
    backend, seed, samples = run_settings(settings, backend, seed, samples)
    rng = np.random.default_rng(seed)
    faults = run_faults(scenario, faults)
    world = dataclasses.replace(scenario, mu=faults.road_mu or scenario.mu)
    believed = dataclasses.replace(world, mu=faults.mu_estimate or world.mu)
    check_friction_belief(faults, task)
    own_controller = not isinstance(controller, str)
    ctl = controller if own_controller else make_controller(controller, believed, backend, seed, samples,
                                                             settings, task)
    controller = getattr(ctl, "name", type(ctl).__name__) if own_controller else controller
    checker = None
    if optimality and controller != "nlp":
        from scenarios.optimality import OptimalityCheck

        checker = OptimalityCheck(getattr(ctl, "settings", None), **task_kwargs(believed, task))
    if isinstance(plant, str):
        sim = make_plant(plant, world, faults.steer_rate_scale)
    else:
        if faults.steer_rate_scale != 1.0:
            raise ValueError("the slow-steering fault needs a named plant (it changes the plant's "
                             "parameters)")
        sim, plant = plant, type(plant).__name__
        sim.mu = world.mu
    body = prediction_vehicle(world.mu)  # the ego body (the plant car's)
    lim = task.limits if task is not None and task.limits is not None else Limits()  # command limits
    perception = world.perception(body)
    delayed: deque[tuple[float, float]] = deque([(0.0, 0.0)] * round(faults.actuator_delay_s / PLANT_DT_S))
    overrun_done = not faults.overrun_at_reveal
    last_plan = None
    path = scenario.path
    x0, y0, psi0 = (float(v) for v in path.point(0.0))
    sim.reset(x_m=x0 - math.sin(psi0) * scenario.ego_y_m, y_m=y0 + math.cos(psi0) * scenario.ego_y_m,
              psi_rad=psi0, speed_mps=scenario.speed_mps)
    control_dt_s = ctl.settings.dt_s
    sim_params = getattr(sim, "params", None)
    act = Actuation(actuation, sim_params if isinstance(sim_params, PlantParams)
                    else plant_params(faults.steer_rate_scale), lim, control_dt_s)
    steps_per_ctrl = plant_steps_per_period(control_dt_s)
    first_obstacle_s = first_obstacle_s_of(path, scenario.obstacles, scenario.goal_s_m,
                                          0.5 * body.body_length_m + body.body_centre_ahead_of_cog_m)
    theta = 0.0
    rows: list[list[float]] = []
    plans_xy, rollouts_xy, rollout_modes, selected = [], [], [], []
    events: dict[str, Any] = {}
    min_clear, off_road, collision, stop = math.inf, False, False, StopDetector()
    # the current rest (speed below the stop threshold): "" none, "pending", "justified" (it follows
    # a perceived obstacle in the way) or "clear" (it stood with the way clear: it no longer counts)
    rest = ""

    def seen_by(t_s: float) -> list:
        """The obstacles the controller had perceived by time t (a late-reveal fault delays them)."""
        return [ob for ob in world.obstacles
                if perception.seen_at_s.get(ob.name, math.inf) + faults.reveal_delay_s <= t_s + 1e-9]

    reveal_step, solve_ms, invalid = None, [], ""
    dropped, dropped_run, longest_dropped_run = 0, 0, 0  # plans dropped (--latency): all, in a row, most
    standing: StandingCheck | None = None  # the last confirmed stop's look at the road users' motion
    end_reason = "timeout"
    wall0 = time.perf_counter()

    for k in range(int(math.ceil(scenario.duration_s / control_dt_s))):
        st = sim.state
        t = st.t_s
        theta = path.project(st.x_m, st.y_m, theta)
        x_est = np.zeros(NX)
        x_est[[State.X, State.Y, State.PSI, State.VX, State.VY, State.R]] = (
            st.x_m, st.y_m, st.psi_rad, st.vx_mps, st.vy_mps, st.r_radps)
        if faults.state_noise:
            x_est[[State.X, State.Y, State.PSI, State.VX, State.VY]] += rng.normal(0.0, NOISE_SCALE)
        x_est[State.THETA] = theta
        x_est[State.DELTA], x_est[State.AX] = act.estimate(st.steer_rad, st.accel_actuator_mps2)
        speed = math.hypot(st.vx_mps, st.vy_mps)
        if "speed_at_first_obstacle_mps" not in events and theta >= first_obstacle_s:
            events["speed_at_first_obstacle_mps"] = speed
        perceived = _faulty(perception, perception.perceive(t, np.array([st.x_m, st.y_m]), st.psi_rad, speed),
                            t, faults, control_dt_s)
        if len(perceived) and reveal_step is None:
            reveal_step, events["reveal_s"] = k, t
        plan = ctl.step(x_est, perceived)
        if not overrun_done and reveal_step is not None and last_plan is not None:
            # the step overran its period: the previous plan's next input is applied instead
            overrun_done, events["overrun_s"] = True, t
            plan = dataclasses.replace(plan, u_applied=last_plan.u_plan[1].copy(),
                                       u_plan=last_plan.u_plan[1:])
        last_plan = plan
        if checker is not None:
            checker.check(x_est, perceived, plan.u_plan)
        solve = plan.timings_ms.get("total", float("nan"))
        solve_ms.append(solve)
        selected.append(plan.selected)
        plans_xy.append(plan.x_plan[:, [State.X, State.Y]].astype(np.float32))
        rollouts_xy.append(plan.rollouts[:, :, [State.X, State.Y]].astype(np.float32))
        rollout_modes.append(plan.rollout_modes)
        rows.append([t, st.x_m, st.y_m, st.psi_rad, st.vx_mps, st.vy_mps, st.r_radps, st.steer_rad,
                     st.ax_mps2, st.ay_mps2, float(np.max(st.friction_usage)), st.sideslip_rad, theta,
                     act.steer_rad, act.ax_mps2, plan.u_applied[Input.DELTA_RATE], plan.u_applied[Input.JERK],
                     solve,
                     plan.tcpa_s, len(perceived), float(plan.fallback), float(not plan.converged),
                     *(plan.share(m) for m in MODES),
                     float(bool(plan.modes_active_reason)), float(bool(plan.guard)), float(plan.mode_relief),
                     plan.ess,
                     plan.temperature, plan.cost])
        if latency and not math.isfinite(solve):
            raise ValueError(f"--latency needs each plan's solve time, but {getattr(ctl, 'name', 'the')} "
                             "controller's Plan has no finite timings_ms['total'] [ms]")
        # with latency a solve of a whole period or more is dropped (delay = the period: never applied); the
        # actuators keep following the previous plan, and the next step plans afresh (docs/closed_loop.md)
        delay = min(int(round(solve)), steps_per_ctrl) if latency else 0
        dropped_now = delay == steps_per_ctrl
        dropped, dropped_run = dropped + dropped_now, dropped_run + 1 if dropped_now else 0
        longest_dropped_run = max(longest_dropped_run, dropped_run)
        for j in range(steps_per_ctrl):
            if j == delay:
                act.apply(t, plan.u_applied, plan.u_plan, x_est[State.DELTA], x_est[State.AX])
            try:
                cmd_steer, cmd_ax = act.command(sim.state.t_s, PLANT_DT_S)
                if delayed:
                    delayed.append((cmd_steer, cmd_ax))
                    sim.step(*delayed.popleft())
                else:
                    sim.step(cmd_steer, cmd_ax)
                if not math.isfinite(sim.state.x_m + sim.state.vx_mps + sim.state.psi_rad):
                    raise FloatingPointError("non-finite plant state")
            except Exception as err:  # noqa: BLE001 - a plant failure ends the run, which still reports
                end_reason, events["plant_failure"] = "plant_failure", f"{type(err).__name__}: {err}"
                break
            if j % CHECK_EVERY == CHECK_EVERY - 1:
                st = sim.state
                gap = clearance_m(st.x_m, st.y_m, st.psi_rad, st.t_s, world.obstacles, body)
                if math.isnan(gap) and not invalid:  # a metric that cannot be computed is never a success
                    invalid = f"clearance not computable (NaN) at t = {st.t_s:.3f} s"
                min_clear = min(min_clear, gap)
                if gap < 0 and not collision:
                    collision, events["collision_s"] = True, st.t_s
                    events["collision_with"] = nearest_obstacle(st.x_m, st.y_m, st.psi_rad, st.t_s,
                                                                world.obstacles, body)
                if not off_road and is_off_road(st.x_m, st.y_m, st.psi_rad, path, theta, body):
                    off_road, events["off_road_s"] = True, st.t_s
        st = sim.state
        if end_reason == "plant_failure":
            break
        if sim.loss_of_control is not None:
            end_reason, events["loss_of_control_s"] = "loss_of_control", sim.loss_of_control
            break
        if collision:
            end_reason = "collision"
            break
        if path.project(st.x_m, st.y_m, theta) >= scenario.goal_s_m:
            end_reason = "goal"
            break
        speed = math.hypot(st.vx_mps, st.vy_mps)
        confirmed = stop.update(st.t_s, speed)
        if stop.since_s is None:
            rest = ""
        elif rest in ("", "pending"):
            # a rest is a reaction to an obstacle only if one the controller had perceived before the car
            # came to rest blocks the way at some moment of it: a car that stops for nothing (a failing
            # controller on its fallback, say) and has an obstacle in the way later has not stopped *before*
            # it; once justified, any perceived obstacle in the way may keep the stop justified
            before_rest = seen_by(stop.since_s)
            blocked_now = bool(before_rest) and path_blocked(st.x_m, st.y_m, st.psi_rad, st.t_s, before_rest,
                                                             path, theta, scenario.goal_s_m, body)
            rest = "justified" if blocked_now else "pending"
        if confirmed:
            # a stop ends the run (a success) only before an obstacle that blocks the way, and only while
            # nothing in the way comes towards the car (an oncoming car would hit it: the run goes on);
            # standing still with the way clear is no solution, so the run goes on (to the goal, or to a
            # timeout), and that rest can no longer count (a "clear" rest: it must drive off and stop anew)
            in_way = corridor_obstacles(st.x_m, st.y_m, st.psi_rad, st.t_s, world.obstacles, path, theta,
                                        scenario.goal_s_m, body)
            seen = {ob.name for ob in seen_by(st.t_s)}
            blocked = rest == "justified" and any(ob.name in seen and not drives_away(along, across)
                                                  for ob, along, across in in_way)
            if blocked and (standing is None or not standing.holds_for(st.x_m, st.y_m, st.psi_rad)):
                # whether the car, standing here, stays clear of every road user's true motion until
                # the scenario's end (one coming from behind or across hits a car that stopped "safely")
                standing = StandingCheck.at(st.x_m, st.y_m, st.psi_rad, st.t_s, scenario.duration_s,
                                            world.obstacles, body)
            if (blocked and standing is not None and standing.clear
                    and not any(comes_towards(along) for _, along, _ in in_way)):
                end_reason = "stopped"
                events["stopped_before_first_obstacle"] = bool(path.project(st.x_m, st.y_m, theta)
                                                               < first_obstacle_s)
                break
            if not blocked:
                rest = "clear"
                events.setdefault("stopped_clear_s", st.t_s)
        if progress and (k + 1) % 20 == 0:
            progress(f"  t = {st.t_s:4.1f} s  v = {speed * 3.6:5.1f} km/h  mode = {plan.selected:8s} "
                     f"solve = {np.mean(solve_ms[-20:]):6.2f} ms")

    trace = {name: np.array([r[i] for r in rows]) for i, name in enumerate(TRACE_FIELDS)}
    outcome = {"collision": collision, "off_road": off_road, "end": end_reason, "min_clear": min_clear,
               "invalid": invalid, "reveal_step": reveal_step, "dropped": dropped,
               "dropped_run": longest_dropped_run}
    summary = _summary(world, controller, backend, seed, samples, ctl, sim, trace, selected, solve_ms,
                       outcome, events, plant, latency, time.perf_counter() - wall0)
    summary["faults"], summary["actuation"] = faults.active, actuation
    if controller == "nlp":
        summary["nlp_solver"] = ctl.settings.solver
        summary["nlp_derivatives"] = ctl.settings.derivatives
        # every field off its default, from --nlp-settings, [nlp] or a shared --setting alike
        summary["nlp_settings"] = ctl.settings.changed()
    if task is not None:
        summary["task_overrides"] = task.as_summary()
    if checker is not None:
        trace.update(checker.arrays())
        summary["optimality"] = checker.summary()
    return RunResult(summary, trace, np.array(plans_xy), rollouts_xy, rollout_modes, selected, reveal_step,
                     events)


def controller_failure(end: str, fallback_steps: int, dropped_plans: int, steps: int, latency: bool,
                       longest_dropped_run: int = 0, horizon_steps: int = 0) -> str | None:
    """Why a run that ended in the goal or a stop is still no success of its controller, or None.

    A stop after a fallback step may be the fallback's (MPPI brakes; a controller that fails at every step
    brakes to a standstill, and an obstacle in the way from the start made that a "safe stop"); on the way
    to the goal the fallback counts as the controller's own safety net. With `--latency` a run in which no
    plan was applied, or in which the car drove on one plan for its whole horizon or longer (that many
    solves in a row a period or longer), was not controlled.
    """
    if end == "stopped" and fallback_steps:
        return f"stopped after {fallback_steps} fallback step(s): the stop may be the fallback's"
    if latency and steps and dropped_plans == steps:
        return f"no plan was applied: all {steps} solves took a whole control period or longer"
    if latency and horizon_steps and longest_dropped_run >= horizon_steps:
        return (f"{longest_dropped_run} plans in a row were dropped (solves of a period or longer): the car "
                f"drove on one plan for its whole horizon ({horizon_steps} steps) or longer")
    return None


def _faulty(perception: Any, rows: np.ndarray, t_s: float, faults: Faults, control_dt_s: float) -> np.ndarray:
    """The perceived rows minus those a perception fault hides at time t (late reveal, dropout)."""
    if not (faults.reveal_delay_s or faults.dropout_s) or not len(rows):
        return rows
    seen = [ob.name for ob in perception.obstacles  # the rows' order (`Perception.perceive`): one per circle
            if ob.present(t_s) and ob.name in perception.seen_at_s for _ in range(ob.circles)]
    keep = []
    for row, name in zip(rows, seen, strict=True):
        age = t_s - perception.seen_at_s[name]
        late = age < faults.reveal_delay_s - 1e-9
        dropped = faults.dropout_s > 0 and control_dt_s - 1e-9 <= age < control_dt_s + faults.dropout_s - 1e-9
        if not (late or dropped):
            keep.append(row)
    return np.array(keep, dtype=float).reshape(-1, 5)


def _summary(scenario: Scenario, controller: str, backend: str, seed: int, samples: int, ctl: Any, sim: Any,
             trace: dict[str, np.ndarray], selected: list[str], solve_ms: list[float],
             outcome: dict[str, Any], events: dict[str, Any], plant: str, latency: bool,
             wall_s: float) -> dict[str, Any]:
    """The run's `summary.json` content (its keys: docs/closed_loop.md, "Outputs")."""
    st = sim.state
    end, collision, off_road = outcome["end"], outcome["collision"], outcome["off_road"]
    valid = not outcome["invalid"]
    fallback_steps = int(trace["fallback"].sum())
    failure = controller_failure(end, fallback_steps, outcome["dropped"], len(solve_ms), latency,
                                 outcome["dropped_run"], ctl.settings.horizon)
    success = valid and not collision and not off_road and end in ("goal", "stopped") and failure is None
    solve_arr = np.array(solve_ms)
    after = slice(outcome["reveal_step"] or 0, None) if outcome["reveal_step"] is not None else slice(0, 0)
    ess = trace["ess"][after]
    ess = ess[np.isfinite(ess)]
    min_clear = outcome["min_clear"]
    moving = np.hypot(trace["vx_mps"], trace["vy_mps"]) > SIDESLIP_MIN_SPEED_MPS
    return {
        # the controller's own settings where it has them (a --settings file may set backend and samples)
        "scenario": scenario.name, "controller": controller,
        # a re-centred CommonRoad map: the trace's positions are the file's minus this shift
        **({"frame": scenario.facts["frame"]} if "frame" in scenario.facts else {}),
        "backend": getattr(ctl.settings, "backend", backend), "seed": getattr(ctl.settings, "seed", seed),
        "samples": getattr(ctl.settings, "samples", samples), "horizon": ctl.settings.horizon,
        "mu": scenario.mu,
        "ttc_s": scenario.reveal_ttc_s if scenario.reveal == "ttc" else None,
        "success": bool(success), "valid": valid, "invalid_reason": outcome["invalid"] or None,
        "controller_failure": failure,
        "collision": bool(collision), "off_road": bool(off_road),
        "loss_of_control": sim.loss_of_control is not None, "end": end,
        "min_clearance_m": float(min_clear) if math.isfinite(min_clear) else None,
        # sideslip is ill-defined near standstill: counted above SIDESLIP_MIN_SPEED_MPS only
        "max_abs_sideslip_deg": float(np.degrees(np.abs(np.where(moving, trace["sideslip_rad"], 0.0)).max())),
        "max_abs_yaw_rate_radps": float(np.abs(trace["r_radps"]).max()),
        "max_lateral_accel_mps2": float(np.abs(trace["ay_mps2"]).max()),
        "initial_speed_mps": float(scenario.speed_mps),
        "final_speed_mps": float(math.hypot(st.vx_mps, st.vy_mps)), "stopped": end == "stopped",
        "stopped_before_first_obstacle": bool(events.get("stopped_before_first_obstacle", False)),
        # when the car first stood still with the way ahead clear (metrics.path_blocked), which does not end
        # the run; None if it never did
        "stopped_clear_s": events.get("stopped_clear_s"),
        "speed_at_first_obstacle_mps": events.get("speed_at_first_obstacle_mps"),
        "sim_time_s": float(st.t_s),
        "solve_ms": {"mean": float(solve_arr.mean()), "p50": float(np.percentile(solve_arr, 50)),
                     "p99": float(np.percentile(solve_arr, 99)), "max": float(solve_arr.max())},
        "modes_selected": dict(Counter(selected)),
        # each mode's share of the weight after the reveal: its largest and its mean over the steps
        "mode_share_max": {m: float(trace[f"w_{m}"][after].max(initial=0.0)) for m in MODES},
        "mode_share_mean": {m: float(trace[f"w_{m}"][after].mean()) if len(trace[f"w_{m}"][after]) else 0.0
                            for m in MODES},
        "modes_active_steps": int(trace["modes_active"].sum()), "guard_steps": int(trace["guard"].sum()),
        # MMPPI: steps whose extra modes were scored by their cost variants (an obstacle on the path)
        "mode_relief_steps": int(trace["mode_relief"].sum()),
        "fallback_steps": fallback_steps,
        # NLP MPC: steps whose solve stopped at its iteration or time limit and applied its last iterate
        "unconverged_steps": int(trace["unconverged"].sum()),
        # --latency: plans whose solve took a whole period or more (never applied)
        "dropped_plans": int(outcome["dropped"]),
        "ess_after_reveal": {"median": float(np.median(ess)), "min": float(ess.min())} if len(ess) else None,
        "plant": plant, "latency_mode": latency, "wall_time_s": wall_s, "events": events,
        "version": _version(),
    }


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("mmppi")
    except Exception:  # noqa: BLE001 - running from a source tree without metadata
        return "unknown"
