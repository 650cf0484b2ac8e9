"""What a controller step returns: the applied input, the plan, per-mode diagnostics and timings."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ModeResult:
    """One mode of one control step.

    `cost` is the re-rolled cost of the mode's weighted mean under the *nominal* (prior) weights — the
    "true" cost used to combine modes; `best_sample_cost` is rho, the lowest sample cost under the mode's
    own cost variant. `weight` is the mode's share in the combination, `ess` its samples' effective size.
    """

    name: str
    active: bool
    samples: int
    mean_u: np.ndarray | None = None  # (T, nu)
    mean_x: np.ndarray | None = None  # (T+1, nx) re-rolled mean
    cost: float = float("nan")
    best_sample_cost: float = float("nan")
    weight: float = 0.0
    ess: float = float("nan")


@dataclass(frozen=True)
class Plan:
    """Result of one control step (numpy arrays on the host, whatever the backend).

    Attributes:
        u_applied: (nu,) input to apply now [steer rate rad/s, jerk m/s^3].
        u_plan: (T, nu) planned input sequence (the combined solution).
        x_plan: (T+1, nx) its predicted trajectory.
        cost: its cost under the nominal weights.
        modes: one `ModeResult` per mode (MPPI: just the prior).
        selected: name of the mode with the largest combination weight.
        rollouts: (n, T+1, nx) a few sampled rollouts for figures; rollout_modes (n,) their mode index.
        fallback: True when the step could not plan (non-finite state or costs): maximum braking, steering
            held. `status` says why.
        timings_ms: wall time of the parts of the step.
    """

    u_applied: np.ndarray
    u_plan: np.ndarray
    x_plan: np.ndarray
    cost: float
    modes: tuple[ModeResult, ...]
    selected: str
    rollouts: np.ndarray
    rollout_modes: np.ndarray
    fallback: bool = False
    status: str = "ok"
    timings_ms: dict[str, float] = field(default_factory=dict)
    critical_obstacle: int | None = None
    tcpa_s: float = float("inf")
