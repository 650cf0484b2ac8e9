"""Controller settings: frozen, validated dataclasses on a shared base, each loadable from one TOML table.

* `ControllerSettings` -- what every controller shares: horizon, prediction step, obstacle and path slots,
  mode activation (TCPA threshold, optional DCPA gate). TOML table `[controller]`.
* `MPPISettings(ControllerSettings)` -- sampling, temperature, modes and their combination, backend.
  TOML table `[mppi]`.
* `mmppi.nlp.NLPSettings(ControllerSettings)` -- the NLP MPC's solver. TOML table `[nlp]`.

A value that breaks a rule is a `ValueError` naming the class, the field and the value; a TOML file with an
unknown table, an unknown key or without the class's table is an error naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from mmppi.modes import MODES

BACKENDS = ("c", "cuda", "casadi")
DTYPES = ("float32", "float64")
SAMPLERS = ("sobol", "gaussian")
COMBINATIONS = ("paper", "nominal-reroll")
MODE_RELIEFS = ("blocking", "always")
TEMPERATURE_RULES = ("fixed", "spread")
CUDA_ROLLOUTS = ("fused", "split")
#: Largest K and T a run may ask for: beyond this a typo would allocate gigabytes (see `check_work`).
MAX_SAMPLES, MAX_HORIZON = 1 << 20, 1000

S = TypeVar("S", bound="ControllerSettings")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclass(frozen=True)
class ControllerSettings:
    """Settings every controller shares (units in the names)."""

    TOML_TABLE: ClassVar[str] = "controller"

    horizon: int = 50  # T steps
    dt_s: float = 0.05  # prediction step; the controller also runs at 1 / dt = 20 Hz
    n_obstacles: int = 2  # obstacle slots of the model
    n_path_segments: int = 4  # path segment slots of the model
    tcpa_threshold_s: float = 2.0  # the extra modes activate below this TCPA (the paper's 2 s)
    # also require a DCPA small enough for a collision before activating (off: TCPA alone, as the paper)
    dcpa_gate: bool = False

    def __post_init__(self) -> None:
        self._check_int("horizon", 1)
        self._check_int("n_path_segments", 1)
        self._check_int("n_obstacles", 0)
        self._check_number("dt_s", positive=True)
        self._check_number("tcpa_threshold_s", positive=True)
        self._check_bool("dcpa_gate")
        if self.horizon > MAX_HORIZON:
            raise self._bad("horizon", f"<= {MAX_HORIZON}")

    # --- validation helpers -------------------------------------------------------------------------
    def _bad(self, name: str, rule: str) -> ValueError:
        return ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r}: must be {rule}")

    def _check_int(self, name: str, minimum: int) -> None:
        value = getattr(self, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
            raise self._bad(name, f"an integer >= {minimum}")

    def _check_number(self, name: str, positive: bool = False, finite: bool = True) -> None:
        value = getattr(self, name)
        ok = _is_number(value) and not math.isnan(value) and (math.isfinite(value) or not finite)
        if not ok or (value <= 0 if positive else value < 0):
            rule = "a finite number" if finite else "a number"
            raise self._bad(name, f"{rule} {'> 0' if positive else '>= 0'}")

    def _check_bool(self, name: str) -> None:
        if not isinstance(getattr(self, name), bool):
            raise self._bad(name, "true or false")

    def _check_choice(self, name: str, choices: tuple[str, ...]) -> None:
        if getattr(self, name) not in choices:
            raise self._bad(name, f"one of {choices}")

    # --- construction -------------------------------------------------------------------------------
    def replace(self: S, **changes: Any) -> S:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"{type(self).__name__} has no setting(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def changed(self) -> dict[str, Any]:
        """The fields whose values differ from the class's defaults, JSON-ready (tuples as lists): what a
        run's summary records of the settings that ran."""
        default = type(self)()
        return {f.name: list(v) if isinstance(v, tuple) else v for f in fields(self)
                if (v := getattr(self, f.name)) != getattr(default, f.name)}

    @classmethod
    def from_dict(cls: type[S], data: dict[str, Any], where: str = "", exclude: tuple[str, ...] = ()) -> S:
        """An instance from a mapping of field values (TOML lists become tuples); unknown keys are errors.
        `exclude`: fields the caller sets itself (e.g. the seed of a run), unknown here."""
        where = where or cls.__name__
        known = {f.name: f for f in fields(cls) if f.name not in exclude}
        unknown = set(data) - set(known)
        if unknown:
            raise ValueError(f"{where}: unknown setting(s) {sorted(unknown)}; known: {sorted(known)}")
        hints = typing.get_type_hints(cls)
        values = {k: tuple(v) if isinstance(v, list) and "tuple" in str(hints[k]) else v
                  for k, v in data.items()}
        return cls(**values)

    @classmethod
    def from_toml(cls: type[S], path: str | Path) -> S:
        """Read the class's table (`TOML_TABLE`) of a TOML file; any other table is an error."""
        if not Path(path).is_file():
            raise ValueError(f"{path}: no such file")
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML: {err}") from err
        table = cls.TOML_TABLE
        others = set(data) - {table}
        if others or table not in data:
            raise ValueError(f"{path}: {cls.__name__} reads exactly one table [{table}]; found "
                             f"{sorted(data) or 'none'}")
        if not isinstance(data[table], dict):
            raise ValueError(f"{path}: [{table}] must be a table")
        return cls.from_dict(data[table], where=f"{path}: [{table}]")


