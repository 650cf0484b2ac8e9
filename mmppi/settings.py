"""Controller settings: one frozen, validated dataclass, loadable from TOML (`[controller]` table)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from mmppi.modes import MODES

BACKENDS = ("c", "cuda", "casadi")
DTYPES = ("float32", "float64")
SAMPLERS = ("sobol", "gaussian")


@dataclass(frozen=True)
class ControllerSettings:
    """Settings of `MPPI` and `MultiModalMPPI` (units in the names)."""

    samples: int = 2600  # K, total over all modes (the paper's 2600)
    horizon: int = 50  # T steps
    dt_s: float = 0.05  # prediction step (the controller runs at 1 / dt = 20 Hz)
    temperature: float = 10.0  # lambda of the importance weights [cost units]
    sigma_steer_rate_radps: float = 0.1  # std of the steer-rate perturbation
    sigma_jerk_mps3: float = 4.0  # std of the jerk perturbation
    # share of the samples per mode (prior, brake, accel, evasive) while the modes are active
    mode_split: tuple[float, float, float, float] = (0.4, 0.2, 0.2, 0.2)
    tcpa_threshold_s: float = 2.0  # modes 2-4 active below this TCPA (the paper's 2 s)
    combine_temperature: float = 20.0  # temperature of the softmax over the re-rolled mode means
    evasive_lateral_share: float = 0.8  # share of the friction budget the swerve uses laterally
    backend: str = "c"
    dtype: str = "float32"
    sampler: str = "sobol"  # MultiModalMPPI; the MPPI baseline always samples pseudo-randomly
    seed: int = 0
    n_obstacles: int = 2  # obstacle slots of the model
    n_path_segments: int = 4  # path segment slots of the model
    plot_rollouts: int = 16  # sampled rollouts per mode kept in the Plan for figures
    threads: int = 0  # OpenMP threads of the c backend (0: all cores)
    cuda_fast_math: bool = False  # cuda backend: NVRTC fast math (3x faster rollouts, ~6e-5 cost error)

    def __post_init__(self) -> None:
        def bad(name: str, rule: str) -> ValueError:
            return ValueError(f"ControllerSettings.{name} = {getattr(self, name)!r}: must be {rule}")

        for name in ("samples", "horizon", "n_path_segments"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise bad(name, "an integer >= 1")
        for name in ("n_obstacles", "plot_rollouts", "threads", "seed"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise bad(name, "an integer >= 0")
        for name in ("dt_s", "temperature", "combine_temperature", "tcpa_threshold_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise bad(name, "a finite number > 0")
        for name in ("sigma_steer_rate_radps", "sigma_jerk_mps3"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise bad(name, "a finite number >= 0")
        if not 0 < self.evasive_lateral_share < 1:
            raise bad("evasive_lateral_share", "in (0, 1)")
        split = tuple(float(s) for s in self.mode_split)
        if len(split) != len(MODES) or any(not math.isfinite(s) or s < 0 for s in split) or split[0] <= 0:
            raise bad("mode_split", f"{len(MODES)} shares >= 0 for {MODES}, the prior's > 0")
        object.__setattr__(self, "mode_split", split)
        if self.backend not in BACKENDS:
            raise bad("backend", f"one of {BACKENDS}")
        if self.dtype not in DTYPES:
            raise bad("dtype", f"one of {DTYPES}")
        if self.sampler not in SAMPLERS:
            raise bad("sampler", f"one of {SAMPLERS}")
        if not isinstance(self.cuda_fast_math, bool):
            raise bad("cuda_fast_math", "true or false")
        if self.samples < 2 * len(MODES):
            raise bad("samples", f">= {2 * len(MODES)}")

    def replace(self, **changes: Any) -> ControllerSettings:
        return dataclasses.replace(self, **changes)

    def mode_counts(self, active: tuple[bool, ...]) -> list[int]:
        """Samples per mode: K split by `mode_split` over the active modes (all to the prior if alone)."""
        shares = [s if a else 0.0 for s, a in zip(self.mode_split, active, strict=True)]
        total = sum(shares)
        counts = [int(self.samples * s / total) for s in shares]
        counts[0] += self.samples - sum(counts)
        return counts

    @classmethod
    def from_toml(cls, path: str | Path) -> ControllerSettings:
        with open(path, "rb") as fh:
            data = tomllib.load(fh).get("controller", {})
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{path}: unknown controller setting(s) {sorted(unknown)}; "
                             f"known: {sorted(known)}")
        if "mode_split" in data:
            data["mode_split"] = tuple(data["mode_split"])
        return cls(**data)
