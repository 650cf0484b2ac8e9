"""Scenario files are checked completely at load: every bad value is a one-line ValueError naming the file,
the key path and the value. Bad files are a built-in scenario with one change, written by a tiny TOML writer
(so these tests hold whatever values the built-in files have)."""

import copy
import dataclasses
import json
import math
import re
import tomllib
import warnings

import pytest

from mmppi.settings import ControllerSettings
from scenarios import catalog
from scenarios.world import Obstacle

BASE_NAME = "dlc-ttc1.7"
with open(catalog.DATA_DIR / f"{BASE_NAME}.toml", "rb") as _fh:
    BASE = tomllib.load(_fh)
SLOTS = ControllerSettings().n_path_segments
NAN, INF = math.nan, math.inf


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)  # repr of nan / inf / -inf is TOML too
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {v!r}")


def to_toml(d: dict) -> str:
    """TOML for what scenario files use: scalars and arrays, flat tables, arrays of flat tables."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict))]
    def body(table: dict) -> list[str]:
        return [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items()]

    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]", *body(v)]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]", *body(item)]
    return "\n".join(lines) + "\n"


def set_key(d: dict, key_path: str, value) -> None:
    """Set `a.b[1].c` in nested dicts/lists, creating missing tables; `value` None deletes the key."""
    matches = re.finditer(r"(\w+)(?:\[(\d+)\])?", key_path)
    parts = [(m[1], None if m[2] is None else int(m[2])) for m in matches]
    node = d
    for i, (name, index) in enumerate(parts):
        last = i == len(parts) - 1
        if index is not None:
            node = node[name][index]
            assert not last, "set a whole list instead"
        elif last:
            if value is None:
                node.pop(name, None)
            else:
                node[name] = value
        else:
            node = node.setdefault(name, {})


def write(tmp_path, d: dict):
    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(d))
    return path


def with_change(key_path: str, value) -> dict:
    d = copy.deepcopy(BASE)
    set_key(d, key_path, value)
    return d


TRIANGLE = [[0.0, -10.0], [5.0, -10.0], [5.0, -15.0]]
FIRST_NAME = BASE["obstacles"][0]["name"]

# (key to set, value, substrings the message must contain; None: the key path and repr(value))
BAD = [
    ("reveal.ttc_s", NAN, None),
    ("reveal.ttc_s", -1.0, None),
    ("reveal.ttc_s", 0.0, None),
    ("reveal.ttc_s", INF, None),
    ("reveal.distance_m", NAN, None),
    ("reveal.distance_m", -5.0, None),
    ("reveal.together", "no", None),
    ("reveal.together", 0, None),
    ("reveal.kind", "sometimes", None),
    ("reveal.ttc", 2.0, ("reveal.ttc = 2.0", "unknown key", "ttc_s", "together")),
    ("road.lanes", 2, ("road.lanes = 2", "unknown key", "pieces", "left_edge_m")),
    ("obstacles[0].speed_mps", 3.0, ("obstacles[0].speed_mps = 3.0", "unknown key", "vx_mps", "radius_m")),
    ("occluders", [{"polygon": TRIANGLE, "height_m": 3.0}], ("occluders[0].height_m = 3.0", "unknown key",
                                                             "polygon")),
    ("colour", "red", ("colour = 'red'", "unknown key", "obstacles")),
    ("facts.bad", 3, ("facts.bad = 3", "a string")),
    ("obstacles[1].name", FIRST_NAME, ("obstacles[1].name", repr(FIRST_NAME), "duplicate", "obstacles[0]")),
    ("obstacles[0].name", 7, None),
    ("ego_y_m", NAN, None),
    ("ego_y_m", 100.0, ("ego_y_m = 100.0", "road.left_edge_m")),
    ("obstacles[1].x_m", "ten", None),
    ("obstacles[1].x_m", INF, None),
    ("obstacles[1].x_m", True, None),
    ("obstacles[0].heading_rad", NAN, None),
    ("obstacles[0].vy_mps", -INF, None),
    ("obstacles[0].radius_m", -0.5, None),
    ("obstacles[0].length_m", 0.0, None),
    ("obstacles[0].start_s", -1.0, None),
    ("obstacles[0].circles", 0, ("obstacles[0].circles = 0", "an integer >= 1")),
    ("obstacles[0].circles", 2.5, None),
    ("obstacles[0].circles", True, None),
    ("obstacles", {"name": "A", "x_m": 1.0, "y_m": 0.0}, ("obstacles = {", "an array of tables")),
    ("road.pieces", [[0.0, 0.0]], ("road.pieces[0] = [0.0, 0.0]", "length_m > 0")),
    ("road.pieces", [[400.0, 0.0], [100.0, NAN]], ("road.pieces[1] = [100.0, nan]",)),
    ("road.pieces", [[100.0]], ("road.pieces[0] = [100.0]",)),
    ("road.pieces", [[100.0, "left"]], ("road.pieces[0] = [100.0, 'left']",)),
    ("road.pieces", [], ("road.pieces = []", "non-empty")),
    ("road.left_edge_m", NAN, None),
    ("road.right_edge_m", INF, None),
    ("road.right_edge_m", 10.0, ("road.left_edge_m", "road.right_edge_m = 10.0")),
    ("occluders", [{"polygon": TRIANGLE[:2]}], ("occluders[0].polygon = [[0.0, -10.0], [5.0, -10.0]]",
                                                ">= 3")),
    ("occluders", [{"polygon": [*TRIANGLE[:2], [5.0, NAN]]}], ("occluders[0].polygon[2] = [5.0, nan]",)),
    ("occluders", [{"polygon": [*TRIANGLE, [1, 2, 3]]}], ("occluders[0].polygon[3] = [1, 2, 3]",)),
    ("occluders", [{}], ("occluders[0].polygon", "missing")),
    ("duration_s", 0.0, None),
    ("duration_s", catalog.MAX_DURATION_S + 1, None),
    ("duration_s", NAN, None),
    ("goal_s_m", NAN, None),
    ("goal_s_m", -INF, None),
    ("mu", "1.0", None),
    ("mu", 3.5, None),
    ("mu", 2.5, None),  # in the file's old range, refused by the plant only after the output folder existed
    ("mu", 0.01, None),
    ("ego_y_m", 5.0, ("ego_y_m = 5.0", "must start between")),  # the body across the edge: off road at 0 s
    ("road.pieces", [[10.0, 0.0], [10.0, 0.25]], ("road.pieces[1] curvature 0.25", "inside the road")),
    ("obstacles[0].track_lifetime", True, ("obstacles[0].track_lifetime", "needs a track")),
    ("mu", None, ("mu: missing",)),
    ("speed_mps", INF, None),
    ("name", 3, None),
]


@pytest.mark.parametrize("key_path, value, expect", BAD, ids=[f"{k}={v!r}" for k, v, _ in BAD])
def test_bad_file_is_a_one_line_error_naming_key_and_value(tmp_path, key_path, value, expect):
    path = write(tmp_path, with_change(key_path, value))
    with pytest.raises(ValueError) as err:
        catalog.load(str(path))
    msg = str(err.value)
    assert msg.startswith(f"{path}: ")
    assert "\n" not in msg
    for part in expect or (f"{key_path} = {value!r}",):
        assert part in msg, f"{part!r} not in {msg!r}"


@pytest.mark.parametrize("name", catalog.available())
def test_every_builtin_scenario_loads(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. no occluder on the road
        s = catalog.load(name)
    assert s.name and s.path.segments.shape[0] >= 1 and s.duration_s > 0


def test_an_occluder_on_the_road_warns_that_it_is_not_solid(tmp_path):
    truck = [[50.0, -1.2], [60.0, -1.2], [60.0, 1.2], [50.0, 1.2]]  # a "parked truck" in the right lane
    beside = [[50.0, -9.0], [60.0, -9.0], [60.0, -6.0], [50.0, -6.0]]  # a building off the road
    with pytest.warns(UserWarning, match=r"occluders\[1\] lies on the road.*\[\[obstacles\]\]"):
        catalog.load(str(write(tmp_path, with_change("occluders", [{"polygon": beside},
                                                                    {"polygon": truck}]))))


def test_circles_too_small_to_cover_their_box_warn(tmp_path):
    d = copy.deepcopy(BASE)
    d["obstacles"][0].update(length_m=4.5, width_m=1.8, circles=3, radius_m=0.5)
    with pytest.warns(UserWarning, match=r"obstacles\[0\] radius_m = 0.5 with circles = 3.*needs 1.17 m"):
        catalog.load(str(write(tmp_path, d)))
    d["obstacles"][0].update(radius_m=1.2)  # covers: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        catalog.load(str(write(tmp_path, d)))


def test_the_cli_prints_a_file_warning_as_one_line(tmp_path, capsys):
    from scenarios.cli import main

    d = copy.deepcopy(BASE)
    d["obstacles"][0].update(length_m=4.5, width_m=1.8, circles=3, radius_m=0.5)
    assert main(["export", str(write(tmp_path, d)), str(tmp_path / "out.xml")]) == 0
    err = capsys.readouterr().err
    assert re.search(r"^warning: .*obstacles\[0\] radius_m = 0.5 with circles = 3", err, re.M)
    assert "UserWarning" not in err and "warnings.warn(" not in err
    from scenarios.cli import _WarningLines

    show = _WarningLines()  # one command's display: a file loaded twice (checked, then run) warns once
    for line in (1, 2):
        show(UserWarning("same text"), UserWarning, "catalog.py", line)
    assert capsys.readouterr().err.count("warning: same text") == 1


def test_an_unknown_fact_warns(tmp_path):
    d = copy.deepcopy(BASE)
    d["facts"] = {"hold_collide": "holding the course collides"}  # misspelled: hold_collides
    with pytest.warns(UserWarning, match=r"facts.hold_collide: no check knows this fact .*hold_collides"):
        catalog.load(str(write(tmp_path, d)))


def test_unchanged_copy_loads_like_the_file(tmp_path):
    """The test's TOML writer loses nothing the loader reads."""
    copied, original = catalog.load(str(write(tmp_path, copy.deepcopy(BASE)))), catalog.load(BASE_NAME)
    assert dataclasses.replace(copied, path=original.path, occluders=()) == dataclasses.replace(original,
                                                                                                 occluders=())
    assert (copied.path.segments == original.path.segments).all()


