"""Built-in scenarios: TOML files in `scenarios/data/`, loaded into `Scenario` objects.

A scenario file holds: `name`, `description`, `mu`, `speed_mps` (initial and reference speed), `duration_s`,
`goal_s_m` (passing this path position counts as reaching the goal; omitted: no goal), `ego_y_m`, a `[road]`
table (`pieces` as `[length_m, curvature_1pm]` rows, `left_edge_m`, `right_edge_m`), a `[reveal]` table
(`kind` = ttc, distance, visible or always; `ttc_s`; `distance_m`; `together`), `[[obstacles]]` (fields of
`scenarios.world.Obstacle`) and `[[occluders]]` (`polygon` = list of [x, y]). Each file also states, in
`[facts]`, what must hold for the plant (e.g. "full braking at reveal stops before the first obstacle");
`tests/test_scenarios.py` checks each with open-loop plant runs.

`load` checks a file completely against the tables `SCENARIO`, `ROAD`, `REVEAL`, `OBSTACLE`, `OCCLUDER`
below (known keys, types, finiteness, ranges, cross-field rules; docs/closed_loop.md lists them) and raises
a one-line ValueError naming the file, the key path (e.g. `obstacles[1].x_m`) and the offending value.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from model.params import VehicleParams
from model.path import ReferencePath
from scenarios.faults import Faults
from scenarios.world import REVEAL_KINDS, Obstacle, Perception

DATA_DIR = Path(__file__).with_name("data")
MAX_DURATION_S = 600.0  # a typo should not ask for hours of simulation
MAX_SPEED_MPS = 70.0  # 252 km/h: beyond it the plant's tyres and aerodynamics are no longer a car's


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
    faults: Faults = field(default_factory=Faults)

    def perception(self, body: VehicleParams | None = None) -> Perception:
        """A fresh perception of the scenario's obstacles, sensing from the front bumper of `body`."""
        return Perception(list(self.obstacles), self.reveal, self.reveal_ttc_s, self.reveal_distance_m,
                          [np.asarray(o, float) for o in self.occluders], self.reveal_together,
                          body or VehicleParams())

    def with_overrides(self, mu: float | None = None, ttc_s: float | None = None,
                       speed_mps: float | None = None) -> Scenario:
        """The scenario with `--mu`, `--ttc`, `--speed` applied (None keeps the file's value).

        Each value must pass the same rule as the file's key (`mu`, `reveal.ttc_s`, `speed_mps`)."""
        changes: dict[str, float] = {}
        if mu is not None:
            changes["mu"] = SCENARIO["mu"].check(mu, "--mu")
            if self.faults.road_mu is not None:  # the fault sets the road's friction: --mu would be ignored
                raise ValueError(f"--mu {mu:g}: scenario {self.name!r} sets the road's friction in its "
                                 f"[faults] road_mu = {self.faults.road_mu:g}, which would replace it")
        if ttc_s is not None:
            if self.reveal != "ttc":
                raise ValueError(f"--ttc: scenario {self.name!r} reveals its obstacles by {self.reveal!r}, "
                                 "not by TTC")
            changes["reveal_ttc_s"] = REVEAL["ttc_s"].check(ttc_s, "--ttc")
        if speed_mps is not None:
            changes["speed_mps"] = SCENARIO["speed_mps"].check(speed_mps, "--speed")
            if changes["speed_mps"] < self.speed_mps:
                # a slower start needs proportionally longer to the goal: the file's duration is sized for
                # its own speed (docs/closed_loop.md: a slow but safe run must not time out)
                changes["duration_s"] = min(self.duration_s * self.speed_mps / changes["speed_mps"],
                                            MAX_DURATION_S)
        return dataclasses.replace(self, **changes)


def available() -> list[str]:
    return sorted(p.stem for p in DATA_DIR.glob("*.toml"))


def _file(name_or_path: str) -> Path:
    """The file of a built-in scenario's name, else the path as given."""
    return DATA_DIR / f"{name_or_path}.toml" if name_or_path in available() else Path(name_or_path)


