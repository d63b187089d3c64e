"""CommonRoad scenario files (XML) as scenes of the env, in the path frame of the ego's lane.

:func:`load_scene` reads a file with ``commonroad-io``'s XML reader (the ``commonroad`` extra)
and turns it into a :class:`CommonRoadScene`:

- **road**: the reference line is the centre line of the ego's start lanelet chained with its
  predecessors and successors (the first of each), a :class:`rmpc_env.path.SplinePath`; the env's
  frame is its path frame (:mod:`rmpc_env.path`): ``x`` = arc length from the ego's start,
  ``y = ego_lane * lane_width + d``. The lanes are the ego's lanelet and its same-direction
  neighbours at the ego's start (lane 0 the rightmost; outer lanes that leave the parallel-lane
  model over the stretch, an exit or a merging lane, are left out: their road users still drive
  there), of one width ``lane_width`` (the least-squares spacing of their centres over the
  episode's stretch). The env's lanes are parallel to the reference line at ``y = i * lane_width``;
  how far the file's lane centres are from that is
  measured over the stretch (:attr:`CommonRoadScene.lane_centre_error_m`) and a file whose error
  exceeds :data:`LANE_CENTRE_TOLERANCE_M` is refused;
- **ego**: the planning problem's initial state (position, orientation, velocity): its lateral
  offset and heading relative to the lane, its speed is the env's ``speed`` (the start speed of the
  env's default ``ego_speed_control="idm"`` on these scenes, :mod:`rmpc_env.longitudinal`);
- **traffic**: every dynamic obstacle, replayed along its recorded trajectory with its own
  rectangle (:class:`rmpc_env.replay.ReplayedVehicle`); uncertain states (position sets,
  intervals) are replayed at their centres;
- **target lane**: the lane of the planning problem's goal lanelet when it is not the ego's
  lane; otherwise the only lane next to the ego's, or the side ``"left"``/``"right"`` given in
  the configuration (``commonroad_target_lane``), else the file is refused;
- **goal**: the goal's time interval, position (lanelets or shapes, in world coordinates) and
  velocity interval (the ego's ``vx``); an orientation interval is not judged.

The XML reader of ``commonroad-io`` does not import protobuf (its package pins protobuf 3.20.2,
which ray and tensorboard do not accept): install ``commonroad-io`` without its dependencies,
then the rest of the extra (``scripts/install.sh`` does).
"""

from __future__ import annotations

import functools
import itertools
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from rmpc_env._optional import require
from rmpc_env.path import SplinePath

__all__ = ["LANE_CENTRE_TOLERANCE_M", "TARGET_SIDES", "CommonRoadScene", "GoalRegion", "Track", "load_scene"]

LANE_CENTRE_TOLERANCE_M: float = 0.5
"""Largest distance (m) between a file lane's centre and the env's lane centre ``i * lane_width``
(in the path frame) over the episode's stretch; a file beyond it is refused."""

TARGET_SIDES: tuple[str, ...] = ("goal", "left", "right")
"""``commonroad_target_lane`` values: from the goal (or the only neighbour lane), or a side."""

_STRETCH_BEHIND_M = 50.0  # the stretch of road checked: from this far behind the ego start ...
_STRETCH_AHEAD_S = 2.0  # ... to the ego's reach at the goal's end plus this many seconds


@dataclass(frozen=True)
class Track:
    """One recorded road user in the env frame.

    :param obstacle_id: the file's obstacle id
    :param length: rectangle length (m)
    :param width: rectangle width (m)
    :param t: (K,) times (s), increasing, ``t[0] = 0``
    :param x: (K,) env ``x`` (m)
    :param y: (K,) env ``y`` (m)
    :param psi: (K,) heading relative to the road (rad)
    :param speed: (K,) speed (m/s)
    """

    obstacle_id: int
    length: float
    width: float
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    speed: np.ndarray


