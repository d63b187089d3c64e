"""Road users on a highway-env straight road: the ego (driven by the plant), human
IDM vehicles, a crossing pedestrian and a static obstacle.

All of them live in a highway-env :class:`~highway_env.road.road.Road`, so highway-env
does the collisions, the IDM/MOBIL traffic and the rendering. Two small speed-ups for
the straight, axis-aligned road of this project (same results as highway-env's
generic code, without its per-call numpy overhead):

- :class:`AxisAlignedLane` computes lane coordinates with two subtractions;
- :class:`StraightRoadNetwork` finds the closest lane from ``y`` in O(1) and
  :class:`TrafficRoad` searches neighbours with plain float comparisons.

The work per frame is linear in the number of road users (up to a sort), not all-pairs:
:meth:`TrafficRoad.step` tests for collisions only the pairs a sweep along ``x`` finds
within reach, and :meth:`TrafficRoad.neighbour_vehicles` bisects the road users sorted
along the lane; both give highway-env's answer, pair by pair, in its order. Road users that
can no longer interact with the ego are removed (:func:`prune_behind`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from highway_env import utils
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle, LinearVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle, RoadObject

from rmpc_env.geometry import SEPARATION_MARGIN_M, rectangle_corners, rectangle_distance
from rmpc_env.path import PathFrame
from rmpc_env.plant import SingleTrackPlant
from rmpc_env.spec import EGO_LENGTH_M, EGO_WIDTH_M, PEDESTRIAN_SIZE_M, Kind

__all__ = [
    "AxisAlignedLane",
    "EgoVehicle",
    "HumanMobilVehicle",
    "HumanVehicle",
    "Pedestrian",
    "StaticObstacle",
    "StraightRoadNetwork",
    "TrafficRoad",
    "clearance",
    "clearly_separated",
    "footprint",
    "is_a",
    "kind_of",
    "planar_velocity",
    "prune_behind",
]

ROAD_NODES = ("a", "b")


def is_a(road_user: object, cls: type) -> bool:
    """``isinstance(road_user, cls)`` for classes without virtual subclasses, as a look-up in the
    type's ``__mro__``: highway-env's road objects are ABCs, whose ``isinstance`` goes through
    ``ABCMeta.__instancecheck__`` (several times per road user and frame)."""
    return cls in type(road_user).__mro__


class AxisAlignedLane(StraightLane):
    """A :class:`StraightLane` along ``+x``; ``local_coordinates`` without numpy calls."""

    def __init__(self, y: float, x_start: float, length: float, width: float, line_types, speed_limit: float) -> None:
        super().__init__([x_start, y], [x_start + length, y], width=width, line_types=line_types, speed_limit=speed_limit)
        self._x0 = float(x_start)
        self._y0 = float(y)

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        return float(position[0]) - self._x0, float(position[1]) - self._y0


class StraightRoadNetwork(RoadNetwork):
    """``lanes_count`` parallel lanes along ``+x``; lane ``i`` has its centre at ``y = i * lane_width``.

    :param lanes_count: number of lanes
    :param lane_width: lane width (m)
    :param x_start: where the lanes start (m)
    :param length: lane length (m)
    :param speed_limit: speed limit (m/s)
    """

    def __init__(self, lanes_count: int, lane_width: float, x_start: float, length: float, speed_limit: float = 30.0) -> None:
        super().__init__()
        self.lanes_count = int(lanes_count)
        self.lane_width = float(lane_width)
        for i in range(self.lanes_count):
            line_types = [
                LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                LineType.CONTINUOUS_LINE if i == self.lanes_count - 1 else LineType.NONE,
            ]
            self.add_lane(
                *ROAD_NODES, AxisAlignedLane(i * self.lane_width, x_start, length, self.lane_width, line_types, speed_limit)
            )

    def lane_id_at(self, y: float) -> int:
        """Index of the lane whose centre is closest to ``y`` (ties go to the lower index)."""
        i = math.ceil(float(y) / self.lane_width - 0.5)
        return min(max(i, 0), self.lanes_count - 1)

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        # parallel lanes: the heading term of highway-env's distance is the same for all lanes
        return (*ROAD_NODES, self.lane_id_at(position[1]))


class TrafficRoad(Road):
    """A highway-env road on a :class:`StraightRoadNetwork`.

    ``neighbour_vehicles`` gives the same answer as highway-env's for this geometry, and
    skips the road users in ``vehicle.ignored`` (a human driver that does not yield).
    """

    def neighbour_vehicles(self, vehicle: Vehicle, lane_index: LaneIndex = None):
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        if self._positions is not None:
            return self._sorted_neighbours(vehicle, lane)
        x0, y_lane = lane._x0, lane._y0
        half_width = lane.width / 2.0 + 1.0  # highway-env's margin=1
        s_max = lane.length + lane.VEHICLE_LENGTH
        s_min = -lane.VEHICLE_LENGTH
        s = float(vehicle.position[0]) - x0
        ignored = getattr(vehicle, "ignored", ())
        s_front = s_rear = None
        v_front = v_rear = None
        for v, x_v, y_v in self.road_user_positions():
            if v is vehicle or (ignored and v in ignored):
                continue
            if abs(y_v - y_lane) > half_width:
                continue
            s_v = x_v - x0
            if not (s_min <= s_v < s_max):
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front, v_front = s_v, v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, v_rear = s_v, v
        return v_front, v_rear

    def _sorted_neighbours(self, vehicle: Vehicle, lane: AxisAlignedLane):
        """:meth:`neighbour_vehicles` by bisection in the road users sorted along ``s = x - x0``.

        The same answer as the linear scan, ties included: the scan keeps the last of equal ``s``
        in front (``s_v <= s_front``) and the first of equal ``s`` behind (``s_v > s_rear``).
        """
        x0, y_lane = lane._x0, lane._y0
        users, keys = self._sorted_along(x0)
        half_width = lane.width / 2.0 + 1.0  # highway-env's margin=1
        s_max = lane.length + lane.VEHICLE_LENGTH
        s_min = -lane.VEHICLE_LENGTH
        s = float(vehicle.position[0]) - x0
        ignored = getattr(vehicle, "ignored", ())

        def candidate(index: int) -> RoadObject | None:
            v, s_v, y_v = users[index]
            if v is vehicle or (ignored and v in ignored) or abs(y_v - y_lane) > half_width:
                return None
            return v if s_min <= s_v < s_max else None

        start = bisect.bisect_left(keys, s)
        v_front = None
        for index in range(start, len(users)):
            found = candidate(index)
            if found is not None:
                s_front = users[index][1]
                v_front = found
                for later in range(index + 1, len(users)):  # equal s: the scan keeps the last one
                    if users[later][1] != s_front:
                        break
                    v_front = found if (found := candidate(later)) is not None else v_front
                break
        v_rear = None
        for index in range(start - 1, -1, -1):
            found = candidate(index)
            if found is not None:
                s_rear = users[index][1]
                v_rear = found
                for earlier in range(index - 1, -1, -1):  # equal s: the scan keeps the first one
                    if users[earlier][1] != s_rear:
                        break
                    v_rear = found if (found := candidate(earlier)) is not None else v_rear
                break
        return v_front, v_rear

    _positions: list[tuple[RoadObject, float, float]] | None = None
    _sorted: dict[float, tuple[list[tuple[RoadObject, float, float]], list[float]]] | None = None

    def _sorted_along(self, x0: float) -> tuple[list[tuple[RoadObject, float, float]], list[float]]:
        """``(road_user, s, y)`` of :attr:`_positions` sorted by ``s = x - x0`` (stable: the road's order
        among equal ``s``), and the list of ``s``; built once per :meth:`act` and lane origin."""
        assert self._positions is not None
        if self._sorted is None:
            self._sorted = {}
        if x0 not in self._sorted:
            along = sorted(((v, x_v - x0, y_v) for v, x_v, y_v in self._positions), key=lambda item: item[1])
            self._sorted[x0] = (along, [item[1] for item in along])
        return self._sorted[x0]

    def road_user_positions(self) -> list[tuple[RoadObject, float, float]]:
        """``(road_user, x, y)`` of ``vehicles + objects`` without the landmarks, the candidates of
        :meth:`neighbour_vehicles`."""
        return [(v, float(v.position[0]), float(v.position[1])) for v in self.vehicles + self.objects if not is_a(v, Landmark)]

    def act(self) -> None:
        """highway-env's ``Road.act``: every vehicle decides. No road user moves while they
        decide, so their positions are read (and sorted) once for all :meth:`neighbour_vehicles` calls."""
        self._positions = self.road_user_positions()
        self._sorted = None
        try:
            for vehicle in self.vehicles:
                vehicle.act()
        finally:
            self._positions = None
            self._sorted = None

    def step(self, dt: float) -> None:
        """highway-env's ``Road.step`` with its spherical collision pre-check done in floats on the pairs
        a sweep along ``x`` finds within reach (the others fail it), in highway-env's pair order, and
        the pairs that :func:`clearly_separated` proves apart left out of its polygon test."""
        vehicles = self.vehicles
        for vehicle in vehicles:
            vehicle.step(dt)
        # the collision tests move no one (an impact applies at the next step): positions read once
        users = vehicles + self.objects
        n_vehicles = len(vehicles)
        xs = [float(u.position[0]) for u in users]
        ys = [float(u.position[1]) for u in users]
        if not users:
            return
        # every reach (d_i + d_j) / 2 + speed_i dt is at most this bound: a pair farther apart in x fails
        diagonals = [float(u.diagonal) for u in users]
        speeds = [abs(float(u.speed)) for u in vehicles]
        bound = max(diagonals) + (max(speeds) if speeds else 0.0) * dt + 1e-6  # slack: beyond it dx^2 > reach^2
        order = sorted(range(len(users)), key=xs.__getitem__)
        count = len(order)
        pairs: list[tuple[int, int]] = []
        for rank in range(count):
            i = order[rank]
            x_i = xs[i]
            for later in range(rank + 1, count):
                j = order[later]
                if xs[j] - x_i > bound:
                    break
                if i < j:
                    if i < n_vehicles:
                        pairs.append((i, j))
                elif j < n_vehicles:
                    pairs.append((j, i))
        pairs.sort()
        for i, j in pairs:
            vehicle, other = users[i], users[j]
            if not (vehicle.check_collisions or other.check_collisions):
                continue
            dx = xs[j] - xs[i]
            dy = ys[j] - ys[i]
            reach = (vehicle.diagonal + other.diagonal) / 2.0 + vehicle.speed * dt
            if dx * dx + dy * dy > reach * reach:
                continue  # highway-env would return "no collision" here too
            if clearly_separated(vehicle, other, dt):
                continue  # and here (its separating-axis test finds the same axes apart)
            vehicle.handle_collisions(other, dt)


PRUNE_BEHIND_M: float = 300.0
"""How far behind the ego (m, at least; and beyond the perception range) a road user that cannot come
closer is removed by :func:`prune_behind`."""


def _top_speed(road_user: RoadObject) -> float:
    """The largest forward speed the road user can reach (m/s): its speed, or an IDM driver's target speed;
    0 for a pedestrian (it walks across the road) and a static obstacle."""
    if is_a(road_user, Pedestrian) or not is_a(road_user, Vehicle):
        return 0.0
    return max(float(road_user.speed), float(getattr(road_user, "target_speed", 0.0)))


def prune_behind(road: Road, ego: Vehicle, ego_speed_mps: float, behind_m: float = PRUNE_BEHIND_M) -> list[RoadObject]:
    """Remove the road users that can no longer interact with the ego, and return them.

    A road user is removed when it is more than ``behind_m`` behind the ego (centre to centre
    along ``x``) and can never come closer: its top speed (:func:`_top_speed`: 0 for pedestrians
    and obstacles) is at most ``ego_speed_mps``, and no road user that could catch up with the
    ego (a faster one) is behind it, for which it would still be an obstacle. What is left
    behind the ego then only falls back.

    :param ego_speed_mps: the ego's longitudinal speed (m/s), constant
    :param behind_m: the distance behind the ego (m), >= the perception range so that no
        removed road user was observable
    """
    start = float(ego.position[0]) - behind_m
    behind = [(u, x) for u in road.vehicles + road.objects if (x := float(u.position[0])) < start and u is not ego]
    if not behind:
        return []
    # a faster road user ahead of `start` does not matter: nothing behind it is removed for it
    slow = [(u, x) for u, x in behind if _top_speed(u) <= ego_speed_mps]
    limit = min([start, *(x for u, x in behind if _top_speed(u) > ego_speed_mps)])
    removed = [u for u, x in slow if x < limit]
    if removed:
        gone = {id(u) for u in removed}
        road.vehicles[:] = [v for v in road.vehicles if id(v) not in gone]
        road.objects[:] = [o for o in road.objects if id(o) not in gone]
    return removed


def _set_size(obj, length: float, width: float) -> None:
    obj.LENGTH = float(length)
    obj.WIDTH = float(width)
    obj.diagonal = math.hypot(obj.LENGTH, obj.WIDTH)


class EgoVehicle(Vehicle):
    """The ego vehicle: a highway-env :class:`Vehicle` whose motion is the nonlinear plant.

    The env sets :attr:`command` (steering rate, rad/s, or angle, rad, per
    :attr:`command_mode`) before each traffic frame; :meth:`step` integrates the plant
    over the frame and copies its pose into ``position`` / ``heading`` so that
    highway-env's collision checks and renderer see the true vehicle.

    :param road: the road
    :param plant: the ego plant (its state is the truth)
    :param command_mode: ``"steering_rate"`` or ``"steering_angle"``
    """

    LENGTH = EGO_LENGTH_M
    WIDTH = EGO_WIDTH_M
    color = (50, 200, 0)
    impact: np.ndarray | None

    def __init__(self, road: Road, plant: SingleTrackPlant, command_mode: str = "steering_rate") -> None:
        x, y, psi = plant.state[:3]
        super().__init__(road, [x, y], heading=float(psi), speed=plant.speed_mps)
        self.plant = plant
        self.command_mode = command_mode
        self.command = 0.0
        self.action = {"steering": float(plant.state[5]), "acceleration": 0.0}
        self.reset_actuator_log()

    def reset_actuator_log(self) -> None:
        """Clear the actuator's saturation flags accumulated over the frames of one env step."""
        self.servo_rate_saturated = False
        self.servo_angle_saturated = False

    speed_control: Any = None
    """The longitudinal layer (:class:`rmpc_env.longitudinal.IDMSpeedControl`, ``None``: constant speed)."""

    def act(self, action: dict | str | None = None) -> None:
        """The steering is :attr:`command`, set by the env; with a :attr:`speed_control`, its acceleration
        for the next frame is held by the plant (``action["acceleration"]``)."""
        if self.speed_control is not None:
            acceleration = self.speed_control.command(self, self.road)
            self.plant.set_longitudinal_acceleration(acceleration)
            self.action["acceleration"] = acceleration

    path_frame: PathFrame | None = None
    """A curved road's :class:`rmpc_env.path.PathFrame` (``None``: straight): the pose after each frame is
    taken onto the curved road (:meth:`rmpc_env.path.PathFrame.advance`)."""

    def step(self, dt: float) -> None:
        frame = self.path_frame
        x, y, psi = self.plant.state_tuple[:3]
        out = self.plant.step(self.command, dt, self.command_mode)
        if frame is not None:
            x1, y1, psi1 = self.plant.state_tuple[:3]
            self.plant.set_pose(*frame.advance((x, y, psi), (x1, y1, psi1)))
        self.servo_rate_saturated |= out["servo_rate_saturated"]
        self.servo_angle_saturated |= out["servo_angle_saturated"]
        self._sync_from_plant()
        if self.impact is not None:  # highway-env's "will intersect" from the last frame
            self.crashed = True
            self.impact = None

    def _sync_from_plant(self) -> None:
        x, y, psi, _vy, _r, delta = self.plant.state_tuple
        self.position[0] = x
        self.position[1] = y
        self.heading = psi
        self.speed = self.plant.speed_mps
        self.action["steering"] = delta
        self.lane_index = self.road.network.get_closest_lane_index(self.position)
        self.lane = self.road.network.get_lane(self.lane_index)
        if self.road.record_history:
            self.history.appendleft(Vehicle.create_from(self))

    @property
    def velocity(self) -> np.ndarray:
        """World-frame velocity (m/s), (2,), including the body lateral velocity."""
        return np.array(self.velocity_xy())

    def velocity_xy(self) -> tuple[float, float]:
        """World-frame velocity ``(vx, vy)`` (m/s) as floats, the values of :attr:`velocity`."""
        _x, _y, psi, vy, _r, _d = self.plant.state_tuple
        vx = self.plant.speed_mps
        c, s = math.cos(psi), math.sin(psi)
        return vx * c - vy * s, vx * s + vy * c


