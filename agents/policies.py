"""Simple reference policies with SB3's ``predict`` signature: random, adversarial, constant.

They stress a safety filter (docs/campaigns.md): the adversary always pushes toward the nearest boundary of K.
"""

from __future__ import annotations

import numpy as np

from viable_marine_env.params import SensorParams
from viable_marine_env.task import decode_observation
from viable_marine_env.viability import viability_constraints, viability_jacobian

__all__ = ["RandomPolicy", "AdversarialPolicy"]


class RandomPolicy:
    """Uniform random actions in [-1, 1]^2, seeded; ``hold`` steps each.

    :param seed: the generator's seed
    :param hold: number of steps each random action is held (1: a new one every step)
    """

    def __init__(self, seed: int = 0, hold: int = 1):
        self.rng = np.random.default_rng(seed)
        self.hold = max(1, int(hold))
        self._count = 0
        self._action = None

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.atleast_2d(observation)
        if self._action is None or self._action.shape[0] != len(obs) or self._count % self.hold == 0:
            self._action = self.rng.uniform(-1.0, 1.0, (len(obs), 2)).astype(np.float32)
        self._count += 1
        return (self._action[0] if np.ndim(observation) == 1 else self._action.copy()), state


class AdversarialPolicy:
    """Full command toward the nearest boundary: maximise ``grad c_j* . eta_dot`` over the command box,
    ``j*`` the constraint with the largest value (the domain included).

    :param sensor: the sensor that defines K
    """

    def __init__(self, sensor: SensorParams = SensorParams()):
        self.sensor = sensor

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        o = decode_observation(np.atleast_2d(observation))
        eta = np.stack([o["x"], o["y"], o["psi"]], axis=-1)
        c = viability_constraints(eta, self.sensor)
        G = viability_jacobian(eta, self.sensor)
        j = np.argmax(c, axis=1)
        g = G[np.arange(len(eta)), j]
        g_u = g[:, 0] * np.cos(eta[:, 2]) + g[:, 1] * np.sin(eta[:, 2])  # effect of surge on c_j*
        action = np.stack([np.where(g_u >= 0, 1.0, -1.0), np.where(g[:, 2] >= 0, 1.0, -1.0)], axis=-1)
        action = action.astype(np.float32)
        return (action[0] if np.ndim(observation) == 1 else action), state