@dataclass(frozen=True)
class GoalRegion:
    """The planning problem's goal as the env judges it.

    :param t_start_s: start of the goal's time interval (s)
    :param t_end_s: its end (s)
    :param shapes: world polygons of the goal position (empty: any position)
    :param description: what the goal asks, for messages and reports
    :param speed_range_mps: the goal's velocity interval ``(lo, hi)`` (m/s); ``None``: any speed
    """

    t_start_s: float
    t_end_s: float
    shapes: tuple[Any, ...]
    description: str
    speed_range_mps: tuple[float, float] | None = None

    def contains(self, t_s: float, world_xy: tuple[float, float], speed_mps: float | None = None) -> bool:
        """Whether the ego's centre ``world_xy`` (m) at time ``t_s`` (s), at the speed ``speed_mps`` (m/s), is in
        the goal region (a goal with a velocity interval needs ``speed_mps``)."""
        if not (self.t_start_s - 1e-9 <= t_s <= self.t_end_s + 1e-9):
            return False
        if self.speed_range_mps is not None:
            if speed_mps is None:
                raise ValueError(f"the goal ({self.description}) has a velocity interval: contains() needs speed_mps")
            lo, hi = self.speed_range_mps
            if not (lo - 1e-9 <= float(speed_mps) <= hi + 1e-9):
                return False
        if not self.shapes:
            return True
        point = shapely.Point(*world_xy)
        return any(shape.covers(point) for shape in self.shapes)


@dataclass(frozen=True)
class CommonRoadScene:
    """A CommonRoad file as the env uses it (module docstring)."""

    file: str
    benchmark_id: str
    dt_s: float
    path: SplinePath
    lanes_count: int
    lane_width_m: float
    ego_lane: int
    target_lane: int
    target_source: str
    ego_y_m: float
    ego_psi_rad: float
    ego_speed_mps: float
    lane_centre_error_m: float
    tracks: tuple[Track, ...]
    goal: GoalRegion

    @property
    def duration_s(self) -> float:
        """Episode length (s): the end of the goal's time interval."""
        return self.goal.t_end_s


def _reader(path: str) -> Any:
    module = require("commonroad.common.reader.file_reader_xml", "commonroad", "the CommonRoad scenario source")
    return module.XMLFileReader(path)


def _value(attribute: Any) -> float:
    """An exact value, or the centre of an interval."""
    if hasattr(attribute, "start") and hasattr(attribute, "end"):
        return 0.5 * (float(attribute.start) + float(attribute.end))
    return float(attribute)


def _position(attribute: Any) -> tuple[float, float]:
    """A point, or the centre of a position set."""
    if hasattr(attribute, "center"):
        centre = attribute.center
        if hasattr(centre, "x"):  # a shapely point
            return float(centre.x), float(centre.y)
        return float(centre[0]), float(centre[1])
    if hasattr(attribute, "shapely_object"):
        c = attribute.shapely_object.centroid
        return float(c.x), float(c.y)
    p = np.asarray(attribute, dtype=float).reshape(-1)
    return float(p[0]), float(p[1])


def _chain(network: Any, lanelet: Any) -> list[Any]:
    """``lanelet`` with its predecessors (first of each) before it and successors after it."""
    chain = [lanelet]
    seen = {lanelet.lanelet_id}
    while chain[0].predecessor and chain[0].predecessor[0] not in seen:
        chain.insert(0, network.find_lanelet_by_id(chain[0].predecessor[0]))
        seen.add(chain[0].lanelet_id)
    while chain[-1].successor and chain[-1].successor[0] not in seen:
        chain.append(network.find_lanelet_by_id(chain[-1].successor[0]))
        seen.add(chain[-1].lanelet_id)
    return chain


def _vertices(chain: list[Any], side: str = "center_vertices") -> np.ndarray:
    parts = [np.asarray(getattr(lanelet, side), dtype=float) for lanelet in chain]
    return np.concatenate([parts[0], *(p[1:] for p in parts[1:])])