def planar_velocity(road_user: RoadObject) -> tuple[float, float]:
    """World-frame velocity ``(vx, vy)`` (m/s) of a road user as floats: the values of its
    ``velocity`` (highway-env's ``speed * (cos heading, sin heading)``, the ego's plant velocity)."""
    if is_a(road_user, EgoVehicle):
        return road_user.velocity_xy()
    speed, heading = road_user.speed, road_user.heading
    return speed * math.cos(heading), speed * math.sin(heading)


class HumanVehicle(IDMVehicle):
    """A highway-env IDM driver (no lane changes unless ``enable_lane_change``).

    :attr:`ignored` holds road users this driver does not react to in car-following
    (an aggressive driver that does not yield to a merging ego).
    """

    ignored: tuple = ()
    impact: np.ndarray | None
    crashed: bool

    def act(self, action: dict | str | None = None) -> None:
        """highway-env's ``IDMVehicle.act`` (same decisions, same formulas) in float math:
        the clips of its ``np.clip`` calls are ``min``/``max`` of the same values."""
        if self.crashed:
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steering_max = self.MAX_STEERING_ANGLE
        steering = min(max(self.steering_control(self.target_lane_index), -steering_max), steering_max)
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        acceleration = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle)
        if self.lane_index != self.target_lane_index:  # changing lane: both the current and the target lane
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_acceleration = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle)
            acceleration = min(acceleration, target_acceleration)
        self.action = {"steering": steering, "acceleration": min(max(acceleration, -self.ACC_MAX), self.ACC_MAX)}

    def acceleration(
        self, ego_vehicle: Vehicle, front_vehicle: Vehicle | None = None, rear_vehicle: Vehicle | None = None
    ) -> float:
        """highway-env's ``IDMVehicle.acceleration`` (the IDM, m/s^2) in float math
        (``x ** y`` is the C ``pow`` that ``np.power`` calls)."""
        if not ego_vehicle or not is_a(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = min(max(ego_target_speed, 0), ego_vehicle.lane.speed_limit)
        ratio = max(ego_vehicle.speed, 0) / abs(utils.not_zero(ego_target_speed))
        acceleration = self.COMFORT_ACC_MAX * (1 - ratio**self.DELTA)
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * (self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d)) ** 2
        return acceleration

    def desired_gap(self, ego_vehicle: Vehicle, front_vehicle: Vehicle | None = None, projected: bool = True) -> float:
        """highway-env's ``IDMVehicle.desired_gap`` (m) in float math: the projected speed
        difference is the two-term dot product of ``np.dot``."""
        d0 = self.DISTANCE_WANTED
        tau = self.TIME_WANTED
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        if front_vehicle is None:
            raise ValueError("desired_gap needs a front vehicle, got None")
        if projected:
            ego_vx, ego_vy = planar_velocity(ego_vehicle)
            front_vx, front_vy = planar_velocity(front_vehicle)
            heading = ego_vehicle.heading
            dv = (ego_vx - front_vx) * math.cos(heading) + (ego_vy - front_vy) * math.sin(heading)
        else:
            dv = ego_vehicle.speed - front_vehicle.speed
        return d0 + ego_vehicle.speed * tau + ego_vehicle.speed * dv / (2 * math.sqrt(ab))

    def step(self, dt: float) -> None:
        """highway-env's ``IDMVehicle.step`` (its timer, then the kinematic bicycle of
        ``Vehicle.step``: same formulas, same order of operations) in float math."""
        self.timer += dt
        self.clip_actions()
        beta = math.atan(1 / 2 * math.tan(self.action["steering"]))
        speed = self.speed
        heading_beta = self.heading + beta
        position = self.position
        position[0] += speed * math.cos(heading_beta) * dt
        position[1] += speed * math.sin(heading_beta) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading += speed * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed += self.action["acceleration"] * dt
        self.on_state_update()

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        """highway-env's ``ControlledVehicle.steering_control`` (same formulas) in float math."""
        target_lane = self.road.network.get_lane(target_lane_index)
        longitudinal, lateral = target_lane.local_coordinates(self.position)
        lane_future_heading = target_lane.heading_at(longitudinal + self.speed * self.TAU_PURSUIT)
        speed = utils.not_zero(self.speed)
        lateral_speed_command = -self.KP_LATERAL * lateral
        heading_command = math.asin(min(max(lateral_speed_command / speed, -1.0), 1.0))
        heading_ref = lane_future_heading + min(max(heading_command, -math.pi / 4), math.pi / 4)
        heading_error = (heading_ref - self.heading + math.pi) % (2 * math.pi) - math.pi
        heading_rate_command = self.KP_HEADING * heading_error
        slip_angle = math.asin(min(max(self.LENGTH / 2 / speed * heading_rate_command, -1.0), 1.0))
        steering_angle = math.atan(2 * math.tan(slip_angle))
        return float(min(max(steering_angle, -self.MAX_STEERING_ANGLE), self.MAX_STEERING_ANGLE))