@pytest.mark.parametrize("change", [None, INF], ids=["omitted", "inf"])
def test_goal_is_optional_and_then_unreachable(tmp_path, change):
    s = catalog.load(str(write(tmp_path, with_change("goal_s_m", change))))
    assert s.goal_s_m == math.inf


def test_minimal_file_takes_the_documented_defaults(tmp_path):
    s = catalog.load(str(write(tmp_path, {"mu": 1, "speed_mps": 20})))
    assert (s.name, s.mu, s.duration_s, s.goal_s_m, s.reveal, s.reveal_together) == (
        "scenario", 1.0, 10.0, math.inf, "ttc", False)
    assert s.obstacles == () and s.occluders == () and s.facts == {}


def test_radius_zero_means_circumscribed_circle(tmp_path):
    d = copy.deepcopy(BASE)
    d["obstacles"][0].update(radius_m=0.0, length_m=3.0, width_m=4.0)
    assert catalog.load(str(write(tmp_path, d))).obstacles[0].circle_radius_m == pytest.approx(2.5)


def test_a_box_cut_into_circles_gets_the_slices_circumscribed_radius(tmp_path):
    d = copy.deepcopy(BASE)
    d["obstacles"][0].update(length_m=4.5, width_m=1.8, circles=3)
    ob = catalog.load(str(write(tmp_path, d))).obstacles[0]
    assert ob.circles == 3 and ob.circle_radius_m == pytest.approx(math.hypot(0.75, 0.9))
    assert dataclasses.replace(ob, circles=1).circle_radius_m == pytest.approx(math.hypot(2.25, 0.9))


