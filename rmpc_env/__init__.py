"""rmpc-env: emergency lane changes on slippery roads, as a Gymnasium environment."""

from rmpc_env.limits import SteeringLimits
from rmpc_env.model import VehicleParams

__all__ = ["SteeringLimits", "VehicleParams"]