class HumanMobilVehicle(LinearVehicle):
    """A highway-env driver with MOBIL lane changes (``LinearVehicle``)."""

    ignored: tuple = ()

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.collecting_data = False  # highway-env would store regression features forever


class Pedestrian(Vehicle):
    """A pedestrian crossing the road: a small road user in ``road.vehicles``.

    Being a :class:`Vehicle`, it collides, renders, and IDM drivers brake for it when it
    is inside their lane. Its lateral motion follows a simple speed profile, an exact
    function of the env time ``t``:

    - ``t < start_time_s``: stands at ``y0`` (outside the road);
    - walks ``walk_m`` towards the road centre at ``speed_mps``;
    - stands for ``pause_s``;
    - ``after="return"``: walks back to ``y0`` and stays; ``"stop"``: stays in the road.

    :param road: the road
    :param x: longitudinal position (m)
    :param y0: lateral start position (m)
    :param direction: +1 walks towards ``+y``, -1 towards ``-y``
    :param speed_mps: walking speed (m/s), > 0
    :param start_time_s: env time when it starts walking (s)
    :param walk_m: distance walked into the road (m), >= 0
    :param pause_s: time standing in the road before walking back (s)
    :param after: ``"return"`` or ``"stop"``
    :param visible_from_s: env time from which it is observable (default ``start_time_s``)
    :param time_s: env time now (s)
    """

    LENGTH = PEDESTRIAN_SIZE_M
    WIDTH = PEDESTRIAN_SIZE_M
    color = (200, 0, 150)

    def __init__(
        self,
        road: Road,
        x: float,
        y0: float,
        direction: int,
        speed_mps: float,
        start_time_s: float,
        walk_m: float = 3.0,
        pause_s: float = 2.0,
        after: str = "return",
        visible_from_s: float | None = None,
        time_s: float = 0.0,
    ) -> None:
        self.x = float(x)
        self.y0 = float(y0)
        self.walk_sign = 1 if direction > 0 else -1
        self.walk_speed = float(speed_mps)
        self.start_time_s = float(start_time_s)
        self.walk_m = float(walk_m)
        self.pause_s = float(pause_s)
        self.after = after
        self.visible_from_s = self.start_time_s if visible_from_s is None else float(visible_from_s)
        self.time_s = float(time_s)
        self._offset: float | None = None
        """The offset of the last pose update (None before the first)."""
        super().__init__(road, [self.x, self.y0], heading=self.walk_sign * math.pi / 2, speed=0.0)
        self.check_collisions = True
        self._update_pose()

    @property
    def visible(self) -> bool:
        """Whether the pedestrian has left its blind spot (is observable) now."""
        return self.time_s >= self.visible_from_s - 1e-9

    def offset_and_speed(self, t: float) -> tuple[float, float]:
        """Distance walked into the road (m) and signed speed along ``direction`` (m/s) at time ``t``."""
        tau = t - self.start_time_s
        t_walk = self.walk_m / self.walk_speed
        if tau <= 0.0:
            return 0.0, 0.0
        if tau < t_walk:
            return self.walk_speed * tau, self.walk_speed
        tau -= t_walk
        if self.after == "stop" or tau < self.pause_s:
            return self.walk_m, 0.0
        tau -= self.pause_s
        if tau < t_walk:
            return self.walk_m - self.walk_speed * tau, -self.walk_speed
        return 0.0, 0.0

    def _update_pose(self) -> None:
        offset, signed_speed = self.offset_and_speed(self.time_s)
        if signed_speed == 0.0 and offset == self._offset:
            self.speed = 0.0  # standing where it stood: the same position, heading and lane
            return
        self._offset = offset
        self.position[0] = self.x
        self.position[1] = self.y0 + self.walk_sign * offset
        if signed_speed != 0.0:
            self.heading = self.walk_sign * math.pi / 2 if signed_speed > 0 else -self.walk_sign * math.pi / 2
        self.speed = abs(signed_speed)
        self.lane_index = self.road.network.get_closest_lane_index(self.position)
        self.lane = self.road.network.get_lane(self.lane_index)

    def act(self, action: dict | str | None = None) -> None:
        """A pedestrian follows its speed profile; no decision."""

    def step(self, dt: float) -> None:
        self.time_s += dt
        self._update_pose()
        self.impact = None


