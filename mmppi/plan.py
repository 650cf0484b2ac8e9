"""What travels through and out of a control step: per-mode sample statistics, per-mode diagnostics and the
`Plan` (applied input, plan, timings)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ModeStats:
    """One mode's block of samples after weighting (`mmppi.weights.block_stats`).

    `columns` are its samples in the batch; `rho` its best sample cost under its own cost variant; `log_eta`
    the log of its normaliser sum_k exp(-(S_k - rho) / lambda); `ess` the effective sample size inside the
    block; `mean` (T, nu) its weighted mean (on the evaluator's device: numpy or CuPy).
    """

    name: str
    columns: slice
    rho: float
    log_eta: float
    ess: float
    mean: Any


@dataclass(frozen=True)
class StepEval:
    """Everything one sampling step computes before the host decides (`RolloutWorkspace.evaluate`), on
    the host.

    `stats`: per active block its `ModeStats` (mean on the host), None when no cost of the block is finite;
    `ok`: the indices of the blocks with stats; `lam`: the temperature; `shares` (n_ok,): each such block's
    share a_m of the total weight (one softmax over all samples). `seqs` (1 + n_ok, T, nu): the combination
    sum_m a_m ubar_m first, then the blocks' means; `nominal`, `safety` (1 + n_ok,): their noise-free costs
    under the nominal and under the safety weights; `traj` (1 + n_ok, T+1, nx): their trajectories;
    `plot` (n_plot, T+1, nx): trajectories of the plot samples, `plot_blocks` their block indices.
    """

    stats: list[ModeStats | None]
    ok: list[int]
    lam: float
    shares: np.ndarray
    seqs: np.ndarray
    nominal: np.ndarray
    safety: np.ndarray
    traj: np.ndarray
    plot: np.ndarray
    plot_blocks: np.ndarray


@dataclass(frozen=True)
class ModeResult:
    """One mode of one control step, for logs and figures (host arrays).

    `weight` is the mode's share of the combined control (the sum of its samples' weights);
    `best_sample_cost` its rho (lowest sample cost under its own cost variant); `ess` the effective sample
    size of its block; `safety_cost` its weighted mean re-rolled, safety terms only (the guard's measure);
    `nominal_cost` that mean re-rolled under the nominal weights (the "nominal-reroll" combination only).
    """

    name: str
    active: bool
    samples: int
    mean_u: np.ndarray | None = None  # (T, nu)
    mean_x: np.ndarray | None = None  # (T+1, nx) re-rolled mean
    best_sample_cost: float = float("nan")
    weight: float = 0.0
    ess: float = float("nan")
    safety_cost: float = float("nan")
    nominal_cost: float = float("nan")


@dataclass(frozen=True)
class Plan:
    """Result of one control step (numpy arrays on the host, whatever the backend).

    Attributes:
        u_applied: (nu,) input to apply now [steer rate rad/s, jerk m/s^3].
        u_plan: (T, nu) planned input sequence (the combined solution).
        x_plan: (T+1, nx) its predicted trajectory.
        cost: its cost under the nominal weights.
        modes: one `ModeResult` per mode (MPPI: just the prior).
        selected: name of the mode with the largest share of the weight.
        rollouts: (n, T+1, nx) a few sampled rollouts for figures; rollout_modes (n,) their mode index.
        fallback: True when the step could not plan (non-finite state or costs, an error): maximum braking,
            steering held. `status` says why.
        converged: False when an NLP solve stopped at its iteration or time limit and its last iterate was
            applied (`mmppi.nlp`); True otherwise (the sampling controllers always).
        timings_ms: wall time of the parts of the step.
        critical_obstacle, tcpa_s: the most critical perceived obstacle's row (its index in the obstacles
            passed to `step`) and TCPA.
        modes_active_reason: why the extra modes were active ("tcpa", "latched") or "" when they were not.
        temperature: lambda of this step's weights; ess: effective sample size over all samples.
        guard: "" when the combined plan was applied, else the mode whose mean replaced it (the guard).
        mode_relief: the extra modes were scored by their cost variants (an obstacle on the path).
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
    converged: bool = True
    timings_ms: dict[str, float] = field(default_factory=dict)
    critical_obstacle: int | None = None
    tcpa_s: float = float("inf")
    modes_active_reason: str = ""
    temperature: float = float("nan")
    ess: float = float("nan")
    guard: str = ""
    mode_relief: bool = False

    def share(self, mode: str) -> float:
        """The named mode's share of the weight (0 when inactive or absent)."""
        return next((m.weight for m in self.modes if m.name == mode), 0.0)
