"""Built-in scenarios: TOML files in `scenarios/data/`, loaded into `Scenario` objects.

A scenario file holds: `name`, `description`, `mu`, `speed_mps` (initial and reference speed),
`duration_s`, `goal_s_m` (passing this path position counts as reaching the goal), a `[road]` table
(`pieces` as
`[length_m, curvature_1pm]` rows, `left_edge_m`, `right_edge_m`), a `[reveal]` table (`kind` = ttc,
distance, visible or always; `ttc_s`; `distance_m`), `[[obstacles]]` (fields of `scenarios.world.Obstacle`)
and `[[occluders]]` (`polygon` = list of [x, y]). Each file also states, in `facts`, what must hold for the
plant (e.g. "full braking at reveal stops before the first obstacle"); `tests/test_scenarios.py` checks
each with open-loop plant runs.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.path import ReferencePath
from scenarios.world import Obstacle, Perception

DATA_DIR = Path(__file__).with_name("data")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    mu: float
    speed_mps: float
    duration_s: float
    goal_s_m: float
    path: ReferencePath
    obstacles: tuple[Obstacle, ...]
    reveal: str = "ttc"
    reveal_ttc_s: float = 2.0
    reveal_distance_m: float = 60.0
    occluders: tuple[np.ndarray, ...] = ()
    facts: dict[str, str] = field(default_factory=dict)
    ego_y_m: float = 0.0
    reveal_together: bool = False

    def perception(self) -> Perception:
        return Perception(list(self.obstacles), self.reveal, self.reveal_ttc_s, self.reveal_distance_m,
                          [np.asarray(o, float) for o in self.occluders], self.reveal_together)

    def with_overrides(self, mu: float | None = None, ttc_s: float | None = None,
                       speed_mps: float | None = None) -> Scenario:
        """The scenario with `--mu`, `--ttc`, `--speed` applied (None keeps the file's value)."""
        changes: dict[str, float] = {}
        if mu is not None:
            if not 0 < mu <= 3:
                raise ValueError(f"--mu {mu}: must be in (0, 3]")
            changes["mu"] = float(mu)
        if ttc_s is not None:
            if not ttc_s > 0:
                raise ValueError(f"--ttc {ttc_s}: must be > 0")
            changes["reveal_ttc_s"] = float(ttc_s)
        if speed_mps is not None:
            if not speed_mps > 0:
                raise ValueError(f"--speed {speed_mps}: must be > 0")
            changes["speed_mps"] = float(speed_mps)
        return dataclasses.replace(self, **changes)


def available() -> list[str]:
    return sorted(p.stem for p in DATA_DIR.glob("*.toml"))


def load(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    path = DATA_DIR / f"{name_or_path}.toml" if name_or_path in available() else Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"unknown scenario {name_or_path!r}; built-in: {', '.join(available())}")
    try:
        with open(path, "rb") as fh:
            d = tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from err
    try:
        return _from_dict(d, path)
    except (TypeError, ValueError, KeyError) as err:
        raise ValueError(f"{path}: {err}") from err


def _number(d: dict, key: str, default: float | None = None, positive: bool = True) -> float:
    if key not in d and default is None:
        raise ValueError(f"missing field {key!r}")
    value = d.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"field {key!r} = {value!r} must be a finite number")
    if positive and value <= 0:
        raise ValueError(f"field {key!r} = {value!r} must be > 0")
    return float(value)


def _from_dict(d: dict, path: Path) -> Scenario:
    known = {"name", "description", "mu", "speed_mps", "duration_s", "goal_s_m", "road", "reveal",
             "obstacles", "occluders", "facts", "ego_y_m"}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown field(s) {sorted(unknown)}; known: {sorted(known)}")
    mu = _number(d, "mu")
    if mu > 3:
        raise ValueError(f"field 'mu' = {mu} must be <= 3")
    road = d.get("road", {})
    pieces = [tuple(p) for p in road.get("pieces", [[1000.0, 0.0]])]
    ref = ReferencePath.from_pieces(pieces, left_edge_m=road.get("left_edge_m", 5.25),
                                    right_edge_m=road.get("right_edge_m", -1.75))
    reveal = d.get("reveal", {})
    try:
        obstacles = tuple(Obstacle(**o) for o in d.get("obstacles", []))
    except TypeError as err:
        raise ValueError(f"bad [[obstacles]] entry: {err}") from err
    return Scenario(
        name=d.get("name", path.stem), description=d.get("description", ""), mu=mu,
        speed_mps=_number(d, "speed_mps"), duration_s=_number(d, "duration_s", 10.0),
        goal_s_m=_number(d, "goal_s_m", math.inf), path=ref, obstacles=obstacles,
        reveal=reveal.get("kind", "ttc"), reveal_ttc_s=float(reveal.get("ttc_s", 2.0)),
        reveal_distance_m=float(reveal.get("distance_m", 60.0)),
        occluders=tuple(np.asarray(o["polygon"], float) for o in d.get("occluders", [])),
        facts=dict(d.get("facts", {})), ego_y_m=float(d.get("ego_y_m", 0.0)),
        reveal_together=bool(reveal.get("together", False)),
    )
