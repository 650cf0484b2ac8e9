"""CommonRoad scenarios in and out: `load_commonroad(file.xml) -> Scenario`, `export_commonroad(scenario,
out)` and `write_solution(...)` (the ego's trajectory as a CommonRoad solution file).

Optional extra `commonroad` (commonroad-io 2024.x, the 2020a XML format of the benchmark files).

**Import.** From the first planning problem:

* **route:** the lanelet that holds the initial position, then its successors, one at a time, until the
  goal's lanelet or the end of the network. A lanelet with several successors (a junction or a fork) is an
  error naming it.
* **reference path:** the route's centre line from the ego's projection onwards, fitted with at most
  `MAX_PIECES` lines and arcs (the model's path slots, `n_path_segments`): the curvature profile is split
  into the pieces that fit the heading best (dynamic programming). If the fitted path leaves the centre
  line by more than `FIT_TOLERANCE_M`, the road is an error naming the route's lanelets.
* **road edges:** the outermost boundaries of the road beside the route (adjacent lanelets followed in
  both directions, oncoming ones included), as signed lateral distances from the path. The model's edges
  are constant, so the narrowest place along the route sets each.
* **ego:** the initial position (its lateral offset is `ego_y_m`) and speed, which is also the reference
  speed; the heading is the path's (the start state's orientation is reported if it differs by > 0.1 rad).
* **goal:** the goal region's position (its centre projected on the path) becomes `goal_s_m`; the end of its
  time interval the duration (else 10 s).
* **obstacles:** static and dynamic obstacles with a rectangle or circle shape (any other shape is an
  error naming the obstacle). A dynamic obstacle follows its own recorded trajectory in the world
  (`Obstacle.track`); the controller still predicts it at constant velocity.

* **frame:** every position is shifted by the whole number of kilometres (`FRAME_GRID_M`) that brings the
  ego's start within 500 m of the origin (`frame_origin_m`): the float32 kernels lose accuracy far from the
  origin (6 mm at 10 km, 5 cm at 100 km; maps in UTM coordinates lie at 10^5-10^6 m). A file already near
  its origin is not moved. `facts["frame"]` states the shift, and `write_solution` adds it back.

CommonRoad has no friction and no occlusion: `mu` is 1.0 (`--mu` overrides) and obstacles are perceived from
the start (`reveal = "always"`).

**Export** writes a straight or curved road of lanes between our edges (one lanelet per lane: a 3.5 m lane
centred on the path, then 3.5 m lanes outwards, `lane_bounds`, so that an import follows the same path),
the obstacles (static, or dynamic with their constant-velocity trajectory sampled at `EXPORT_DT_S`), and a
planning problem (the ego's start, the goal at `goal_s_m` as a rectangle across the
road). What CommonRoad cannot hold (friction, occluders, reveal rule, facts, faults) is listed in the
returned notes.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from model.path import ReferencePath
from scenarios.catalog import MAX_DURATION_S, Scenario
from scenarios.world import Obstacle

MAX_PIECES = 4  # the prediction model's path slots (build_step(n_path_segments=4))
FIT_TOLERANCE_M = 0.25  # largest lateral gap between the fitted path and the lane's centre line [m]
RESAMPLE_M = 1.0  # centre-line sampling for the fit [m]
LANE_WIDTH_M = 3.5
EXPORT_DT_S = 0.1
FRAME_GRID_M = 1000.0  # the import's shift of the file's frame is a multiple of this [m]


def _require() -> None:
    try:
        import commonroad  # noqa: F401
    except ImportError as err:
        raise ValueError("CommonRoad files need commonroad-io: pip install 'mmppi[commonroad]'") from err


# --- the path fit -------------------------------------------------------------------------------------
def _resample(points: np.ndarray, step_m: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-9]
    points = points[keep]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    grid = np.linspace(0.0, s[-1], max(int(s[-1] / step_m) + 1, 3))
    return np.c_[np.interp(grid, s, points[:, 0]), np.interp(grid, s, points[:, 1])]


def fit_path(points: np.ndarray, max_pieces: int = MAX_PIECES) -> tuple[ReferencePath, float]:
    """At most `max_pieces` lines/arcs through the polyline `points` (n, 2), starting at its first point:
    (path, largest lateral distance of the polyline from it [m])."""
    pts = _resample(np.asarray(points, float), RESAMPLE_M)
    d = np.diff(pts, axis=0)
    ds = np.linalg.norm(d, axis=1)
    psi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))  # heading of each chord, at its midpoint
    s_mid = np.cumsum(ds) - 0.5 * ds
    n = len(psi)
    # prefix sums: a linear heading (constant curvature) fit over any chords i..j-1 in O(1)
    Sx, Sy = np.r_[0, np.cumsum(s_mid)], np.r_[0, np.cumsum(psi)]
    Sxx, Sxy, Syy = (
        np.r_[0, np.cumsum(s_mid**2)],
        np.r_[0, np.cumsum(s_mid * psi)],
        np.r_[0, np.cumsum(psi**2)],
    )

    def fit(i: int, j: int) -> tuple[float, float, float]:
        """(squared heading residual, slope = curvature, heading at s = 0) of chords i..j-1."""
        m = j - i
        sx, sy, sxx, sxy, syy = (
            Sx[j] - Sx[i],
            Sy[j] - Sy[i],
            Sxx[j] - Sxx[i],
            Sxy[j] - Sxy[i],
            Syy[j] - Syy[i],
        )
        var_x, cov = sxx - sx * sx / m, sxy - sx * sy / m
        slope = cov / var_x if m >= 2 and var_x > 1e-12 else 0.0
        res = syy - sy * sy / m - slope * cov
        return max(res, 0.0), slope, (sy - slope * sx) / m

    step = max(1, n // 150)  # breakpoint candidates every `step` chords keep the search quick
    candidates = sorted(set(range(step, n, step)) | {n})
    layer: dict[int, tuple[float, list[int]]] = {0: (0.0, [0])}  # end chord -> (cost, breakpoints)
    full = None
    for _ in range(max_pieces):  # layer k: the best split of chords 0..end-1 into k pieces
        layer = {
            end: min((c + fit(start, end)[0], br + [end]) for start, (c, br) in layer.items() if start < end)
            for end in candidates
            if any(start < end for start in layer)
        }
        if n in layer and (full is None or layer[n][0] < full[0] - 1e-9):
            full = layer[n]
        if full is not None and full[0] < 1e-8:  # exact already: no more pieces
            break
    breaks = full[1]
    s_pts = np.r_[0.0, np.cumsum(ds)]  # arc length of each resampled point
    lengths = np.array([np.sum(ds[a:b]) for a, b in zip(breaks[:-1], breaks[1:], strict=True)])
    kappas = np.array([fit(a, b)[1] for a, b in zip(breaks[:-1], breaks[1:], strict=True)])
    psi0 = fit(breaks[0], breaks[1])[2]

    def build(v: np.ndarray) -> ReferencePath:
        m = len(kappas)
        inner = np.abs(v[1:m]) + 1e-3  # the interior pieces' lengths (> 0); the last one takes the rest
        last = max(s_pts[-1] - float(np.sum(inner)), 1e-3)
        pieces = list(zip([*inner, last], v[m:], strict=True))
        return ReferencePath.from_pieces(
            pieces, x0_m=float(pts[0, 0]), y0_m=float(pts[0, 1]), psi0_rad=float(v[0])
        )

    def residual(v: np.ndarray) -> np.ndarray:
        x, y, _ = build(v).point(s_pts)
        return np.r_[x - pts[:, 0], y - pts[:, 1]]

    # the split above fits the heading; the positions are then fitted directly (lengths, curvatures, start
    # heading), which removes the drift of chaining headings fitted piece by piece
    from scipy.optimize import least_squares

    v0 = np.r_[psi0, lengths[:-1], kappas]
    path = build(least_squares(residual, v0, x_scale="jac").x)
    return path, max_deviation_m(path, pts)


def max_deviation_m(path: ReferencePath, points: np.ndarray) -> float:
    """Largest distance of `points` (n, 2) from `path` (each projected near its arc length)."""
    pts = np.asarray(points, float)
    s_guess = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    worst = 0.0
    for (x, y), s0 in zip(pts, s_guess, strict=True):
        s = path.project(float(x), float(y), float(s0), window_m=10.0)
        px, py, _ = path.point(s)
        worst = max(worst, math.hypot(x - float(px), y - float(py)))
    return worst


# --- import -------------------------------------------------------------------------------------------
def _route(network: Any, start_id: int, goal_ids: set[int]) -> list[Any]:
    """The lanelets from `start_id` along their successors until a goal lanelet or the network's end."""
    route, seen = [network.find_lanelet_by_id(start_id)], {start_id}
    while route[-1].lanelet_id not in goal_ids and route[-1].successor:
        succ = route[-1].successor
        if len(succ) > 1:
            raise ValueError(
                f"lanelet {route[-1].lanelet_id} has {len(succ)} successors {sorted(succ)}: a "
                "junction or fork cannot be represented (one lane route only)"
            )
        if succ[0] in seen:
            break  # a closed loop: one lap
        seen.add(succ[0])
        route.append(network.find_lanelet_by_id(succ[0]))
    return route


