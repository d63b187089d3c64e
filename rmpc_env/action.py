"""The action of ``RmpcLaneChange-v0``: a normalized steering command.

A highway-env :class:`~highway_env.envs.common.action.ActionType`: the agent's action
``a`` in ``Box(-1, 1, (1,), float32)`` is validated, clipped to ``[-1, 1]`` and mapped to
the physical command of the ego's steering actuator, which
:class:`rmpc_env.traffic.EgoVehicle` holds over the control period.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.action import ActionType

from rmpc_env.limits import SteeringLimits
from rmpc_env.spec import ACTION_TYPES
from rmpc_env.traffic import EgoVehicle

if TYPE_CHECKING:
    from highway_env.envs.common.abstract import AbstractEnv

__all__ = ["SteeringAction"]


class SteeringAction(ActionType):
    """Normalized steering action ``a`` in ``[-1, 1]`` -> front-wheel steering command.

    ============================ ================================= =====
    ``command``                  physical command                  unit
    ============================ ================================= =====
    ``"steering_rate"``          ``a * rate_max_radps``            rad/s
    ``"steering_angle"``         ``a * angle_max_rad`` (target)    rad
    ============================ ================================= =====

    :param env: the env
    :param command: one of :data:`rmpc_env.spec.ACTION_TYPES`
    :param angle_max_rad: steering-angle limit (rad), > 0
    :param rate_max_radps: steering-rate limit (rad/s), > 0
    """

    def __init__(
        self,
        env: AbstractEnv,
        command: str = "steering_rate",
        angle_max_rad: float = SteeringLimits.angle_max_rad,
        rate_max_radps: float = SteeringLimits.rate_max_radps,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        if command not in ACTION_TYPES:
            raise ValueError(f"command must be one of {ACTION_TYPES}, got {command!r}")
        self.command = command
        self.scale = float(rate_max_radps if command == "steering_rate" else angle_max_rad)
        """Physical command per unit of normalized action (rad/s or rad)."""
        self.last_action = 0.0
        """Clipped normalized action of the last :meth:`act` (0 before the first)."""
        self.previous_action = 0.0
        """Clipped normalized action of the :meth:`act` before the last one (0 before)."""
        self.last_command = 0.0
        """Physical command of the last :meth:`act` (rad/s or rad; 0 before the first)."""
        self.last_clipped = False
        """Whether the last action was outside ``[-1, 1]`` and clipped."""

    def space(self) -> spaces.Box:
        """``Box(-1, 1, (1,), float32)``."""
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    @property
    def vehicle_class(self) -> type[EgoVehicle]:
        """The ego vehicle class that executes the command."""
        return EgoVehicle

    @staticmethod
    def normalized(action: Any) -> tuple[float, bool]:
        """Validate and clip an action.

        :param action: shape ``(1,)`` or a scalar
        :return: ``(a, clipped)``: the action clipped to ``[-1, 1]`` (float) and whether it was outside
        :raises ValueError: not a real number (a string, a bool, a complex number), wrong shape, NaN or inf
        """
        raw = np.asarray(action)
        if raw.dtype.kind not in "fiu":
            raise ValueError(
                f"action must be a real number (a float array of shape (1,)), got {action!r} of dtype {raw.dtype}"
            )
        a = raw.astype(np.float64)
        if a.size != 1 or a.ndim > 1:
            raise ValueError(f"action must have shape (1,) (a single normalized steering command), got shape {a.shape}")
        value = float(a.reshape(-1)[0])
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value!r}")
        clipped = min(max(value, -1.0), 1.0)
        return clipped, clipped != value

    def act(self, action: Any) -> None:
        """Validate, clip and map ``action``; set the command of the controlled (ego) vehicle.

        :param action: shape ``(1,)`` or a scalar in ``[-1, 1]`` (clipped if outside)
        :raises ValueError: not a real number, wrong shape, NaN or inf (nothing is changed)
        """
        a, clipped = self.normalized(action)
        self.previous_action = self.last_action
        self.last_action = a
        self.last_clipped = clipped
        self.last_command = a * self.scale
        self.controlled_vehicle.command = self.last_command
