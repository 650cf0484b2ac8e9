"""The flat parameter vector `p` of `step(x, u, k, p)`: its documented layout, packing and checking.

Plain Python and NumPy (no CasADi), so a controller on a machine without CasADi can pack `p` for the
pre-generated kernels. Blocks, in order (sizes for `n_obstacles` = N_o, `n_path_segments` = N_s):

| block       | size        | contents                                                             |
|-------------|-------------|----------------------------------------------------------------------|
| `vehicle`   | 15          | `VehicleParams` fields, declaration order                            |
| `limits`    | 11          | `Limits` fields, declaration order                                   |
| `weights`   | 14          | `CostWeights` fields, declaration order (one vector per mode)        |
| `reference` | 2           | `v_ref_mps` (target speed), `dt_s` (prediction step)                 |
| `road`      | 2           | `left_edge_m`, `right_edge_m` (signed offsets from the path)         |
| `path`      | 5 N_s       | rows `[s_start_m, x_m, y_m, psi_rad, curvature_1pm]`, row-major      |
| `obstacles` | 6 N_o       | rows `[x_m, y_m, vx_mps, vy_mps, radius_m, active]`, row-major       |

Obstacles are predicted at constant velocity: at step k (cost on the state after the step) an obstacle is
at (x + vx (k+1) dt, y + vy (k+1) dt). `active` is 1 for a perceived obstacle, 0 for an empty slot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath

REFERENCE_FIELDS = ("v_ref_mps", "dt_s")
ROAD_FIELDS = ("left_edge_m", "right_edge_m")
OBSTACLE_COLUMNS = ("x_m", "y_m", "vx_mps", "vy_mps", "radius_m", "active")
PATH_COLUMNS = ("s_start_m", "x_m", "y_m", "psi_rad", "curvature_1pm")
DEFAULT_DT_S = 0.05


@dataclass(frozen=True)
class ParamLayout:
    """Offsets of each block in `p` for a model built with the given slot counts."""

    n_obstacles: int = 2
    n_path_segments: int = 4

    def __post_init__(self) -> None:
        if self.n_obstacles < 0:
            raise ValueError(f"ParamLayout.n_obstacles = {self.n_obstacles}: must be >= 0")
        if self.n_path_segments < 1:
            raise ValueError(f"ParamLayout.n_path_segments = {self.n_path_segments}: must be >= 1")

    @property
    def blocks(self) -> tuple[tuple[str, int], ...]:
        return (
            ("vehicle", len(VehicleParams.field_names())),
            ("limits", len(Limits.field_names())),
            ("weights", len(CostWeights.field_names())),
            ("reference", len(REFERENCE_FIELDS)),
            ("road", len(ROAD_FIELDS)),
            ("path", len(PATH_COLUMNS) * self.n_path_segments),
            ("obstacles", len(OBSTACLE_COLUMNS) * self.n_obstacles),
        )

    @property
    def size(self) -> int:
        return sum(n for _, n in self.blocks)

    def slice(self, block: str) -> slice:
        start = 0
        for name, n in self.blocks:
            if name == block:
                return slice(start, start + n)
            start += n
        raise KeyError(f"no block {block!r}; blocks: {[b for b, _ in self.blocks]}")

    def describe(self) -> str:
        parts = [f"{name}[{self.slice(name).start}:{self.slice(name).stop}]" for name, _ in self.blocks]
        return (f"p has {self.size} entries (n_obstacles={self.n_obstacles}, "
                f"n_path_segments={self.n_path_segments}): " + ", ".join(parts))

    def check(self, p: np.ndarray) -> np.ndarray:
        """`p` as a float64 vector (or rows of them, shape (M, size)); wrong length is a ValueError."""
        arr = np.asarray(p, dtype=float)
        if arr.shape[-1:] != (self.size,) or arr.ndim > 2:
            raise ValueError(f"parameter vector has shape {arr.shape}, expected ({self.size},) or "
                             f"(M, {self.size}). {self.describe()}")
        return arr

    def pack(self, vehicle: VehicleParams | None = None, limits: Limits | None = None,
             weights: CostWeights | None = None, path: ReferencePath | None = None,
             obstacles: Sequence[Sequence[float]] | np.ndarray = (), v_ref_mps: float = 20.0,
             dt_s: float = DEFAULT_DT_S) -> np.ndarray:
        """Build `p` (float64, shape (size,)). Obstacles: rows `(x, y, vx, vy, radius)`, all active."""
        vehicle, limits = vehicle or VehicleParams(), limits or Limits()
        weights, path = weights or CostWeights(), path or ReferencePath.straight()
        if not dt_s > 0:
            raise ValueError(f"dt_s = {dt_s}: must be > 0")
        if not np.isfinite(v_ref_mps):
            raise ValueError(f"v_ref_mps = {v_ref_mps}: must be finite")
        obs_rows = self._obstacle_rows(obstacles)
        p = np.concatenate([
            vehicle.values(), limits.values(), weights.values(), (v_ref_mps, dt_s),
            (path.left_edge_m, path.right_edge_m), path.padded(self.n_path_segments).ravel(),
            obs_rows.ravel(),
        ])
        assert p.shape == (self.size,)
        return p

    def with_weights(self, p: np.ndarray, weights: CostWeights) -> np.ndarray:
        """A copy of `p` with the weight block replaced (one mode's cost variant)."""
        out = self.check(p).copy()
        out[..., self.slice("weights")] = weights.values()
        return out

    def with_obstacles(self, p: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """A copy of `p` with the obstacle block replaced by rows `(x, y, vx, vy, radius)` (all active)."""
        out = self.check(p).copy()
        rows = self._obstacle_rows(obstacles)
        out[..., self.slice("obstacles")] = rows.ravel()
        return out

    def _obstacle_rows(self, obstacles: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """Slot rows (n_obstacles, 6): the given `(x, y, vx, vy, radius)` rows active, the rest empty."""
        obs = np.asarray(obstacles, dtype=float).reshape(-1, 5) if len(obstacles) else np.zeros((0, 5))
        if len(obs) > self.n_obstacles:
            raise ValueError(f"{len(obs)} obstacles given but the model has {self.n_obstacles} slots; "
                             "select the most critical ones first")
        if not np.all(np.isfinite(obs)) or np.any(obs[:, 4] < 0):
            raise ValueError(f"obstacle rows must be finite with radius >= 0, got {obs.tolist()}")
        rows = np.zeros((self.n_obstacles, len(OBSTACLE_COLUMNS)))
        rows[: len(obs), :5] = obs
        rows[: len(obs), 5] = 1.0
        return rows
