"""rmpc-env: emergency lane changes on slippery roads, as a Gymnasium environment.

Importing the package registers ``RmpcLaneChange-v0``::

    import gymnasium as gym
    import rmpc_env  # noqa: F401
    env = gym.make("RmpcLaneChange-v0", config={"scenario": "aggressive", "road_mu": 0.3})

``gym.make("rmpc_env:RmpcLaneChange-v0")`` works without the explicit import.
"""

from gymnasium.envs.registration import register, registry

from rmpc_env.limits import SteeringLimits
from rmpc_env.model import VehicleParams
from rmpc_env.spec import ENTRY_POINT, ENV_ID

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "SteeringLimits", "VehicleParams"]

MAX_EPISODE_STEPS = 300
"""Default ``duration`` (15 s) times ``policy_frequency`` (20 Hz)."""

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS)
