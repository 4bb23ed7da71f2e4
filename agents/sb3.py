"""Stable-Baselines3 adapter of the native vector env (needs ``stable-baselines3``; the env does not)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from viable_marine_env.vector_env import EPISODE_KEYS, ViableMarineVectorEnv

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """Stable-Baselines3 ``VecEnv`` over a Gymnasium vector env of ``ViableMarine-v0`` (SAME_STEP autoreset).

    SB3 does not accept a Gymnasium ``VectorEnv``; this speaks SB3's protocol over the native vector
    env (or a vector wrapper of it, e.g. :class:`safety_filter.VectorSafetyFilterWrapper`): a finished
    sub-env's last observation is in ``infos[i]["terminal_observation"]``,
    ``infos[i]["TimeLimit.truncated"]`` tells a horizon cut from a termination, and a finished
    episode's info carries ``is_success`` and the episode totals (``episode_cost``,
    ``episode_violations``, ...) for ``VecMonitor(info_keywords=...)``. Every step's info has the
    safety ``cost`` and, behind a filter, ``intervened`` and ``action_applied``.

    :param venv: a vector env with ``autoreset_mode=SAME_STEP``; or an int, the number of sub-envs of a
        new :class:`ViableMarineVectorEnv` built with ``kwargs``
    :param kwargs: the arguments of :class:`~viable_marine_env.env.ViableMarineEnv` (with an int ``venv``)
    """

    def __init__(self, venv=1, **kwargs: Any):
        if isinstance(venv, (int, np.integer)):
            venv = ViableMarineVectorEnv(int(venv), autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        elif kwargs:
            raise ValueError("pass env arguments only with a number of envs, not with a built vector env")
        if venv.unwrapped.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError("SB3VecEnv needs a vector env with autoreset_mode=SAME_STEP (SB3 resets at done)")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self):
        seed = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.venv.reset(seed=seed, options=self._options[0] if self._options else None)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{"cost": c} for c in info["cost"].tolist()]
        flt = info.get("safety_filter")
        if flt is not None:
            for entry, intervened, applied in zip(infos, flt["intervened"].tolist(), flt["action_applied"]):
                entry["intervened"] = intervened
                entry["action_applied"] = applied
        if done.any():
            final = info["final_info"]
            for i in np.flatnonzero(done):
                entry = infos[i]
                entry["terminal_observation"] = info["final_obs"][i]
                entry["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                entry["is_success"] = bool(final["episode_success"][i])
                entry["cost"] = float(final["cost"][i])  # the last step's, not the new episode's reset info (0)
                for key in EPISODE_KEYS:
                    entry[key] = final[key][i].item()
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    # The sub-envs are one batched env: an attribute is either per sub-env (an array whose first axis has
    # num_envs entries, e.g. ``state``) or shared by all; a method acts on the whole batch.

    def _per_env(self, value: Any, indices: list[int]) -> list[Any]:
        if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == self.num_envs:
            return [value[i] for i in indices]
        return [value for _ in indices]

    def _whole_batch(self, what: str, indices) -> list[int]:
        idx = list(self._get_indices(indices))
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError(f"{what} with indices={indices!r} is not possible: the native vector env's sub-envs "
                             "are one batch, it would act on all of them; pass indices=None")
        return idx

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute of each sub-env in ``indices``: an array attribute with one entry per sub-env is split,
        any other value is shared."""
        return self._per_env(getattr(self.venv.unwrapped, attr_name), list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set an attribute of the whole batch (``indices`` must cover every sub-env, else ``ValueError``)."""
        self._whole_batch(f"set_attr({attr_name!r})", indices)
        setattr(self.venv.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Call a method of the batch once; an array result with one entry per sub-env is split (``indices``
        must cover every sub-env, else ``ValueError``)."""
        idx = self._whole_batch(f"env_method({method_name!r})", indices)
        result = getattr(self.venv.unwrapped, method_name)(*method_args, **method_kwargs)
        return self._per_env(result, idx)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return [None] * self.num_envs