def _lanes_at_start(network: Any, ego_lanelet: Any) -> list[Any]:
    """The ego's lanelet and its same-direction neighbours, rightmost first."""
    lanes = [ego_lanelet]
    while lanes[0].adj_right is not None and lanes[0].adj_right_same_direction:
        lanes.insert(0, network.find_lanelet_by_id(lanes[0].adj_right))
    while lanes[-1].adj_left is not None and lanes[-1].adj_left_same_direction:
        lanes.append(network.find_lanelet_by_id(lanes[-1].adj_left))
    return lanes


def _densify(vertices: np.ndarray, step_m: float = 2.0) -> np.ndarray:
    out = [vertices[:1]]
    for a, b in itertools.pairwise(vertices):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / step_m))
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)


def _goal(problem: Any, network: Any, dt: float) -> GoalRegion:
    states = problem.goal.state_list
    if len(states) != 1:
        raise ValueError(f"the planning problem's goal must have one state, got {len(states)}")
    state = states[0]
    dt_goal = state.time_step
    shapes: list[Any] = []
    described = []
    lanelets = problem.goal.lanelets_of_goal_position or {}
    for ids in lanelets.values():
        for lanelet_id in ids:
            shapes.append(network.find_lanelet_by_id(lanelet_id).polygon.shapely_object)
            described.append(f"lanelet {lanelet_id}")
    if not lanelets and getattr(state, "position", None) is not None:
        position = state.position
        for occupancy in getattr(position, "occupancies", None) or getattr(position, "shapes", None) or [position]:
            shapes.append(occupancy.shapely_object)
        described.append("a position shape")
    speed_range = None
    velocity = getattr(state, "velocity", None)
    if velocity is not None:
        lo, hi = (float(velocity.start), float(velocity.end)) if hasattr(velocity, "start") else (float(velocity),) * 2
        speed_range = (lo, hi)
        described.append(f"speed {lo:g}-{hi:g} m/s")
    return GoalRegion(
        t_start_s=float(dt_goal.start) * dt,
        t_end_s=float(dt_goal.end) * dt,
        shapes=tuple(shapes),
        description=", ".join(described) or "any position",
        speed_range_mps=speed_range,
    )


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime: float, target_side: str) -> CommonRoadScene:
    del mtime  # part of the cache key: a changed file is read again
    reader = _reader(path)
    try:
        scenario, problems = reader.open()
    except Exception as error:  # commonroad-io asserts and raises whatever its parsing meets: name the file
        raise ValueError(f"commonroad_file {path!r} is not a CommonRoad file commonroad-io reads: {error}") from error
    problem_list = list(problems.planning_problem_dict.values())
    if len(problem_list) != 1:
        raise ValueError(f"commonroad_file {path!r}: one planning problem is supported, the file has {len(problem_list)}")
    problem = problem_list[0]
    dt = float(scenario.dt)
    network = scenario.lanelet_network
    initial = problem.initial_state
    ego_xy = _position(initial.position)
    ego_heading = _value(initial.orientation)
    ego_speed = _value(initial.velocity)
    found = network.find_lanelet_by_position([np.array(ego_xy)])[0]
    if not found:
        raise ValueError(f"commonroad_file {path!r}: the ego's initial position {ego_xy} is on no lanelet")
    ego_lanelet = network.find_lanelet_by_id(found[0])
    reference = _vertices(_chain(network, ego_lanelet))
    line = SplinePath(reference)
    s_ego, d_ego = line.project(*ego_xy, 0.0)
    line = SplinePath(reference, s_origin=s_ego)  # s = 0 at the ego's start

    goal = _goal(problem, network, dt)
    lanes = _lanes_at_start(network, ego_lanelet)
    ego_lane = lanes.index(ego_lanelet)
    s_lo = -_STRETCH_BEHIND_M
    s_hi = ego_speed * (goal.t_end_s + _STRETCH_AHEAD_S) + _STRETCH_BEHIND_M
    offsets: list[np.ndarray] = []
    widths: list[np.ndarray] = []
    for lanelet in lanes:
        chain = _chain(network, lanelet)
        centre = _densify(_vertices(chain))
        left, right = _densify(_vertices(chain, "left_vertices")), _densify(_vertices(chain, "right_vertices"))
        sd = np.array([line.project(float(px), float(py), 0.0) for px, py in centre])
        inside = (sd[:, 0] >= s_lo) & (sd[:, 0] <= s_hi)
        offsets.append(sd[inside, 1])
        n = min(len(left), len(right))
        width = np.hypot(*(left[:n] - right[:n]).T)
        sw = np.array([line.project(float(px), float(py), 0.0)[0] for px, py in 0.5 * (left[:n] + right[:n])])
        widths.append(width[(sw >= s_lo) & (sw <= s_hi)])
    # outer lanes that leave the parallel-lane model (an exit, a merging lane) are left out, from the outside in
    first, last = 0, len(lanes) - 1
    while True:
        kept = range(first, last + 1)
        lane_width = _lane_width(offsets, widths, kept, ego_lane)
        errors = {
            i: float(np.max(np.abs(offsets[i] - (i - ego_lane) * lane_width))) if len(offsets[i]) else math.inf for i in kept
        }
        if first < ego_lane and errors[first] > LANE_CENTRE_TOLERANCE_M:
            first += 1
        elif last > ego_lane and errors[last] > LANE_CENTRE_TOLERANCE_M:
            last -= 1
        else:
            break
    centre_error = max(errors.values())
    if centre_error > LANE_CENTRE_TOLERANCE_M:
        raise ValueError(
            f"commonroad_file {path!r}: its lanes are not parallel lanes of one width: a lane centre is {centre_error:.2f} m "
            f"from the env's lane centre over the episode's stretch (at most {LANE_CENTRE_TOLERANCE_M} m is supported)"
        )
    lanes = lanes[first : last + 1]
    ego_lane -= first

    target, source = _target_lane(path, problem, network, lanes, ego_lane, target_side)
    y_line = ego_lane * lane_width
    tracks = []
    for obstacle in scenario.dynamic_obstacles:
        tracks.append(_track(path, obstacle, line, y_line, dt))
    tracks.extend(_static_track(path, obstacle, line, y_line) for obstacle in scenario.static_obstacles)
    ego_psi = (ego_heading - line.point(0.0)[2] + math.pi) % (2 * math.pi) - math.pi
    return CommonRoadScene(
        file=path,
        benchmark_id=str(scenario.scenario_id),
        dt_s=dt,
        path=line,
        lanes_count=len(lanes),
        lane_width_m=lane_width,
        ego_lane=ego_lane,
        target_lane=target,
        target_source=source,
        ego_y_m=y_line + d_ego,
        ego_psi_rad=float(ego_psi),
        ego_speed_mps=ego_speed,
        lane_centre_error_m=centre_error,
        tracks=tuple(tracks),
        goal=goal,
    )