def test_obstacle_schema_lists_the_obstacle_fields():
    assert list(catalog.OBSTACLE) == [f.name for f in dataclasses.fields(Obstacle)]


@pytest.mark.parametrize("kwargs, part", [
    ({"x_m": NAN}, "x_m = nan"),
    ({"y_m": INF}, "y_m = inf"),
    ({"x_m": True}, "x_m = True"),
    ({"x_m": "ten"}, "x_m = 'ten'"),
    ({"heading_rad": NAN}, "heading_rad = nan"),
    ({"start_s": None}, "start_s = None"),
    ({"radius_m": -1.0}, "radius_m = -1.0"),
    ({"width_m": 0.0}, "width_m = 0.0"),
    ({"circles": 0}, "circles = 0"),
    ({"circles": 3.0}, "circles = 3.0"),
])
def test_obstacle_checks_its_fields(kwargs, part):
    with pytest.raises(ValueError, match=re.escape(part)) as err:
        Obstacle(**{"name": "box", "x_m": 1.0, "y_m": 2.0, **kwargs})
    assert "'box'" in str(err.value)


def test_obstacle_takes_numpy_and_int_numbers_as_floats():
    import numpy as np

    ob = Obstacle("o", np.float32(3.0), 1)
    assert type(ob.x_m) is float and type(ob.y_m) is float


