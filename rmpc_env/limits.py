"""Steering actuator limits shared by the environment and the controllers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SteeringLimits"]


@dataclass(frozen=True)
class SteeringLimits:
    """Physical limits of the front steering actuator.

    :param angle_max_rad: largest front road-wheel angle magnitude (rad)
    :param rate_max_radps: largest steering-rate magnitude (rad/s)
    """

    angle_max_rad: float = 0.30
    rate_max_radps: float = 0.60

    def __post_init__(self) -> None:
        for name in ("angle_max_rad", "rate_max_radps"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"SteeringLimits.{name} must be finite and > 0, got {value!r}")

    def increment_max(self, Ts: float) -> float:
        """Largest steering-angle change in one control period ``Ts`` (rad)."""
        return self.rate_max_radps * float(Ts)