def _lane_width(offsets: list[np.ndarray], widths: list[np.ndarray], kept: range, ego_lane: int) -> float:
    """The width of the env's lanes (m): the least-squares spacing of the kept lanes' centres
    (``d = (i - ego_lane) w``), or the ego lanelet's mean width on a one-lane road."""
    k = np.concatenate([np.full(len(offsets[i]), float(i - ego_lane)) for i in kept])
    d = np.concatenate([offsets[i] for i in kept])
    if not np.any(k):
        return float(np.mean(widths[ego_lane]))
    return float(k @ d / (k @ k))


def _target_lane(path: str, problem: Any, network: Any, lanes: list[Any], ego_lane: int, side: str) -> tuple[int, str]:
    ids = [lanelet.lanelet_id for lanelet in lanes]
    neighbours = [i for i in (ego_lane - 1, ego_lane + 1) if 0 <= i < len(lanes)]
    if side == "left" or side == "right":
        target = ego_lane + (1 if side == "left" else -1)
        if not 0 <= target < len(lanes):
            raise ValueError(f"commonroad_target_lane={side!r}: the ego's lane has no lane on its {side} in {path!r}")
        return target, f"config ({side})"
    for goal_ids in (problem.goal.lanelets_of_goal_position or {}).values():
        for lanelet_id in goal_ids:
            for i, lane in enumerate(lanes):
                chain_ids = {lanelet.lanelet_id for lanelet in _chain(network, lane)}
                if lanelet_id in chain_ids and i in neighbours:
                    return i, f"goal (lanelet {lanelet_id})"
    if len(neighbours) == 1:
        return neighbours[0], f"the only lane next to the ego's (lanelet {ids[neighbours[0]]})"
    raise ValueError(
        f"commonroad_file {path!r}: its goal names no lane next to the ego's and the ego's lane has lanes on both sides; "
        "set commonroad_target_lane to 'left' or 'right'"
    )