class StaticObstacle(Obstacle):
    """A stopped obstacle (broken-down car) of a given size, in ``road.objects``.

    :param road: the road
    :param position: centre ``(x, y)`` (m)
    :param length: length (m)
    :param width: width (m)
    """

    def __init__(self, road: Road, position: Sequence[float], length: float = 4.5, width: float = 2.0) -> None:
        super().__init__(road, position, heading=0.0, speed=0.0)
        _set_size(self, length, width)


def make_slow_vehicle(road: Road, position: Sequence[float], speed_mps: float, length: float, width: float) -> Vehicle:
    """A vehicle driving straight at constant speed (the moving variant of the obstacle)."""
    v = Vehicle(road, position, heading=0.0, speed=float(speed_mps))
    _set_size(v, length, width)
    v.check_collisions = False
    return v


def kind_of(road_user: object) -> Kind:
    """Observation ``kind`` code of a road user: pedestrian, static obstacle, else vehicle."""
    if is_a(road_user, Pedestrian):
        return Kind.PEDESTRIAN
    if is_a(road_user, Obstacle):
        return Kind.OBSTACLE
    return Kind.VEHICLE


def footprint(road_user: RoadObject) -> list[tuple[float, float]]:
    """Corners of the rotated ``LENGTH x WIDTH`` rectangle highway-env collides with (m).

    The same points, in the same order, as highway-env's ``RoadObject.polygon()`` (without
    its repeated first point), computed in float math.
    """
    p = road_user.position
    return _corners((float(p[0]), float(p[1]), float(road_user.heading), float(road_user.LENGTH), float(road_user.WIDTH)))