def file_digest(name_or_path: str) -> str:
    """A short hash of the scenario file's bytes (a built-in's TOML or the file at the path; "" when there is
    no such file): a cached result is reused only for the same file contents."""
    try:
        return hashlib.sha256(_file(name_or_path).read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


def load(name_or_path: str) -> Scenario:
    """A built-in scenario by name, a scenario TOML file by path, checked completely (module docstring), or a
    CommonRoad XML file (`scenarios.commonroad_io`)."""
    path = _file(name_or_path)
    if not path.is_file():
        if path.suffix.lower() in (".toml", ".xml") or len(path.parts) > 1:
            raise ValueError(f"{name_or_path}: no such scenario file")
        raise ValueError(f"unknown scenario {name_or_path!r}; built-in: {', '.join(available())}")
    if path.suffix.lower() == ".xml":  # a CommonRoad scenario (optional extra `commonroad`)
        from scenarios.commonroad_io import load_commonroad

        try:
            return load_commonroad(path)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err
    try:
        with open(path, "rb") as fh:
            d = tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from err
    try:
        return _from_dict(d, path)
    except (TypeError, ValueError, KeyError) as err:
        raise ValueError(f"{path}: {err}") from err


# --- checks -----------------------------------------------------------------------------------------
# A check takes (value, key path) and returns the value to use (numbers as float), or raises ValueError
# "<key path> = <value>: must be <rule>".
Check = Callable[[Any, str], Any]
REQUIRED = object()  # default of a key that must be given
OPTIONAL = object()  # default of a key that may be left out: the constructor's default applies


@dataclass(frozen=True)
class Key:
    """One key of a table: its check and its default (REQUIRED, OPTIONAL, or a value, checked as well)."""

    check: Check
    default: Any = REQUIRED


def _bad(where: str, value: Any, rule: str) -> ValueError:
    return ValueError(f"{where} = {value!r}: must be {rule}")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def number(gt: float | None = None, ge: float | None = None, le: float | None = None,
           allow_inf: bool = False) -> Check:
    """A number (int or float, not bool) within the given bounds, finite (or +inf, with `allow_inf`)."""
    bounds = [f"{op} {b:g}" for op, b in ((">", gt), (">=", ge), ("<=", le)) if b is not None]
    rule = " ".join(filter(None, ["a finite number", " and ".join(bounds), "or inf" if allow_inf else ""]))

    def check(value: Any, where: str) -> float:
        # bool is an int subclass, but `x_m = true` is a mistake, not 1 m
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
            raise _bad(where, value, rule)
        if ((math.isinf(value) and not (allow_inf and value > 0)) or (gt is not None and not value > gt)
                or (ge is not None and not value >= ge) or (le is not None and not value <= le)):
            raise _bad(where, value, rule)
        return float(value)

    return check


def integer(ge: int) -> Check:
    """A whole number (a TOML integer, not bool or float) >= `ge`."""
    def check(value: Any, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < ge:
            raise _bad(where, value, f"an integer >= {ge}")
        return value
    return check


def text(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise _bad(where, value, "a string")
    return value


def boolean(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise _bad(where, value, "a TOML boolean (true or false)")
    return value


def one_of(*choices: str) -> Check:
    def check(value: Any, where: str) -> str:
        if not isinstance(value, str) or value not in choices:
            raise _bad(where, value, f"one of {', '.join(map(repr, choices))}")
        return value

    return check


def row(*checks: Check, rule: str) -> Check:
    """A fixed-length list, element i passing checks[i]; the error names the whole row."""
    def check(value: Any, where: str) -> list:
        if not isinstance(value, list) or len(value) != len(checks):
            raise _bad(where, value, rule)
        try:
            return [c(v, where) for c, v in zip(checks, value, strict=True)]
        except ValueError:
            raise _bad(where, value, rule) from None

    return check


def array_of(item: Check, min_len: int = 0, rule: str = "an array",
             cross: Callable[[list, str], None] | None = None) -> Check:
    """A list of at least `min_len` items, each passing `item` (key path `where[i]`), then `cross`."""
    def check(value: Any, where: str) -> list:
        if not isinstance(value, list) or len(value) < min_len:
            raise _bad(where, value, rule)
        out = [item(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if cross is not None:
            cross(out, where)
        return out

    return check


def table(schema: dict[str, Key], cross: Callable[[dict, str], None] | None = None) -> Check:
    """A table with only the keys of `schema`, each passing its check (defaults filled in), then `cross`."""
    def check(value: Any, where: str) -> dict:
        if not isinstance(value, dict):
            raise _bad(where, value, "a table")
        for key in value:
            if key not in schema:
                raise ValueError(f"{_join(where, key)} = {value[key]!r}: unknown key; known keys"
                                 f"{' of ' + where if where else ''}: {', '.join(schema)}")
        out = {}
        for key, spec in schema.items():
            path = _join(where, key)
            if key in value:
                out[key] = spec.check(value[key], path)
            elif spec.default is REQUIRED:
                raise ValueError(f"{path}: missing (required)")
            elif spec.default is not OPTIONAL:
                out[key] = spec.check(spec.default, path)
        if cross is not None:
            cross(out, where)
        return out

    return check


def map_of(item: Check) -> Check:
    """A free-form table: any keys, each value passing `item`."""
    def check(value: Any, where: str) -> dict:
        if not isinstance(value, dict):
            raise _bad(where, value, "a table")
        return {k: item(v, _join(where, k)) for k, v in value.items()}

    return check


def faults_table(value: Any, where: str) -> Faults:
    """The `[faults]` table as `scenarios.faults.Faults` (its own rules, errors under this key path)."""
    if not isinstance(value, dict):
        raise _bad(where, value, "a table")
    return Faults.from_dict(value, where=where)


# --- cross-field rules ------------------------------------------------------------------------------
def _road_rules(road: dict, where: str) -> None:
    left, right = road["left_edge_m"], road["right_edge_m"]
    if not left > right:
        raise ValueError(f"{where}.left_edge_m = {left!r}: must be > {where}.right_edge_m = {right!r}")
    for i, (_, kappa) in enumerate(road["pieces"]):
        edge = left if kappa > 0 else right  # the inner edge of the turn
        if kappa * edge >= 1.0:  # that edge at or beyond the arc's centre: offsets are meaningless there
            raise ValueError(f"{where}.pieces[{i}] curvature {kappa!r} 1/m: a radius of "
                             f"{1 / abs(kappa):.2f} m is inside the road (edge at {edge!r} m on that side)")
    # one path segment per piece; the controller checks them against its own n_path_segments slots (a
    # setting: the file cannot know it)


def _unique_names(items: list[dict], where: str) -> None:
    first: dict[str, int] = {}
    for i, item in enumerate(items):
        name = item["name"]
        if name in first:
            raise ValueError(f"{where}[{i}].name = {name!r}: duplicate of {where}[{first[name]}].name "
                             "(perception is keyed by name)")
        first[name] = i


def _scenario_rules(d: dict, where: str) -> None:
    left, right = d["road"]["left_edge_m"], d["road"]["right_edge_m"]
    half = 0.5 * VehicleParams().body_width_m  # the car starts on the road, not across its edge
    if not right + half <= d["ego_y_m"] <= left - half:
        raise ValueError(f"ego_y_m = {d['ego_y_m']!r}: the car ({2 * half:.2f} m wide) must start between "
                         f"road.right_edge_m = {right!r} and road.left_edge_m = {left!r}")


# --- the file format: one line per key --------------------------------------------------------------
ROAD = {
    "pieces": Key(array_of(row(number(gt=0), number(), rule="[length_m > 0, curvature_1pm], finite numbers"),
                           min_len=1, rule="a non-empty array of [length_m, curvature_1pm] rows"),
                  [[1000.0, 0.0]]),
    "left_edge_m": Key(number(), 5.25),
    "right_edge_m": Key(number(), -1.75),
}
REVEAL = {
    "kind": Key(one_of(*REVEAL_KINDS), "ttc"),
    "ttc_s": Key(number(gt=0), OPTIONAL),  # default REVEAL_DEFAULTS; read only by kind = "ttc"
    "distance_m": Key(number(gt=0), OPTIONAL),  # read only by kind = "distance"
    "together": Key(boolean, False),
}
REVEAL_DEFAULTS = {"ttc_s": 2.0, "distance_m": 60.0}


def _reveal_rules(reveal: dict, where: str) -> None:
    """A threshold of another reveal kind would be ignored: refuse it rather than run without it."""
    for key, kind in (("ttc_s", "ttc"), ("distance_m", "distance")):
        if key in reveal and reveal["kind"] != kind:
            raise ValueError(f"{_join(where, key)} = {reveal[key]!r}: only read with kind = {kind!r}, but "
                             f"{_join(where, 'kind')} = {reveal['kind']!r}")
def _obstacle_rules(ob: dict, where: str) -> None:
    """With a `track` the obstacle follows it: a velocity, heading or start time would be ignored, and its
    position must be the track's first."""
    if "track" not in ob:
        if ob.get("track_lifetime"):
            raise ValueError(f"{_join(where, 'track_lifetime')}: needs a track")
        return
    ignored = [k for k in ("vx_mps", "vy_mps", "heading_rad", "start_s") if k in ob]
    if ignored:
        raise ValueError(f"{_join(where, ignored[0])}: ignored with a track (the obstacle follows the "
                         "track's positions and headings); leave it out")
    t0, x0, y0, _ = ob["track"][0]
    if abs(ob["x_m"] - x0) > 1e-6 or abs(ob["y_m"] - y0) > 1e-6:
        raise ValueError(f"{_join(where, 'x_m')}, y_m = ({ob['x_m']!r}, {ob['y_m']!r}): with a track they "
                         f"must be its first position ({x0!r}, {y0!r})")


OBSTACLE = {  # the fields of scenarios.world.Obstacle; OPTIONAL ones take its defaults
    "name": Key(text),
    "x_m": Key(number()),
    "y_m": Key(number()),
    "length_m": Key(number(gt=0), OPTIONAL),
    "width_m": Key(number(gt=0), OPTIONAL),
    "heading_rad": Key(number(), OPTIONAL),
    "vx_mps": Key(number(), OPTIONAL),
    "vy_mps": Key(number(), OPTIONAL),
    "start_s": Key(number(ge=0), OPTIONAL),
    "radius_m": Key(number(ge=0), OPTIONAL),  # 0: circumscribed circle of the box (of each slice)
    "circles": Key(integer(ge=1), OPTIONAL),  # controller circles along the box's length
    "track": Key(array_of(row(number(), number(), number(), number(),
                              rule="[t_s, x_m, y_m, heading_rad], finite numbers"), min_len=2,
                          rule="an array of >= 2 [t_s, x_m, y_m, heading_rad] rows, t rising"), OPTIONAL),
    "track_lifetime": Key(boolean, OPTIONAL),  # present only while the track runs
}
OCCLUDER = {
    "polygon": Key(array_of(row(number(), number(), rule="[x_m, y_m], finite numbers"), min_len=3,
                            rule="an array of >= 3 [x_m, y_m] points")),
}
#: the `[facts]` keys that tests/test_scenarios.py checks with open-loop plant probes (docs/extending.md)
KNOWN_FACTS = ("stop_before_first", "safe_stop_before_first", "no_stop_before_first", "brake_collides",
               "hold_collides", "accel_passes", "swerve_passes", "escapes_collide")

SCENARIO = {
    "name": Key(text, ""),  # empty: the file's stem
    "description": Key(text, ""),
    "mu": Key(number(ge=0.05, le=2)),  # the plant's range (DoubleTrackPlant.mu)
    "speed_mps": Key(number(gt=0, le=MAX_SPEED_MPS)),
    "duration_s": Key(number(gt=0, le=MAX_DURATION_S), 10.0),
    "goal_s_m": Key(number(gt=0, allow_inf=True), math.inf),  # inf: no goal
    "ego_y_m": Key(number(), 0.0),
    "road": Key(table(ROAD, _road_rules), {}),
    "reveal": Key(table(REVEAL, _reveal_rules), {}),
    "obstacles": Key(array_of(table(OBSTACLE, _obstacle_rules), rule="an array of tables ([[obstacles]])",
                              cross=_unique_names), []),
    "occluders": Key(array_of(table(OCCLUDER), rule="an array of tables ([[occluders]])"), []),
    "facts": Key(map_of(text), {}),
    "faults": Key(faults_table, {}),
}


def _occluders_on_road(ref: ReferencePath, occluders: tuple[np.ndarray, ...], length_m: float) -> list[int]:
    """Indices of the occluder polygons with a point of their outline between the road edges, along the
    first `length_m` of the path (the outline sampled every ~0.25 m)."""
    def on_road(px: float, py: float) -> bool:
        s_m = ref.nearest_s(px, py, 0.0, length_m)
        return 0.0 < s_m < length_m and ref.right_edge_m < ref.lateral_offset(px, py, s_m) < ref.left_edge_m

    def outline(poly: np.ndarray):
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            yield from np.linspace(a, b, max(2, int(np.ceil(np.linalg.norm(b - a) / 0.25)) + 1))

    return [i for i, poly in enumerate(occluders)
            if any(on_road(float(x), float(y)) for x, y in outline(poly))]


def _from_dict(d: dict, path: Path) -> Scenario:
    t = table(SCENARIO, _scenario_rules)(d, "")
    road, reveal = t["road"], t["reveal"]
    obstacles = []
    for i, o in enumerate(t["obstacles"]):
        try:
            obstacles.append(Obstacle(**o))
        except ValueError as err:
            raise ValueError(f"obstacles[{i}]: {err}") from err
    ref = ReferencePath.from_pieces([tuple(p) for p in road["pieces"]], left_edge_m=road["left_edge_m"],
                                    right_edge_m=road["right_edge_m"])
    occluders = tuple(np.asarray(o["polygon"], float) for o in t["occluders"])
    length_m = min(t["goal_s_m"], sum(p[0] for p in road["pieces"]))
    for i, ob in enumerate(obstacles):
        cover = ob.slice_radius_m
        if ob.circles > 1 and ob.radius_m and ob.radius_m < cover - 1e-9:  # one circle: as given
            warnings.warn(f"{path}: obstacles[{i}] radius_m = {ob.radius_m:g} with circles = {ob.circles}: "
                          f"the circles do not cover the box (each slice needs {cover:.2f} m; leave radius_m "
                          "out for that)", stacklevel=3)
    for key in t["facts"]:
        if key not in KNOWN_FACTS:  # a misspelled premise would otherwise go unchecked without a word
            warnings.warn(f"{path}: facts.{key}: no check knows this fact (known: {', '.join(KNOWN_FACTS)}); "
                          "it is kept as text only", stacklevel=3)
    for i in _occluders_on_road(ref, occluders, length_m):
        warnings.warn(f"{path}: occluders[{i}] lies on the road. An occluder only blocks sight: the car "
                      "can drive through it. Give a solid object (a parked truck, say) an [[obstacles]] "
                      "entry of the same shape as well.", stacklevel=3)
    return Scenario(
        name=t["name"] or path.stem, description=t["description"], mu=t["mu"], speed_mps=t["speed_mps"],
        duration_s=t["duration_s"], goal_s_m=t["goal_s_m"], path=ref, obstacles=tuple(obstacles),
        reveal=reveal["kind"], reveal_ttc_s=reveal.get("ttc_s", REVEAL_DEFAULTS["ttc_s"]),
        reveal_distance_m=reveal.get("distance_m", REVEAL_DEFAULTS["distance_m"]),
        reveal_together=reveal["together"],
        occluders=occluders, facts=t["facts"], ego_y_m=t["ego_y_m"],
        faults=t["faults"] if isinstance(t["faults"], Faults) else Faults(),
    )