def _track(path: str, obstacle: Any, line: SplinePath, y_line: float, dt: float) -> Track:
    shape = obstacle.obstacle_shape
    if not (hasattr(shape, "length") and hasattr(shape, "width")):
        raise ValueError(
            f"commonroad_file {path!r}: obstacle {obstacle.obstacle_id} has a {type(shape).__name__} shape; "
            "only rectangles are supported"
        )
    if int(obstacle.initial_state.time_step) != 0:
        raise ValueError(
            f"commonroad_file {path!r}: obstacle {obstacle.obstacle_id} appears at time step "
            f"{obstacle.initial_state.time_step}; only road users present at time step 0 are supported"
        )
    states = [obstacle.initial_state]
    prediction = obstacle.prediction
    if prediction is not None and hasattr(prediction, "trajectory"):
        states += list(prediction.trajectory.state_list)
    rows = []
    s_guess = 0.0
    for state in states:
        x, y = _position(state.position)
        s, d, psi = line.to_path(x, y, _value(state.orientation), s_guess)
        s_guess = s
        rows.append((int(state.time_step) * dt, s, y_line + d, psi, _value(state.velocity)))
    data = np.array(rows)
    return Track(int(obstacle.obstacle_id), float(shape.length), float(shape.width), *data.T)


def _static_track(path: str, obstacle: Any, line: SplinePath, y_line: float) -> Track:
    shape = obstacle.obstacle_shape
    if not (hasattr(shape, "length") and hasattr(shape, "width")):
        raise ValueError(f"commonroad_file {path!r}: static obstacle {obstacle.obstacle_id} is not a rectangle")
    x, y = _position(obstacle.initial_state.position)
    s, d, psi = line.to_path(x, y, _value(obstacle.initial_state.orientation), 0.0)
    one = np.array([0.0])
    return Track(
        int(obstacle.obstacle_id),
        float(shape.length),
        float(shape.width),
        one,
        one * s,
        one * (y_line + d),
        one * psi,
        one * 0,
    )


def load_scene(path: str | os.PathLike[str], target_side: str = "goal") -> CommonRoadScene:
    """Read a CommonRoad XML file into a :class:`CommonRoadScene` (cached per file, its mtime and ``target_side``).

    :param path: the XML file
    :param target_side: one of :data:`TARGET_SIDES` (``commonroad_target_lane``)
    :raises rmpc_env._optional.MissingExtraError: ``commonroad-io`` is not installed
    :raises ValueError: the file is missing, or holds what the env does not support (the message says what)
    """
    if target_side not in TARGET_SIDES:
        raise ValueError(f"commonroad_target_lane must be one of {TARGET_SIDES}, got {target_side!r}")
    name = os.fspath(path)
    if not os.path.isfile(name):
        raise ValueError(f"commonroad_file must be an existing CommonRoad XML file, got {name!r}")
    return _load(os.path.abspath(name), os.path.getmtime(name), target_side)
