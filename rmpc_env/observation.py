"""The observation of ``RmpcLaneChange-v0``: a ``Dict`` of the ego, nearby road users, the road and V2X.

A highway-env :class:`~highway_env.envs.common.observation.ObservationType`. Feature
order and meaning are :data:`rmpc_env.spec.EGO_FEATURES`, :data:`~rmpc_env.spec.OBJECT_FEATURES`
and :data:`~rmpc_env.spec.V2X_FEATURES` (indices :class:`~rmpc_env.spec.Ego`,
:class:`~rmpc_env.spec.Obj`, :class:`~rmpc_env.spec.V2X`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import ObservationType

from rmpc_env.spec import EGO_FEATURES, OBJECT_FEATURES, V2X, V2X_FEATURES, Ego, Kind, Obj
from rmpc_env.traffic import Pedestrian, kind_of

if TYPE_CHECKING:
    from rmpc_env.env import RmpcLaneChangeEnv

__all__ = [
    "POSITION_X_MAX_M",
    "POSITION_Y_MAX_M",
    "ROAD_MU_ESTIMATE_MAX",
    "SPEED_MAX_MPS",
    "TIME_MAX_S",
    "YAW_RATE_MAX_RADPS",
    "LaneChangeObservation",
]

POSITION_X_MAX_M = 1.0e5
"""Bound of ``ego.x`` (m)."""
POSITION_Y_MAX_M = 100.0
"""Bound of every lateral position: ``ego.y``, ``road``, ``v2x.target_lane_y`` (m)."""
SPEED_MAX_MPS = 60.0
"""Bound of every speed (m/s)."""
YAW_RATE_MAX_RADPS = 10.0
"""Bound of ``ego.r`` (rad/s)."""
TIME_MAX_S = 1000.0
"""Bound of ``v2x.time_since_warning`` (s)."""
ROAD_MU_ESTIMATE_MAX = 2.0
"""Upper bound of ``v2x.road_mu_estimate`` (``road_mu`` <= 1.2 times at most 1.5 with the largest estimate error)."""
_LENGTH_MAX_M = 30.0
_WIDTH_MAX_M = 10.0


class LaneChangeObservation(ObservationType):
    """``Dict`` observation: ``ego`` (7,), ``objects`` (N, 8), ``road`` (L + 2,), ``v2x`` (4,), float32.

    Every value is clipped to the space's bounds. See the table of
    :class:`rmpc_env.env.RmpcLaneChangeEnv`.

    :param env: the env (its plant, road, V2X state and lane geometry are read at each :meth:`observe`)
    :param objects_count: N, rows of ``objects``
    :param perception_range_m: largest centre distance of an observed road user (m)
    :param lanes_count: L, lanes of the road
    :param steering_angle_max_rad: bound of ``ego.delta`` (rad)
    """

    env: RmpcLaneChangeEnv

    def __init__(
        self,
        env: RmpcLaneChangeEnv,
        objects_count: int = 8,
        perception_range_m: float = 150.0,
        lanes_count: int = 3,
        steering_angle_max_rad: float = 0.30,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        self.objects_count = int(objects_count)
        self.perception_range_m = float(perception_range_m)
        self.lanes_count = int(lanes_count)
        f32 = np.float32
        ego_hi = np.zeros(len(EGO_FEATURES), dtype=f32)
        ego_hi[[Ego.X, Ego.Y, Ego.PSI, Ego.VY, Ego.R, Ego.DELTA, Ego.VX]] = (
            POSITION_X_MAX_M, POSITION_Y_MAX_M, math.pi, SPEED_MAX_MPS, YAW_RATE_MAX_RADPS, steering_angle_max_rad,
            SPEED_MAX_MPS,
        )  # fmt: skip
        ego_lo = -ego_hi
        ego_lo[Ego.VX] = 0.0
        rng = self.perception_range_m
        obj_hi = np.zeros(len(OBJECT_FEATURES), dtype=f32)
        obj_lo = np.zeros(len(OBJECT_FEATURES), dtype=f32)
        obj_hi[[Obj.PRESENT, Obj.DX, Obj.DY, Obj.VX, Obj.VY, Obj.LENGTH, Obj.WIDTH, Obj.KIND]] = (
            1.0, rng, rng, SPEED_MAX_MPS, SPEED_MAX_MPS, _LENGTH_MAX_M, _WIDTH_MAX_M, max(Kind),
        )  # fmt: skip
        obj_lo[[Obj.DX, Obj.DY, Obj.VX, Obj.VY]] = (-rng, -rng, -SPEED_MAX_MPS, -SPEED_MAX_MPS)
        n = self.objects_count
        v2x_lo = np.zeros(len(V2X_FEATURES), dtype=f32)
        v2x_hi = np.zeros(len(V2X_FEATURES), dtype=f32)
        v2x_lo[V2X.TARGET_LANE_Y] = -POSITION_Y_MAX_M
        v2x_hi[[V2X.WARNING, V2X.TARGET_LANE_Y, V2X.TIME_SINCE_WARNING, V2X.ROAD_MU_ESTIMATE]] = (
            1.0, POSITION_Y_MAX_M, TIME_MAX_S, ROAD_MU_ESTIMATE_MAX,
        )  # fmt: skip
        road_hi = np.full(self.lanes_count + 2, POSITION_Y_MAX_M, dtype=f32)
        self.bounds: dict[str, tuple[np.ndarray, np.ndarray]] = {
            "ego": (ego_lo, ego_hi),
            "objects": (np.tile(obj_lo, (n, 1)), np.tile(obj_hi, (n, 1))),
            "road": (-road_hi, road_hi),
            "v2x": (v2x_lo, v2x_hi),
        }
        """``(low, high)`` of each key (float32 arrays), the space's bounds."""

    def space(self) -> spaces.Dict:
        """The ``Dict`` of float32 boxes with the bounds :attr:`bounds`."""
        return spaces.Dict({key: spaces.Box(lo, hi, dtype=np.float32) for key, (lo, hi) in self.bounds.items()})

    def observe(self) -> dict[str, np.ndarray]:
        """The observation of the current scene (fresh float32 arrays)."""
        env = self.env
        x, y, psi, vy, r, delta = env.plant.state_tuple
        vx = env.plant.speed_mps
        # not highway_env.utils.wrap_to_pi: ((psi + pi) % 2pi) - pi differs from atan2 in the last
        # bits, which float32 keeps for |psi| < ~1e-8, and it maps pi to -pi
        psi_wrapped = math.atan2(math.sin(psi), math.cos(psi))
        ego = np.array([x, y, psi_wrapped, vy, r, delta, vx], dtype=np.float32)

        n = self.objects_count
        range2 = self.perception_range_m**2
        candidates = []
        observer = self.observer_vehicle
        for other in env.road.vehicles + env.road.objects:
            if other is observer or (isinstance(other, Pedestrian) and not other.visible):
                continue
            p = other.position
            dx, dy = float(p[0]) - x, float(p[1]) - y
            d2 = dx * dx + dy * dy
            if d2 <= range2:
                candidates.append((d2, dx, dy, other))
        candidates.sort(key=lambda c: c[0])
        objects = np.zeros((n, len(OBJECT_FEATURES)), dtype=np.float32)
        for row, (_d2, dx, dy, other) in enumerate(candidates[:n]):
            vel = other.velocity
            length, width = other.LENGTH, other.WIDTH
            if isinstance(other, Pedestrian):  # a square footprint: the same whichever way it walks
                length = width = max(other.LENGTH, other.WIDTH)
            objects[row] = (1.0, dx, dy, float(vel[0]), float(vel[1]), length, width, kind_of(other))

        y_min, y_max = env.road_edges
        road = np.array([*env.lane_centres, y_min, y_max], dtype=np.float32)
        since = env.time - env.warning_started_s if env.v2x_warning and env.warning_started_s is not None else 0.0
        v2x = np.array([1.0 if env.v2x_warning else 0.0, env.target_lane_y, since, env.road_mu_estimate], dtype=np.float32)
        obs = {"ego": ego, "objects": objects, "road": road, "v2x": v2x}
        for key, (lo, hi) in self.bounds.items():
            np.clip(obs[key], lo, hi, out=obs[key])
        return obs