@dataclass(frozen=True)
class MPPISettings(ControllerSettings):
    """Settings of `MPPI` and `MultiModalMPPI` (docs/controllers.md; units in the names).

    Sampling and temperature settings are shared by both controllers: nothing here is set per controller.
    """

    TOML_TABLE: ClassVar[str] = "mppi"

    samples: int = 2600  # K, total over all modes (the paper's 2600)
    # lambda of the importance weights [cost units] ("fixed"), or its lower bound ("spread")
    temperature: float = 10.0
    # "fixed": lambda = temperature; "spread": lambda = max(temperature, spread_scale (S_(n) - rho)), S_(n)
    # the n-th lowest cost, n = elite_fraction K: the cost spread of the best samples. "spread" keeps the
    # effective sample size after a reveal at ~15 for both controllers, where a fixed lambda = 10 leaves 1-4
    # (a best-of-K search); the measurement is in docs/controllers.md
    temperature_rule: str = "spread"
    elite_fraction: float = 0.01
    spread_scale: float = 0.3
    sigma_steer_rate_radps: float = 0.1  # std of the steer-rate perturbation
    sigma_jerk_mps3: float = 4.0  # std of the jerk perturbation
    # share of the samples per mode (prior, brake, accel, evasive) while the modes are active; a mode with
    # share 0 is never sampled
    mode_split: tuple[float, float, float, float] = (0.4, 0.2, 0.2, 0.2)
    # "paper": one softmax over all samples, each scored by its own mode's cost (Zhang et al. 2024);
    # "nominal-reroll": the mode means re-rolled under the nominal cost and blended (an ablation)
    combination: str = "paper"
    # the combined plan is kept while its safety cost (obstacle, edge, friction, stability terms) is at most
    # this much above the safest mode mean's [cost units]; else the best safe mode mean replaces it
    guard_tolerance: float = 50.0
    # when the extra modes are scored by their cost variants (the brake mode without the penalties of being
    # slow, the accel mode without that of being fast, the evasive mode without that of being slow):
    # "blocking", only while an obstacle lies on the reference path (`mmppi.modes.blocks_path`; else by the
    # nominal cost, the brake mode's without the jerk term), or "always" during an encounter (the earlier
    # rule, an ablation: after a first evasion the car stopped before an obstacle in the other lane;
    # docs/model.md)
    mode_relief: str = "blocking"
    combine_temperature: float = 20.0  # "nominal-reroll" only: softmax temperature over the re-rolled means
    evasive_lateral_share: float = 0.8  # share of the friction budget the swerve uses laterally
    backend: str = "c"
    dtype: str = "float32"
    sampler: str = "sobol"  # MultiModalMPPI; the MPPI baseline always samples pseudo-randomly
    seed: int = 0
    plot_rollouts: int = 16  # sampled rollouts per mode kept in the Plan for figures
    # OpenMP threads of the c rollout (0: all cores); sampling and weights: OpenMP's default (OMP_NUM_THREADS)
    threads: int = 0
    cuda_fast_math: bool = False  # cuda backend: NVRTC fast math (3x faster rollouts, ~6e-5 cost error)
    # cuda backend: each step is one upload, one replay of a captured CUDA graph of the whole step and one
    # download (mmppi.device_step); off: the eager launches with their host round trips. Ignored elsewhere
    cuda_graph: bool = False
    # cuda backend: "fused" (one thread per sample: dynamics and cost in one 50-step chain) or "split" (the
    # dynamics chain alone, then the stage costs over K x T threads; codegen.kernels.CUDA_SPLIT)
    cuda_rollout: str = "fused"

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_int("samples", 2 * len(MODES))
        for name in ("plot_rollouts", "threads", "seed"):
            self._check_int(name, 0)
        for name in ("temperature", "combine_temperature", "spread_scale"):
            self._check_number(name, positive=True)
        for name in ("sigma_steer_rate_radps", "sigma_jerk_mps3", "guard_tolerance"):
            self._check_number(name)
        if not (_is_number(self.elite_fraction) and 0 < self.elite_fraction <= 1):
            raise self._bad("elite_fraction", "in (0, 1]")
        if not (_is_number(self.evasive_lateral_share) and 0 < self.evasive_lateral_share < 1):
            raise self._bad("evasive_lateral_share", "in (0, 1)")
        split = self.mode_split
        if (not isinstance(split, tuple | list) or len(split) != len(MODES)
                or any(not _is_number(s) or not math.isfinite(s) or s < 0 for s in split) or split[0] <= 0):
            raise self._bad("mode_split", f"{len(MODES)} shares >= 0 for {MODES}, the prior's > 0")
        object.__setattr__(self, "mode_split", tuple(float(s) for s in split))
        self._check_choice("backend", BACKENDS)
        self._check_choice("dtype", DTYPES)
        self._check_choice("sampler", SAMPLERS)
        self._check_choice("combination", COMBINATIONS)
        self._check_choice("mode_relief", MODE_RELIEFS)
        self._check_choice("temperature_rule", TEMPERATURE_RULES)
        self._check_bool("cuda_fast_math")
        self._check_bool("cuda_graph")
        self._check_choice("cuda_rollout", CUDA_ROLLOUTS)
        check_work(self.samples, self.horizon)
        if self.samples > MAX_SAMPLES:
            raise self._bad("samples", f"<= {MAX_SAMPLES}")
        active = tuple(s > 0 for s in self.mode_split)
        if min(c for c, a in zip(self.mode_counts(active), active, strict=True) if a) < 2:
            raise self._bad("samples", f"large enough for >= 2 samples in every mode with split {split}")

    def mode_counts(self, active: tuple[bool, ...]) -> list[int]:
        """Samples per mode: K split by `mode_split` over the active modes (all to the prior if alone)."""
        shares = [s if a else 0.0 for s, a in zip(self.mode_split, active, strict=True)]
        total = sum(shares)
        counts = [int(self.samples * s / total) for s in shares]
        counts[0] += self.samples - sum(counts)
        return counts


def work_bytes(samples: int, horizon: int, nu: int = 2, itemsize: int = 4) -> int:
    """Memory [bytes] of one step's sample buffers: perturbations and applied inputs (T, nu, K) plus costs."""
    return samples * (2 * horizon * nu + 1) * itemsize


def check_work(samples: int, horizon: int, limit_bytes: int = 4 << 30) -> None:
    """Refuse a K x T that needs more than `limit_bytes` of sample buffers, stating what it would need."""
    need = work_bytes(samples, horizon)
    if need > limit_bytes:
        raise ValueError(f"samples = {samples} x horizon = {horizon} needs {need / 2**30:.1f} GiB of sample "
                         f"buffers (limit {limit_bytes / 2**30:.0f} GiB); use fewer samples")