def _corners(shape: tuple[float, float, float, float, float]) -> list[tuple[float, float]]:
    """The four corners of the rectangle ``(x, y, heading, length, width)`` (m, m, rad, m, m), as :func:`footprint`."""
    xs, ys = rectangle_corners(*shape)
    return list(zip(xs[:4], ys[:4], strict=True))


def clearly_separated(road_user: RoadObject, other: RoadObject, dt: float) -> bool:
    """Whether highway-env's ``handle_collisions(other, dt)`` of ``road_user`` would surely do nothing.

    highway-env's ``utils.are_polygons_intersecting`` projects both rectangles
    (:func:`footprint`) on their edge normals (each shape's heading and its normal) and
    reports "intersecting" unless one axis separates them, and "will intersect" (which sets
    an ``impact``) unless one axis separates them after extending ``road_user``'s interval
    by the relative displacement ``(v_user - v_other) dt``. This is the same test in float
    math, true only when both gaps exceed :data:`SEPARATION_MARGIN_M`: then highway-env's
    test finds both "no" too and changes nothing; otherwise the caller runs highway-env's.

    :param road_user: the road user whose ``handle_collisions`` would run
    :param other: the other road user
    :param dt: the frame's time step (s)
    """
    corners_a = footprint(road_user)
    corners_b = footprint(other)
    vax, vay = planar_velocity(road_user)
    vbx, vby = planar_velocity(other)
    dx, dy = (vax - vbx) * dt, (vay - vby) * dt
    margin = SEPARATION_MARGIN_M
    apart = apart_later = False
    for heading in (road_user.heading, other.heading):
        c, s = math.cos(heading), math.sin(heading)
        for nx, ny in ((c, s), (-s, c)):
            projected_a = [x * nx + y * ny for x, y in corners_a]
            projected_b = [x * nx + y * ny for x, y in corners_b]
            min_a, max_a = min(projected_a), max(projected_a)
            min_b, max_b = min(projected_b), max(projected_b)
            apart = apart or min_b - max_a > margin or min_a - max_b > margin
            shift = dx * nx + dy * ny
            if shift < 0.0:
                min_a += shift
            else:
                max_a += shift
            apart_later = apart_later or min_b - max_a > margin or min_a - max_b > margin
            if apart and apart_later:
                return True
    return False