def _outer(network: Any, lanelet: Any, side: str) -> np.ndarray:
    """The outermost boundary polyline beside `lanelet` on `side` ("left"/"right"), across adjacent
    lanelets (oncoming ones too: a boundary seen from the other direction swaps sides)."""
    current, facing, seen = lanelet, True, {lanelet.lanelet_id}
    while True:
        want_left = (side == "left") == facing
        nxt = current.adj_left if want_left else current.adj_right
        same = current.adj_left_same_direction if want_left else current.adj_right_same_direction
        if nxt is None or nxt in seen:
            break
        seen.add(nxt)
        current, facing = network.find_lanelet_by_id(nxt), facing == bool(same)
    return current.left_vertices if ((side == "left") == facing) else current.right_vertices


def _shape(ob: Any) -> tuple[float, float, float, np.ndarray, float]:
    """(length, width, radius (0: box), centre offset (2,), orientation [rad]) of a rectangle or circle, the
    offset and orientation relative to the obstacle's state (commonroad-io's `rotate_translate_local`: the
    shape turns about its own centre by the state's orientation, and the state's position is added to its
    centre); ValueError for other shapes."""
    from commonroad.geometry.shape import Circle, Rectangle

    shape = ob.obstacle_shape
    if isinstance(shape, Rectangle):
        return shape.length, shape.width, 0.0, np.asarray(shape.center, float), float(shape.orientation)
    if isinstance(shape, Circle):
        return 2 * shape.radius, 2 * shape.radius, shape.radius, np.asarray(shape.center, float), 0.0
    raise ValueError(
        f"obstacle {ob.obstacle_id}: shape {type(shape).__name__} cannot be represented "
        "(rectangle or circle only)"
    )


