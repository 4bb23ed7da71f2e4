"""Gymnasium wrappers that filter every action of ``ViableMarine-v0`` (single and native vector env).

The wrapper overrides ``step`` (an ``ActionWrapper`` does not see the state the filter needs): it
reads the state estimate (``env.unwrapped.state_estimate``: the true state plus the env's declared
measurement error; never the true state itself), turns the normalised action into the commanded ``(u_r, r)``, filters it,
steps the env with the safe action, and adds the filter's diagnostics as ``info["safety_filter"]``.

**Which action the learner sees.** The wrapper's ``step`` receives the policy's own (nominal) action
and passes the filtered one to the env inside: from the learner's side the filter is part of the
environment, and its transitions are ``(obs, nominal action, reward, next obs)``. The applied action is in
``info["safety_filter"]["action_applied"]`` (normalised); ``agents.train --learn-from applied`` puts it
in an off-policy replay buffer instead. ``correction_penalty`` subtracts
``penalty * correction^2`` (normalised units) from the reward, to teach the policy to need the filter less.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorWrapper

__all__ = ["SafetyFilterWrapper", "VectorSafetyFilterWrapper"]


class _Filtering:
    """What both wrappers share: the filter, the penalty, and the action <-> command scale."""

    def _setup(self, env, safety_filter, correction_penalty: float) -> None:
        if not correction_penalty >= 0:
            raise ValueError(f"correction_penalty={correction_penalty!r} is not allowed: it must be >= 0")
        cfg = env.unwrapped.config
        if cfg.action_type != "velocity":
            raise ValueError("a safety filter wrapper needs action_type='velocity' (the filter acts on commanded "
                             "velocities)")
        self.safety_filter = safety_filter
        self.correction_penalty = float(correction_penalty)
        self._scale = np.array([cfg.u_max, cfg.r_max])

    def _filter(self, state, actions, shape):
        """The filtered actions (normalised, the env's float32) and the filter's diagnostics."""
        commands = np.asarray(actions, dtype=np.float64).reshape(shape) * self._scale
        safe, finfo = self.safety_filter.filter(state, commands)
        applied = safe / self._scale
        # np.clip's Python layer costs more than the two ufuncs on a few values (the same result)
        applied = np.minimum(np.maximum(applied, -1.0, out=applied), 1.0, out=applied).astype(np.float32)
        finfo["action_applied"] = applied
        return applied, finfo


class SafetyFilterWrapper(_Filtering, gym.Wrapper):
    """Filter every action of a ``ViableMarine-v0`` env.

    :param env: the env (``action_type="velocity"``)
    :param safety_filter: a :class:`~safety_filter.QPSafetyFilter`, :class:`~safety_filter.SwitchingFilter`
        or any object with ``filter(state, command) -> (command, info)``
    :param correction_penalty: reward penalty per squared correction (normalised units), >= 0
    """

    def __init__(self, env: gym.Env, safety_filter, correction_penalty: float = 0.0):
        super().__init__(env)
        self._setup(env, safety_filter, correction_penalty)

    def step(self, action):
        applied, finfo = self._filter(self.env.unwrapped.state_estimate, action, (2,))
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info["safety_filter"] = finfo
        if self.correction_penalty:
            reward = reward - self.correction_penalty * float(finfo["correction"]) ** 2
        return obs, reward, terminated, truncated, info


class VectorSafetyFilterWrapper(_Filtering, VectorWrapper):
    """Filter every action of the native vector env, batched (one filter call per step).

    :param env: a :class:`~viable_marine_env.ViableMarineVectorEnv` (``action_type="velocity"``)
    :param safety_filter: a batched filter (both filters of this package are)
    :param correction_penalty: reward penalty per squared correction (normalised units), >= 0
    """

    def __init__(self, env, safety_filter, correction_penalty: float = 0.0):
        super().__init__(env)
        self._setup(env, safety_filter, correction_penalty)
        self._keys: tuple = ()
        self._mask_keys: tuple = ()

    def step(self, actions):
        n = self.num_envs
        base = self.env.unwrapped
        restarting = base.autoreset_envs  # these sub-envs start an episode: their action is ignored
        applied, finfo = self._filter(base.state_estimate, actions, (n, 2))
        obs, reward, terminated, truncated, info = self.env.step(applied)
        if self.correction_penalty:
            reward = reward - self.correction_penalty * np.where(restarting, 0.0, finfo["correction"]) ** 2
        if not restarting.all():  # as SyncVectorEnv of SafetyFilterWrapper envs: masked per sub-env
            mask = ~restarting
            keys = tuple(finfo)
            if keys != self._keys:  # the mask keys' names, made once per set of keys
                self._keys, self._mask_keys = keys, tuple(f"_{k}" for k in keys)
            # one mask array shared by every key's "_key" (read-only by convention, as the infos are)
            info["safety_filter"] = {**finfo, **dict.fromkeys(self._mask_keys, mask)}
            info["_safety_filter"] = mask
        return obs, reward, terminated, truncated, info

    def __getattr__(self, name: str) -> Any:  # e.g. .state, .config of the base env
        return getattr(self.env, name)
