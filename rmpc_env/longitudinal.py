"""The ego's longitudinal speed: constant (the paper's scenarios) or IDM car following (recorded traffic).

The paper's ego drives at a constant speed and is steered only; the env's action stays the steering
command either way. Config ``ego_speed_control`` (:data:`EGO_SPEED_CONTROLS`):

- ``"constant"``: ``vx`` = ``speed`` throughout (the plant's longitudinal acceleration is 0);
- ``"idm"``: :class:`IDMSpeedControl`, an env-side car-following layer: at every traffic frame the
  Intelligent Driver Model of highway-env (``IDMVehicle.acceleration``, in the float form of
  :meth:`rmpc_env.traffic.HumanVehicle.acceleration`, with highway-env's IDM constants) on the road user
  ahead in the ego's current lane (``road.neighbour_vehicles``), with the desired speed ``speed`` (the
  start speed), then limited: acceleration at most :data:`ACCEL_MAX_MPS2` (and the braking limit), braking at most
  :data:`BRAKE_FRICTION_SHARE` ``* road_mu * g``, jerk at most :data:`JERK_MAX_MPS3`, and never below
  :data:`MIN_SPEED_MPS`. The plant holds that acceleration over the frame
  (:meth:`rmpc_env.plant.SingleTrackPlant.set_longitudinal_acceleration`: ``dvx = ax``, and the friction
  ellipse takes the braking share from the tyres' lateral force).
- ``None`` (the default): ``"idm"`` for ``scenario="commonroad"`` (recorded traffic brakes: a constant-speed
  ego runs into it), ``"constant"`` for the paper's scenarios (their trajectories are unchanged).
"""

from __future__ import annotations

import math
from typing import Any

from highway_env.vehicle.behavior import IDMVehicle

from rmpc_env.spec import GRAVITY_MPS2
from rmpc_env.traffic import HumanVehicle

__all__ = [
    "ACCEL_MAX_MPS2",
    "BRAKE_FRICTION_SHARE",
    "EGO_SPEED_CONTROLS",
    "JERK_MAX_MPS3",
    "MIN_SPEED_MPS",
    "IDMSpeedControl",
    "ego_speed_control",
]

EGO_SPEED_CONTROLS: tuple[str, ...] = ("constant", "idm")
"""The values of config ``ego_speed_control`` (``None``: the scenario's default, :func:`ego_speed_control`)."""

ACCEL_MAX_MPS2: float = IDMVehicle.COMFORT_ACC_MAX
"""Largest acceleration (m/s^2): the IDM's own maximum ``a`` (highway-env's 3 m/s^2)."""

BRAKE_FRICTION_SHARE: float = 0.8
"""Largest braking deceleration as a share of the adhesion ``road_mu * g`` (7.8 m/s^2 at ``mu`` 1, 3.9 at
0.5): an emergency brake that leaves the tyres ``sqrt(1 - 0.8^2)`` = 60 % of their lateral force."""

JERK_MAX_MPS3: float = 10.0
"""Largest rate of change of the acceleration (m/s^3): full braking at ``mu`` 1 builds up in 0.8 s."""

MIN_SPEED_MPS: float = 1.0
"""The ego never brakes below this speed (m/s): the single-track model is singular at standstill
(``vx`` divides its tyre slip), so stop-and-go down to 0 is not modelled."""


class _EgoIDM:
    """highway-env's IDM constants and formulas, for the ego (no vehicle of its own)."""

    COMFORT_ACC_MAX = IDMVehicle.COMFORT_ACC_MAX
    COMFORT_ACC_MIN = IDMVehicle.COMFORT_ACC_MIN
    DISTANCE_WANTED = IDMVehicle.DISTANCE_WANTED
    TIME_WANTED = IDMVehicle.TIME_WANTED
    DELTA = IDMVehicle.DELTA
    acceleration = HumanVehicle.acceleration
    desired_gap = HumanVehicle.desired_gap


def ego_speed_control(value: str | None, scenario: str) -> str:
    """The speed control of an episode: ``value``, or for ``None`` the scenario's default (module docstring).

    :raises ValueError: ``value`` is neither ``None`` nor one of :data:`EGO_SPEED_CONTROLS`
    """
    if value is None:
        return "idm" if scenario == "commonroad" else "constant"
    if value not in EGO_SPEED_CONTROLS:
        raise ValueError(f"config['ego_speed_control'] must be None or one of {EGO_SPEED_CONTROLS}, got {value!r}")
    return value


class IDMSpeedControl:
    """The ``"idm"`` speed control of the ego (module docstring).

    :param desired_speed_mps: the IDM's desired speed ``v0`` (m/s), > 0
    :param road_mu: road adhesion, for the braking limit
    :param frame_dt_s: the traffic frame (s) over which each command is held, > 0
    """

    def __init__(self, desired_speed_mps: float, road_mu: float, frame_dt_s: float) -> None:
        for name, value in (("desired_speed_mps", desired_speed_mps), ("road_mu", road_mu), ("frame_dt_s", frame_dt_s)):
            if not (math.isfinite(float(value)) and float(value) > 0.0):
                raise ValueError(f"IDMSpeedControl: {name} must be finite and > 0, got {value!r}")
        self.desired_speed_mps = float(desired_speed_mps)
        self.brake_max_mps2 = BRAKE_FRICTION_SHARE * float(road_mu) * GRAVITY_MPS2
        """Largest braking deceleration (m/s^2), > 0."""
        self.accel_max_mps2 = min(ACCEL_MAX_MPS2, self.brake_max_mps2)
        """Largest acceleration (m/s^2): :data:`ACCEL_MAX_MPS2`, or the braking limit where the adhesion is lower."""
        self.frame_dt_s = float(frame_dt_s)
        self.acceleration_mps2 = 0.0
        """The last command (m/s^2), the start of the next one's jerk limit."""
        self.leader = None
        """The road user the last command followed (``None``: a free road)."""
        self._idm: Any = _EgoIDM()  # highway-env's IDM methods on the ego's constants

    def command(self, ego: Any, road: Any) -> float:
        """The acceleration (m/s^2) for the next frame: the IDM on the leader in ``ego``'s lane, limited.

        :param ego: the ego vehicle (a highway-env ``Vehicle`` with ``speed``, ``lane_index``, ``target_speed``)
        :param road: its road (``neighbour_vehicles``)
        """
        front, _rear = road.neighbour_vehicles(ego, ego.lane_index)
        self.leader = front
        wanted = float(self._idm.acceleration(ego_vehicle=ego, front_vehicle=front))
        a = min(max(wanted, -self.brake_max_mps2), self.accel_max_mps2)
        step = JERK_MAX_MPS3 * self.frame_dt_s
        a = min(max(a, self.acceleration_mps2 - step), self.acceleration_mps2 + step)
        floor = (MIN_SPEED_MPS - float(ego.speed)) / self.frame_dt_s  # reach at most down to MIN_SPEED_MPS
        a = max(a, min(floor, 0.0))
        self.acceleration_mps2 = a
        return a
