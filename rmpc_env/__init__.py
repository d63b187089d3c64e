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

__all__ = ["ENV_ID", "SteeringLimits", "VehicleParams"]

if ENV_ID not in registry:
    # no TimeLimit: the env truncates itself after its configured ``duration`` (a registered
    # max_episode_steps would cut any longer episode, or one at a higher policy_frequency)
    register(id=ENV_ID, entry_point=ENTRY_POINT, max_episode_steps=None)
