"""viable_marine_env: an underactuated marine vehicle under sensing constraints, as a Gymnasium env.

Importing the package registers ``ViableMarine-v0`` (single env and native vector env)::

    import gymnasium as gym
    import viable_marine_env
    env = gym.make("ViableMarine-v0")
    envs = gym.make_vec("ViableMarine-v0", num_envs=1024, vectorization_mode="vector_entry_point")
"""

from gymnasium.envs.registration import register, registry

from .env import ViableMarineEnv
from .params import SensorParams, TaskParams, VehicleParams, ultimate_bound
from .scenarios import SCENARIOS
from .uncertainty import MeasurementError, ModelUncertainty
from .vector_env import ViableMarineVectorEnv

__all__ = ["ViableMarineEnv", "ViableMarineVectorEnv", "VehicleParams", "SensorParams", "TaskParams",
           "ultimate_bound", "SCENARIOS", "ModelUncertainty", "MeasurementError"]
__version__ = "0.1.0"

if "ViableMarine-v0" not in registry:
    register(
        id="ViableMarine-v0",
        entry_point="viable_marine_env.env:ViableMarineEnv",
        vector_entry_point="viable_marine_env.vector_env:ViableMarineVectorEnv",
    )
