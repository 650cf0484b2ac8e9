"""run_closed_loop with the user's own controller and plant instances (the Controller and Plant protocols),
as the README's example does."""

from dataclasses import replace

import numpy as np

from mmppi.plan import Plan
from mmppi.settings import ControllerSettings
from scenarios import catalog
from scenarios.closed_loop import run_closed_loop
from scenarios.plant import DoubleTrackPlant


class BrakeWhenSeen:
    """Full braking from the first perceived obstacle on, steering held: the README's controller of one's
    own. `always`: brake from the start, seen or not."""

    name, settings = "brake-when-seen", ControllerSettings()

    def __init__(self, always=False):
        self.braking = always

    def step(self, x, obstacles=()):
        T = self.settings.horizon
        self.braking = self.braking or len(obstacles) > 0
        u = np.tile([0.0, -25.0 if self.braking else 0.0], (T, 1))  # [steer rate rad/s, jerk m/s^3]
        x_plan = np.repeat(np.asarray(x)[None], T + 1, axis=0)  # no prediction of its own
        return Plan(u_applied=u[0], u_plan=u, x_plan=x_plan, cost=0.0, modes=(), selected="brake",
                    rollouts=np.zeros((0, T + 1, len(x))), rollout_modes=np.zeros(0, int))


class CountingPlant(DoubleTrackPlant):
    steps = 0

    def step(self, steer_cmd_rad, accel_cmd_mps2):
        CountingPlant.steps += 1
        super().step(steer_cmd_rad, accel_cmd_mps2)


def test_own_controller_and_plant():
    plant = CountingPlant(mu=0.3)
    res = run_closed_loop(catalog.load("dlc-low-mu"), BrakeWhenSeen(), plant=plant)
    s = res.summary
    assert s["controller"] == "brake-when-seen" and s["plant"] == "CountingPlant"
    assert plant.mu == 0.7  # the scenario's road friction, not the instance's
    assert CountingPlant.steps == round(1000 * s["sim_time_s"])
    assert s["end"] == "stopped" and s["stopped_before_first_obstacle"] and s["success"]
    assert s["modes_selected"] == {"brake": len(res.selected)}
    assert s["stopped_clear_s"] is None and s["events"]["reveal_s"] > 1.0


def test_a_stop_before_anything_was_seen_is_no_success():
    # braking from the start stops 100 m before obstacle A, which it never perceives: standing still there
    # avoids nothing, so the run goes on to the time-out (until 2026-12-18 this counted as a safe stop)
    s = run_closed_loop(catalog.load("dlc-low-mu"), BrakeWhenSeen(always=True)).summary
    assert s["end"] == "timeout" and not s["success"] and not s["stopped_before_first_obstacle"], s
    assert s["stopped_clear_s"] is not None and "reveal_s" not in s["events"]


def test_a_stop_with_the_way_clear_is_no_success():
    # the same brake-only car, but the only obstacle stands in the other lane: its stop blocks nothing,
    # so the run goes on, the car stands still, and it ends at the scenario's duration, not as a success
    low_mu = catalog.load("dlc-low-mu")
    other_lane = tuple(replace(ob, y_m=3.5) for ob in low_mu.obstacles[:1])
    scenario = replace(low_mu, obstacles=other_lane)
    s = run_closed_loop(scenario, BrakeWhenSeen(always=True)).summary
    assert s["end"] == "timeout" and not s["success"] and not s["collision"], s
    assert s["stopped_clear_s"] is not None and s["stopped_clear_s"] < s["sim_time_s"] - 1.0


def _docs_block(title_line: str) -> str:
    """The first ```python block after `title_line` in docs/extending.md, as printed there."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "extending.md").read_text()
    after = text[text.index(title_line):]
    start = after.index("```python\n") + len("```python\n")
    return after[start:after.index("```", start)]


def test_the_extending_guides_mode_mean_override_runs_as_printed():
    from mmppi.settings import MPPISettings
    from scenarios.closed_loop import task_kwargs

    namespace: dict = {}
    exec(_docs_block("## 3. Modes: changing a mean, adding a mode"), namespace)  # noqa: S102 - our own docs
    scenario = catalog.load("dlc-ttc2.0").with_overrides(speed_mps=20.0)
    ctl = namespace["SwerveAtSpeed"](MPPISettings(samples=256), **task_kwargs(scenario))
    ctl.raise_errors = True  # a broken override raises here instead of braking every step
    s = run_closed_loop(scenario, ctl).summary
    assert s["fallback_steps"] == 0 and s["modes_active_steps"] > 0, s