def _obstacle(ob: Any, dt_s: float, t0_step: int) -> Obstacle:
    """Our obstacle for a CommonRoad one, its times counted from the planning problem's start step.

    A dynamic obstacle follows its recorded trajectory and exists only while the recording runs
    (`Obstacle.track_lifetime`): a road user that enters or leaves the scene is not there before or after."""
    from commonroad.prediction.prediction import TrajectoryPrediction

    length, width, radius, offset, shape_heading = _shape(ob)

    def placed(state: Any) -> tuple[float, float, float]:
        """(x, y, heading) of the shape's centre for an obstacle state (position, orientation)."""
        pos, heading = np.asarray(state.position, float), float(getattr(state, "orientation", 0.0) or 0.0)
        return float(pos[0] + offset[0]), float(pos[1] + offset[1]), heading + shape_heading

    st = ob.initial_state
    x, y, heading = placed(st)
    speed = float(getattr(st, "velocity", 0.0) or 0.0)
    moving = float(getattr(st, "orientation", 0.0) or 0.0)  # the velocity is along the state's orientation
    track: tuple = ()
    prediction = getattr(ob, "prediction", None)
    if prediction is not None:
        if not isinstance(prediction, TrajectoryPrediction):
            raise ValueError(
                f"obstacle {ob.obstacle_id}: a {type(prediction).__name__} cannot be followed "
                "(a trajectory prediction only)"
            )
        states = [st, *prediction.trajectory.state_list]
        rows = [((state.time_step - t0_step) * dt_s, *placed(state)) for state in states]
        track = tuple(rows) if len(rows) >= 2 else ()
    return Obstacle(
        name=f"{ob.obstacle_type.value}-{ob.obstacle_id}",
        x_m=x,
        y_m=y,
        length_m=length,
        width_m=width,
        heading_rad=heading,
        vx_mps=speed * math.cos(moving),
        vy_mps=speed * math.sin(moving),
        radius_m=radius,
        track=track,
        track_lifetime=bool(track),
    )