@pytest.mark.parametrize("kwargs, part", [
    ({"speed_mps": INF}, "--speed = inf"),
    ({"speed_mps": NAN}, "--speed = nan"),
    ({"speed_mps": 0.0}, "--speed = 0.0"),
    ({"speed_mps": 1e6}, "--speed = 1000000.0: must be a finite number > 0 and <= 70"),
    ({"ttc_s": INF}, "--ttc = inf"),
    ({"ttc_s": NAN}, "--ttc = nan"),
    ({"mu": NAN}, "--mu = nan"),
    ({"mu": INF}, "--mu = inf"),
])
def test_overrides_reject_non_finite(kwargs, part):
    with pytest.raises(ValueError, match=re.escape(part)):
        catalog.load(BASE_NAME).with_overrides(**kwargs)


def test_more_road_pieces_than_the_controller_has_slots_is_refused_before_the_run():
    # the file loads (its slots are a controller setting); the controller refuses it at construction,
    # where every step used to fail into the braking fallback
    from mmppi.controller import MultiModalMPPI
    from mmppi.settings import MPPISettings

    curve = catalog.load("curve")
    n = len(curve.path.segments)
    with pytest.raises(ValueError, match=f"n_path_segments = 1 .*n_path_segments={n}"):
        MultiModalMPPI(MPPISettings(samples=64, n_path_segments=1), path=curve.path)
    assert len(curve.path.segments) <= SLOTS


def test_a_slower_start_lengthens_the_run_in_proportion():
    base = catalog.load(BASE_NAME)
    slow = base.with_overrides(speed_mps=0.5 * base.speed_mps)
    assert slow.duration_s == pytest.approx(2.0 * base.duration_s)
    assert base.with_overrides(speed_mps=2.0 * base.speed_mps).duration_s == base.duration_s


def test_a_threshold_of_another_reveal_kind_is_refused(tmp_path):
    data = with_change("reveal.kind", "distance")  # the base file sets ttc_s, which "distance" never reads
    with pytest.raises(ValueError, match=r"reveal.ttc_s = 1.7: only read with kind = 'ttc'"):
        catalog.load(str(write(tmp_path, data)))
    del data["reveal"]["ttc_s"]
    assert catalog.load(str(write(tmp_path, data))).reveal_distance_m == catalog.REVEAL_DEFAULTS["distance_m"]


def test_an_obstacles_track_decides_its_motion(tmp_path):
    track = [[0.0, 115.0, 0.0, 0.0], [2.0, 115.0, 5.0, 1.5]]
    d = with_change("obstacles[0].track", track)
    assert catalog.load(str(write(tmp_path, d))).obstacles[0].centre(1.0).tolist() == [115.0, 2.5]
    set_key(d, "obstacles[0].vx_mps", -10.0)  # was accepted and ignored
    with pytest.raises(ValueError, match=r"obstacles\[0\]\.vx_mps: ignored with a track"):
        catalog.load(str(write(tmp_path, d)))
    d = with_change("obstacles[0].track", track)
    set_key(d, "obstacles[0].x_m", 60.0)
    with pytest.raises(ValueError, match="must be its first position"):
        catalog.load(str(write(tmp_path, d)))


def test_a_road_friction_fault_and_mu_override_conflict(tmp_path):
    d = with_change("faults.road_mu", 0.5)
    sc = catalog.load(str(write(tmp_path, d)))
    with pytest.raises(ValueError, match="road_mu = 0.5, which would replace it"):
        sc.with_overrides(mu=0.8)  # the run (and every cell of a --mu sweep) ran at 0.5


def test_ttc_of_obstacles_behind_beside_and_ahead():
    import numpy as np

    from scenarios.world import time_to_collision

    front, heading = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    behind = Obstacle("overtaker", -30.0, 3.5, vx_mps=25.0)  # TTC 0 revealed everything with `together`
    beside = Obstacle("parked", 0.5, 3.5)
    touching = Obstacle("touching", 0.5, 0.5)
    ahead = Obstacle("ahead", 20.7, 0.0)
    assert time_to_collision(front, heading, 10.0, behind, 0.0) == math.inf
    assert time_to_collision(front, heading, 10.0, beside, 0.0) == math.inf
    assert time_to_collision(front, heading, 10.0, touching, 0.0) == 0.0
    assert time_to_collision(front, heading, 10.0, ahead, 0.0) == pytest.approx(2.0)