def _pose(road_user: RoadObject, frame: PathFrame | None) -> tuple[float, float, float]:
    """``(x, y, heading)`` of a road user: its env pose, or with ``frame`` its world pose (m, m, rad)."""
    x, y, heading = float(road_user.position[0]), float(road_user.position[1]), float(road_user.heading)
    return (x, y, heading) if frame is None else frame.to_world(x, y, heading)


def clearance(road: Road, ego: Vehicle, frame: PathFrame | None = None) -> float:
    """Smallest distance between the ego's shape and every other road user's shape (m).

    The shapes are the rotated rectangles of highway-env's collision test
    (:func:`footprint`, ``RoadObject.polygon()``: ``LENGTH x WIDTH`` turned by ``heading``
    about the centre) of the road users of ``road.vehicles + road.objects`` that the ego
    can crash into (``collidable`` and ``solid``). The distance is shapely's exact
    Euclidean distance between the two closed polygons: 0 exactly when they intersect or
    touch. Only road users whose centre distance minus their half diagonals (a lower
    bound of the distance) is below the best distance so far are measured exactly: by
    :func:`rmpc_env.geometry.rectangle_distance` (shapely's number, bit for bit, compiled)
    for shapes apart, by shapely for the ones that overlap or nearly touch.

    :param frame: the path frame of a curved road (:class:`rmpc_env.path.PathFrame`): the shapes are
        then placed at their world poses (:meth:`~rmpc_env.path.PathFrame.to_world`), so the distance is
        that of the true shapes on the curve; ``None``: the env's straight-road poses
    :return: the smallest clearance (m), ``inf`` if there is no other road user
    """
    ego_shape = (*_pose(ego, frame), float(ego.LENGTH), float(ego.WIDTH))
    ex, ey = ego_shape[0], ego_shape[1]
    half_diagonal = 0.5 * ego.diagonal
    shapes: list[tuple[float, float, float, float, float]] = []
    bounds: list[float] = []
    upper = math.inf  # a centre distance bounds the distance from above (centres are inside)
    for other in road.vehicles + road.objects:
        if other is ego or not (other.collidable and other.solid):
            continue
        shape = (*_pose(other, frame), float(other.LENGTH), float(other.WIDTH))
        centre_distance = math.hypot(shape[0] - ex, shape[1] - ey)
        upper = min(upper, centre_distance)
        shapes.append(shape)
        bounds.append(centre_distance - half_diagonal - 0.5 * other.diagonal)
    if not shapes:
        return math.inf
    best = math.inf
    touching: list[tuple[float, float, float, float, float]] = []  # overlapping or nearly touching: shapely decides
    for shape, bound in zip(shapes, bounds, strict=True):
        if bound > upper:
            continue
        distance = rectangle_distance(*ego_shape, *shape)
        if distance < 0.0:
            touching.append(shape)
        elif distance < best:
            best = distance
    if touching:
        rings = [_corners(ego_shape)] + [_corners(shape) for shape in touching]
        polygons = shapely.polygons(np.array(rings, dtype=float))  # shapely closes each ring with its first corner
        best = min(best, float(np.min(shapely.distance(polygons[0], polygons[1:]))))
    return best