def _goal(problem: Any, path: ReferencePath, dt_s: float, t0_step: int) -> tuple[float, float]:
    """(goal_s_m, duration_s) of the goal region (inf / 10 s where it has no position / time): the
    position's centre projected on the path (for a shape group, such as the lanelets of a lanelet goal,
    the nearest of its shapes' centres); the duration from the start step to the end of the interval."""
    goal_s, duration = math.inf, 10.0
    for st in problem.goal.state_list:
        ts = getattr(st, "time_step", None)
        if ts is not None and hasattr(ts, "end"):
            duration = min(float(ts.end - t0_step) * dt_s, MAX_DURATION_S)
        pos = getattr(st, "position", None)
        shapes = getattr(pos, "shapes", None) or ([pos] if pos is not None else [])
        for shape in shapes:
            if not hasattr(shape, "center"):
                raise ValueError(f"planning problem {problem.planning_problem_id}: goal position "
                                 f"{type(shape).__name__} has no centre")
            c = np.asarray(shape.center, float)
            s0 = float(np.hypot(*(c - path.segments[0, 1:3])))
            goal_s = min(goal_s, path.project(float(c[0]), float(c[1]), s0, window_m=max(50.0, s0)))
    if not duration > 0:
        raise ValueError(f"planning problem {problem.planning_problem_id}: the goal's time interval ends at "
                         f"or before the start step {t0_step}")
    return goal_s, duration


def _start_on_centre(centre: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The centre line from the ego's projection onwards: the start point's foot on the nearest of the
    polyline's pieces (either side of its nearest vertex), then the vertices after it."""
    a, b = centre[:-1], centre[1:]
    d = b - a
    frac = np.clip(np.einsum("ij,ij->i", start - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0, 1)
    foot = a + frac[:, None] * d
    i = int(np.argmin(np.linalg.norm(foot - start, axis=1)))
    return np.vstack([foot[i], centre[i + 1 :]])


HEADING_NOTE_RAD = 0.1  # a start orientation this far off the path's heading is reported


def _check_heading(problem: Any, path: ReferencePath) -> None:
    """Warn when the start state's orientation differs from the path heading the ego starts with."""
    psi = getattr(problem.initial_state, "orientation", None)
    if psi is None:
        return
    _, _, phi = path.point(0.0)
    off = math.remainder(float(psi) - float(phi), 2.0 * math.pi)
    if abs(off) > HEADING_NOTE_RAD:
        warnings.warn(f"planning problem {problem.planning_problem_id}: the start orientation "
                      f"{float(psi):.3f} rad is {off:+.3f} rad off the lane's heading; the ego starts "
                      "along the lane", stacklevel=3)


def frame_origin_m(problem: Any) -> np.ndarray:
    """The point of the file's frame that becomes our origin: the multiple of `FRAME_GRID_M` nearest the
    planning problem's initial position, (0, 0) for a file whose ego starts within 500 m of its origin."""
    return np.round(np.asarray(problem.initial_state.position, float) / FRAME_GRID_M) * FRAME_GRID_M + 0.0


def load_commonroad(path: str | Path, mu: float = 1.0) -> Scenario:
    """A CommonRoad XML file as a `Scenario` (module docstring); ValueError naming what cannot be mapped."""
    _require()
    from commonroad.common.file_reader import CommonRoadFileReader

    path = Path(path)
    try:
        cr, problems = CommonRoadFileReader(str(path)).open()
    except Exception as err:  # noqa: BLE001 - the reader raises many kinds for a broken file
        raise ValueError(f"not a readable CommonRoad file: {type(err).__name__}: {err}") from err
    if not problems.planning_problem_dict:
        raise ValueError("the file has no planning problem (the ego's start and goal)")
    problem = problems.planning_problem_dict[min(problems.planning_problem_dict)]
    origin = frame_origin_m(problem)
    recentred = bool(np.any(origin != 0.0))
    network = cr.lanelet_network
    if recentred:  # before anything is read from it: the path fit is conditioned near 0 too
        from commonroad.scenario.lanelet import LaneletNetwork

        cr.translate_rotate(-origin, 0.0)
        problems.translate_rotate(-origin, 0.0)
        # the network's position index does not follow a translation: built anew
        network = LaneletNetwork.create_from_lanelet_network(cr.lanelet_network)
    start = np.asarray(problem.initial_state.position, float)
    found = network.find_lanelet_by_position([start])[0]
    if not found:
        raise ValueError(
            f"planning problem {problem.planning_problem_id}: the initial position "
            f"{(start + origin).tolist()} lies on no lanelet"
        )
    goal_ids = {i for ids in (problem.goal.lanelets_of_goal_position or {}).values() for i in ids}
    route = _route(network, found[0], goal_ids)
    ids = [ln.lanelet_id for ln in route]
    centre = np.concatenate([route[0].center_vertices] + [ln.center_vertices[1:] for ln in route[1:]])
    centre = _start_on_centre(centre, start)  # the path starts at the ego's projection on the centre line
    head = centre[0]
    ref, deviation = fit_path(centre)
    if deviation > FIT_TOLERANCE_M:
        raise ValueError(
            f"the centre line of lanelets {ids} needs more than {MAX_PIECES} lines and arcs: the "
            f"best fit leaves it by {deviation:.2f} m (tolerance {FIT_TOLERANCE_M} m)"
        )

    def offsets(points: np.ndarray) -> np.ndarray:
        """Signed lateral offsets from the path of the boundary points ahead of the ego."""
        out = []
        for x, y in np.asarray(points, float):
            s0 = float(np.hypot(x - head[0], y - head[1]))
            s = ref.project(float(x), float(y), s0, window_m=max(20.0, s0))
            if s > 0.0:
                out.append(ref.lateral_offset(float(x), float(y), s))
        return np.asarray(out)

    # constant edges: the narrowest place beside the route

    left = np.concatenate([offsets(_outer(network, ln, "left")) for ln in route])
    right = np.concatenate([offsets(_outer(network, ln, "right")) for ln in route])
    if not len(left) or not len(right):
        raise ValueError(f"lanelets {ids}: no road boundary beside the route")
    path_ref = ReferencePath(ref.segments, left_edge_m=float(left.min()), right_edge_m=float(right.max()))
    ego_y = path_ref.lateral_offset(float(start[0]), float(start[1]), 0.0)
    t0_step = int(problem.initial_state.time_step)
    _check_heading(problem, path_ref)
    goal_s, duration = _goal(problem, path_ref, cr.dt, t0_step)
    obstacles = tuple(_obstacle(ob, cr.dt, t0_step)
                      for ob in list(cr.static_obstacles) + list(cr.dynamic_obstacles))
    speed = float(problem.initial_state.velocity)
    if not speed > 0:
        raise ValueError(
            f"planning problem {problem.planning_problem_id}: initial velocity {speed} must be > 0"
        )
    facts = {
        "source": f"CommonRoad {cr.scenario_id} (route lanelets {ids}, path fit within {deviation:.2f} m)"
    }
    if recentred:
        facts["frame"] = (f"positions are the file's minus ({origin[0]:.0f}, {origin[1]:.0f}) m "
                          "(re-centred for the float32 kernels; a solution file adds it back)")
    return Scenario(
        name=str(cr.scenario_id),
        description=f"CommonRoad scenario {cr.scenario_id}",
        mu=mu,
        speed_mps=speed,
        duration_s=duration,
        goal_s_m=goal_s,
        path=path_ref,
        obstacles=obstacles,
        reveal="always",
        facts=facts,
        ego_y_m=ego_y,
    )


# --- export -------------------------------------------------------------------------------------------
def _path_length_m(scenario: Scenario) -> float:
    """How much road to write: past the goal, the obstacles and what the ego can drive in the duration."""
    reach = scenario.speed_mps * scenario.duration_s + 50.0
    if math.isfinite(scenario.goal_s_m):
        reach = max(reach, scenario.goal_s_m + 50.0)
    return reach


def export_commonroad(scenario: Scenario, out: str | Path) -> list[str]:
    """Write `scenario` as CommonRoad XML to `out`; returns notes on what the format cannot hold."""
    _require()
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Circle, Rectangle
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
    from commonroad.scenario.scenario import Location, ScenarioID
    from commonroad.scenario.scenario import Scenario as CRScenario
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    path = scenario.path
    s = np.arange(0.0, _path_length_m(scenario) + 1e-9, 1.0)
    width = path.left_edge_m - path.right_edge_m
    bounds = lane_bounds(path.right_edge_m, path.left_edge_m)
    lanes = len(bounds) - 1
    network = LaneletNetwork()
    ids = list(range(1, lanes + 1))
    for i in range(lanes):
        lo, hi = bounds[i], bounds[i + 1]
        left = np.c_[path.edge_polyline(s, hi)]
        right = np.c_[path.edge_polyline(s, lo)]
        centre = np.c_[path.edge_polyline(s, 0.5 * (lo + hi))]
        network.add_lanelet(
            Lanelet(
                left,
                centre,
                right,
                ids[i],
                adjacent_left=ids[i + 1] if i + 1 < lanes else None,
                adjacent_left_same_direction=True if i + 1 < lanes else None,
                adjacent_right=ids[i - 1] if i > 0 else None,
                adjacent_right_same_direction=True if i > 0 else None,
                lanelet_type={LaneletType.UNKNOWN},
            )
        )
    cr = CRScenario(
        dt=EXPORT_DT_S, scenario_id=ScenarioID(country_id="ZAM", map_name=_map_name(scenario.name), map_id=1)
    )
    cr.add_objects(network)
    steps = int(round(scenario.duration_s / EXPORT_DT_S))
    notes: list[str] = []
    for k, ob in enumerate(scenario.obstacles):
        shape = (
            Circle(ob.radius_m)
            if ob.length_m == ob.width_m == 2 * ob.radius_m
            else Rectangle(ob.length_m, ob.width_m)
        )
        # a recorded road user exists only over its track (`track_lifetime`): written from the first to the
        # last time step inside it, as CommonRoad has it (a car that enters or leaves)
        first, last = 0, steps
        if ob.track_lifetime:
            first = max(math.ceil(ob.track[0][0] / EXPORT_DT_S - 1e-9), 0)
            last = min(math.floor(ob.track[-1][0] / EXPORT_DT_S + 1e-9), steps)
            if last - first < 1:
                notes.append(f"obstacle {ob.name} dropped: it is in the scene for less than one "
                             f"{EXPORT_DT_S} s step of the run")
                continue
        t0 = first * EXPORT_DT_S
        c0, v0 = ob.centre(t0), ob.velocity(t0)
        init = InitialState(
            time_step=first,
            position=c0,
            orientation=ob.heading(t0),
            velocity=float(np.hypot(*v0)),
            acceleration=0.0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        moving = ob.track or any(np.any(ob.velocity(t) != 0) for t in np.linspace(0, scenario.duration_s, 50))
        oid = 100 + k
        if not moving:
            cr.add_objects(StaticObstacle(oid, ObstacleType.PARKED_VEHICLE, shape, init))
            continue
        states = [
            CustomState(
                time_step=i,
                position=ob.centre(i * EXPORT_DT_S),
                orientation=ob.heading(i * EXPORT_DT_S),
                velocity=float(np.hypot(*ob.velocity(i * EXPORT_DT_S))),
            )
            for i in range(first + 1, last + 1)
        ]
        cr.add_objects(
            DynamicObstacle(
                oid, ObstacleType.CAR, shape, init,
                TrajectoryPrediction(Trajectory(first + 1, states), shape),
            )
        )
    x0, y0, psi0 = path.point(0.0)
    start = np.array([x0, y0]) + scenario.ego_y_m * np.array([-math.sin(psi0), math.cos(psi0)])
    ego = InitialState(
        time_step=0,
        position=start,
        orientation=psi0,
        velocity=scenario.speed_mps,
        acceleration=0.0,
        yaw_rate=0.0,
        slip_angle=0.0,
    )
    goal_state: dict[str, Any] = {"time_step": Interval(0, steps)}
    if math.isfinite(scenario.goal_s_m):
        gx, gy, gpsi = path.point(float(scenario.goal_s_m))
        centre = np.array([gx, gy]) + 0.5 * (path.left_edge_m + path.right_edge_m) * np.array(
            [-math.sin(gpsi), math.cos(gpsi)]
        )
        goal_state["position"] = Rectangle(5.0, width, centre, gpsi)
    problem = PlanningProblem(1, ego, GoalRegion([CustomState(**goal_state)]))
    writer = CommonRoadFileWriter(
        cr,
        PlanningProblemSet([problem]),
        author="mmppi export",
        affiliation="mmppi",
        source=f"mmppi scenario {scenario.name}",
        tags=set(),
        location=Location(),
    )
    with contextlib.redirect_stdout(io.StringIO()):  # the writer prints "Replace file ..."
        writer.write_to_file(str(out), OverwriteExistingFile.ALWAYS)
    notes.insert(0, f"friction mu = {scenario.mu} (CommonRoad has none: pass --mu when running the file)")
    holding = next(i for i in range(lanes) if bounds[i] <= 0.0 <= bounds[i + 1])
    moved = 0.5 * (bounds[holding] + bounds[holding + 1])
    if abs(moved) >= 0.005:  # an imported road's edges are a few 1e-5 m off the lanes: not worth a note
        notes.append(f"the road is too narrow for a {LANE_WIDTH_M} m lane centred on the path: the path's "
                     f"lane centre, which an import follows, is {moved:+.2f} m off the path")
    if scenario.occluders:
        notes.append(f"{len(scenario.occluders)} occluder(s) dropped (CommonRoad has no occlusion)")
    if "frame" in scenario.facts:
        notes.append(f"positions written in the import's re-centred frame, not the original file's: "
                     f"{scenario.facts['frame']}")
    if scenario.facts:
        notes.append(f"facts {sorted(scenario.facts)} dropped (CommonRoad has no place for them)")
    if scenario.reveal != "always":
        notes.append(f"reveal rule {scenario.reveal!r} dropped: obstacles are perceived from the start")
    if scenario.faults.active:
        notes.append(f"faults {scenario.faults.active} dropped (pass them as --fault when running the file)")
    own = [ob.name for ob in scenario.obstacles  # a box is written as a rectangle: its circles are lost
           if ob.circles > 1 or (ob.radius_m and not ob.length_m == ob.width_m == 2 * ob.radius_m
                                 and abs(ob.radius_m - ob.slice_radius_m) > 1e-9)]
    if own:
        notes.append(f"controller circles (radius_m, circles) of {', '.join(own)} dropped: an import gives "
                     "the box's circumscribed circle")
    if abs(scenario.ego_y_m) > 1e-9:
        notes.append(f"the ego starts {scenario.ego_y_m:+.2f} m off the path: an import follows the centre "
                     "of the lane it starts in, not this path")
    return notes


def lane_bounds(right_m: float, left_m: float, sliver_m: float = 0.5) -> list[float]:
    """Lateral lane boundaries [m] (rising, from the right edge to the left) for export: a `LANE_WIDTH_M`
    lane centred on the path (offset 0) where the edges allow, then lanes of that width outwards; a strip
    narrower than `sliver_m` left at an edge widens the lane beside it. An import then follows the centre
    of the lane holding the path: the path itself, unless an edge cuts into that lane."""
    half = 0.5 * LANE_WIDTH_M
    inner = [max(right_m, -half), min(left_m, half)]
    up = [inner[1]]
    while left_m - up[-1] > 1e-9:
        up.append(min(up[-1] + LANE_WIDTH_M, left_m))
    down = [inner[0]]
    while down[-1] - right_m > 1e-9:
        down.append(max(down[-1] - LANE_WIDTH_M, right_m))
    if len(up) > 1 and up[-1] - up[-2] < sliver_m:
        del up[-2]
    if len(down) > 1 and down[-2] - down[-1] < sliver_m:
        del down[-2]
    return down[::-1] + up


def _map_name(name: str) -> str:
    clean = "".join(ch for ch in name.title() if ch.isalnum())
    return clean or "Mmppi"


# --- solution -----------------------------------------------------------------------------------------
def write_solution(xml_path: str | Path, trace: dict[str, np.ndarray], out: str | Path) -> Path:
    """The ego's driven trajectory of a run on the CommonRoad file `xml_path` as a CommonRoad solution file
    `out` (single-track states: position, steer angle, speed, heading, yaw rate, sideslip, at the
    scenario's time step, from the planning problem's start step; vehicle model ST, type BMW_320i, cost
    function JB1, the first planning problem).

    `trace`: the run's trace (`trace.npz`: t_s, x_m, y_m, psi_rad, vx_mps, vy_mps, r_radps, steer_rad,
    sideslip_rad)."""
    _require()
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )
    from commonroad.scenario.state import STState
    from commonroad.scenario.trajectory import Trajectory

    cr, problems = CommonRoadFileReader(str(xml_path)).open()
    problem_id = min(problems.planning_problem_dict)
    problem = problems.planning_problem_dict[problem_id]
    t0_step = int(problem.initial_state.time_step)  # the run's t = 0
    origin = frame_origin_m(problem)  # the run drove in the import's re-centred frame
    t = np.asarray(trace["t_s"], float)
    steps = np.arange(0, int(np.floor(t[-1] / cr.dt + 1e-9)) + 1)

    def at(key: str) -> np.ndarray:
        return np.interp(steps * cr.dt, t, np.asarray(trace[key], float))

    x, y, psi, steer = (
        at("x_m") + origin[0],
        at("y_m") + origin[1],
        np.interp(steps * cr.dt, t, np.unwrap(trace["psi_rad"])),
        at("steer_rad"),
    )
    speed = np.hypot(at("vx_mps"), at("vy_mps"))
    yaw, beta = at("r_radps"), at("sideslip_rad")
    states = [
        STState(
            time_step=t0_step + int(k),
            position=np.array([x[i], y[i]]),
            steering_angle=float(steer[i]),
            velocity=float(speed[i]),
            orientation=float(psi[i]),
            yaw_rate=float(yaw[i]),
            slip_angle=float(beta[i]),
        )
        for i, k in enumerate(steps)
    ]
    solution = Solution(
        cr.scenario_id,
        [
            PlanningProblemSolution(
                problem_id, VehicleModel.ST, VehicleType.BMW_320i, CostFunction.JB1,
                Trajectory(t0_step, states),
            )
        ],
    )
    out = Path(out)
    CommonRoadSolutionWriter(solution).write_to_file(str(out.parent), out.name, overwrite=True)
    return out
