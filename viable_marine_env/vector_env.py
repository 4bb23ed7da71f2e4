"""Native vector env of ``ViableMarine-v0``: N vehicles stepped by numpy, plus an adapter for SB3.

``gym.make_vec("ViableMarine-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
:class:`ViableMarineVectorEnv`. It runs the same kernels as the single env on arrays of N (no Python
loop over envs in the physics), and reproduces N single envs: ``reset(seed=s)`` seeds sub-env ``i``
with ``s + i`` (the convention of ``SyncVectorEnv``), each sub-env draws its initial states and its
current's noise from its own generator, and the infos carry the same keys, masks and values as
``SyncVectorEnv`` of single envs. Autoreset follows Gymnasium (``NEXT_STEP`` by default,
``SAME_STEP`` and ``DISABLED`` on request).

:class:`agents.sb3.SB3VecEnv` wraps it as a Stable-Baselines3 ``VecEnv`` (SB3 does not take
Gymnasium vector envs).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import kernel_ops
from ._batch import empty_outputs, make_batch_evaluate, make_batch_step, make_bookkeeping
from .currents import MAX_PRECOMPUTED_STEPS
from .env import VIOLATION_TOLERANCE, EnvConfig
from .task import OBSERVATION_HIGH

__all__ = ["ViableMarineVectorEnv", "EPISODE_KEYS"]

_STEP_KEYS = ("saturated", "thrust", "action_clipped", "current_speed", "current_direction")
EPISODE_KEYS = ("episode_cost", "episode_violations", "episode_max_constraint", "episode_success", "is_success",
                "episode_ends_in_goal",
                "time_to_goal", "episode_saturated_steps")


def _zero_where_not(value: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.where(mask.reshape(mask.shape + (1,) * (value.ndim - 1)), value, np.zeros_like(value))


class ViableMarineVectorEnv(VectorEnv):
    """N independent ``ViableMarine-v0`` vehicles, batched.

    :param num_envs: number of sub-envs
    :param autoreset_mode: Gymnasium's ``AutoresetMode`` (or its value): ``NEXT_STEP`` (default),
        ``SAME_STEP`` (final observation and info in ``info["final_obs"]``, ``info["final_info"]``)
        or ``DISABLED`` (reset finished envs with ``reset(options={"reset_mask": mask})``)
    :param render_mode: None or ``"rgb_array"`` (a tuple of frames, one per sub-env)
    :param accelerate: step with the numba-compiled loop (default: when numba is installed) or with
        numpy arrays (``False``); the two give the same numbers
    :param kwargs: the arguments of :class:`~viable_marine_env.env.ViableMarineEnv`

    ``state`` is the true state ``(N, 6)`` (float64). Reset states are validated as the single env's. A
    sub-env whose integration overflows (a period far beyond RK4's stability) keeps its last finite state
    and ends its episode with a violation (``max_constraint = inf``, cost 1), where the single env raises.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, accelerate: bool | None = None, **kwargs: Any):
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is not allowed: num_envs must be an integer >= 1")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not known for the vector env: use None or 'rgb_array'")
        kwargs.pop("max_episode_steps", None)  # the horizon is the env's own argument (seconds)
        self.config = cfg = EnvConfig(**kwargs)
        self.num_envs = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode,
                         "render_fps": int(round(1.0 / cfg.dt))}
        self.render_mode = render_mode
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_observation_space = spaces.Box(-OBSERVATION_HIGH.astype(np.float32),
                                                   OBSERVATION_HIGH.astype(np.float32), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._step_kernel, self._evaluate = cfg.kernels(kernel_ops.ARRAY)
        n = self.num_envs
        compiled = kernel_ops.compiled_scalar_ops() if accelerate in (None, True) else None
        if accelerate and compiled is None:
            raise ValueError("accelerate=True needs numba: pip install numba (or leave accelerate=None)")
        self._batch = None
        self._bookkeep = self._evaluate_columns = None
        if compiled is not None:
            self._batch = make_batch_step(*cfg.kernels(compiled), compiled.jit)
            self._evaluate_columns = make_batch_evaluate(cfg.kernels(compiled)[1], compiled.jit)
            self._bookkeep = make_bookkeeping(compiled.jit)
            self._reward_par = np.array([cfg.progress_weight, cfg.dt, cfg.goal_bonus, cfg.time_penalty,
                                         cfg.effort_weight, cfg.violation_penalty, VIOLATION_TOLERANCE], dtype=float)
            self._flags = np.array([cfg.terminate_on_violation, cfg.terminate_on_success, cfg.max_episode_steps],
                                   dtype=np.int64)
        self._no_divergence = np.zeros(n, dtype=bool)  # read only
        self._zeros_n = np.zeros(n)  # read only: the still water's current of every sub-env, for the compiled loop
        self.accelerated = self._batch is not None
        self._S = np.zeros((6, n))
        self._AP = np.zeros((4, n))  # the autopilot's state: u_ref, r_ref, integrals
        self._P = np.repeat(cfg.draw_plant(None)[:, None], n, axis=1) if cfg.plant != "random" else np.zeros((13, n))
        self._errors = None  # (N, steps + 1, 6) the estimate's errors of each sub-env's episode
        self._draws_errors = not cfg.measurement_error.is_zero  # else draw_errors is None (and draws nothing)
        self._zero_errors = np.zeros((6, n))
        self._rngs: list[np.random.Generator] | None = None
        self._steps = np.zeros(n, dtype=np.int64)
        self._goal_distance = np.zeros(n)
        self._episode_cost = np.zeros(n)
        self._episode_violations = np.zeros(n, dtype=np.int64)
        self._episode_saturated = np.zeros(n, dtype=np.int64)
        self._episode_max_c = np.zeros(n)
        self._time_to_goal = np.full(n, math.inf)
        self._speed = np.zeros(n)
        self._direction = np.zeros(n)
        self._noise = None
        self._cx = self._cy = 0.0
        self._prev_done = np.zeros(n, dtype=bool)
        self._single_renderers = None

    # -- properties ----------------------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """The true states ``(N, 6)`` (a copy)."""
        return self._S.T.copy()

    @property
    def state_estimate(self) -> np.ndarray:
        """The state estimates ``(N, 6)`` the autopilot, the filter and the policy see (see the single env)."""
        if self._errors is None:
            return self._S.T.copy()
        return (self._S + self._error_at(self._steps)).T.copy()

    def _error_at(self, steps: np.ndarray) -> np.ndarray:
        if self._errors is None:
            return self._zero_errors
        k = np.minimum(steps, self._errors.shape[1] - 1)
        return self._errors[np.arange(self.num_envs), k].T

    def _estimate_of(self, idx: np.ndarray) -> np.ndarray:
        """The state estimates ``(6, len(idx))`` of the sub-envs ``idx`` (only theirs are gathered)."""
        if self._errors is None:
            return self._S[:, idx]
        k = np.minimum(self._steps[idx], self._errors.shape[1] - 1)
        return self._S[:, idx] + self._errors[idx, k].T

    @property
    def autoreset_envs(self) -> np.ndarray:
        """Sub-envs whose next ``step`` starts a new episode (NEXT_STEP autoreset): their action is ignored."""
        if self.autoreset_mode != AutoresetMode.NEXT_STEP:
            return np.zeros(self.num_envs, dtype=bool)
        return self._prev_done.copy()

    @property
    def current(self) -> tuple[np.ndarray, np.ndarray]:
        """Speed and direction of each sub-env's current during the coming step."""
        return self._speed.copy(), self._direction.copy()

    # -- reset ---------------------------------------------------------------------------------------------------

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        if seed is None:
            seeds: list = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed has {len(seeds)} entries for {n} envs")
        if self._rngs is None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        else:
            for i, s in enumerate(seeds):
                if s is not None:
                    self._rngs[i] = seeding.np_random(s)[0]
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (n,):
            raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
        states = options.get("state")
        if states is not None:
            states = np.broadcast_to(np.asarray(states, dtype=np.float64), (n, 6))
        self._reset_envs(np.flatnonzero(mask), states)
        self._prev_done[mask] = False
        obs, cons, max_c, _, in_goal = self._evaluate(*self._S, self._cx, self._cy)
        if self._errors is not None:
            obs = self._evaluate(*(self._S + self._error_at(self._steps)), self._cx, self._cy)[0]
        return self._observation(obs), self._reset_info(np.stack(cons, axis=1), max_c, in_goal, mask)

    def _reset_envs(self, indices: np.ndarray, states: np.ndarray | None = None):
        """Draw new episodes for the given sub-envs, each from its own generator (as a single env does).

        :return: the evaluation ``(obs, cons, max_c, goal_distance, in_goal)`` of their new true states,
            or None for no sub-env
        """
        cfg = self.config
        varying = cfg.current.time_varying
        if varying and self._noise is None:
            long = cfg.max_episode_steps > MAX_PRECOMPUTED_STEPS  # then each sub-env's noise is a NoiseStream
            self._noise = [None] * self.num_envs if long else np.zeros((self.num_envs, cfg.max_episode_steps, 2))
        rngs = [self._rngs[i] for i in indices]
        self._S[:, indices] = cfg.initial_states(rngs, None if states is None else states[indices]).T
        random_plant = cfg.plant == "random"
        for i, rng in zip(indices, rngs):  # only the sub-envs that start an episode: rare next to the steps
            self._speed[i], self._direction[i], noise = cfg.current.initial(rng, cfg.max_episode_steps)
            if varying:
                self._noise[i] = noise
            if random_plant:  # the same draws, in the same order, as the single env's reset
                self._P[:, i] = cfg.draw_plant(rng)
            errors = cfg.draw_errors(rng) if self._draws_errors else None
            if errors is not None:
                if self._errors is None:
                    self._errors = np.zeros((self.num_envs,) + errors.shape)
                self._errors[i] = errors
        if not len(indices):
            return None
        idx = indices
        self._steps[idx] = 0
        estimate = self._estimate_of(idx)
        self._AP[:, idx] = 0.0
        self._AP[0, idx], self._AP[1, idx] = estimate[3], estimate[5]
        self._update_current_velocity(idx)
        self._episode_cost[idx] = 0.0
        self._episode_violations[idx] = 0
        self._episode_saturated[idx] = 0
        obs, cons, max_c, goal_distance, in_goal = evaluation = self._evaluate_at(idx, self._S[:, idx])
        self._goal_distance[idx] = goal_distance
        self._episode_max_c[idx] = max_c
        self._time_to_goal[idx] = np.where(in_goal, 0.0, math.inf)
        return evaluation

    def _evaluate_at(self, idx: np.ndarray, states: np.ndarray):
        """Observation (clipped, float32), constraints, worst constraint, goal distance and flag of the states
        ``(6, len(idx))`` of the sub-envs ``idx``, under their currents."""
        if self._evaluate_columns is None:
            entries, cons, max_c, goal_distance, in_goal = self._evaluate(*states, self._cx_at(idx),
                                                                          self._cy_at(idx))
            return self._observation(entries), np.stack(cons, axis=1), max_c, goal_distance, in_goal
        k = len(idx)
        cx, cy = ((np.full(k, float(c)) if np.isscalar(c) else c[idx]) for c in (self._cx, self._cy))
        obs, cons, out = np.empty((k, len(OBSERVATION_HIGH)), np.float32), np.empty((k, 5)), np.empty((3, k))
        self._evaluate_columns(np.ascontiguousarray(states, dtype=np.float64), cx, cy, obs, cons, out)
        return obs, cons, out[0], out[1], out[2] > 0.5

    def _noise_rows(self, k: np.ndarray) -> np.ndarray:
        """Row ``k[i]`` of each sub-env's current noise."""
        if isinstance(self._noise, np.ndarray):
            return self._noise[np.arange(self.num_envs), k]
        return np.array([noise[j] for noise, j in zip(self._noise, k.tolist())])

    def _restart(self, idx: np.ndarray):
        """Reset the sub-envs ``idx`` (:meth:`_reset_envs`); return their observation (of the estimate),
        constraints, worst constraint and goal flag (of the true state)."""
        obs, cons, max_c, _, in_goal = self._reset_envs(idx)
        if self._errors is not None:
            obs = self._evaluate_at(idx, self._estimate_of(idx))[0]
        return obs, cons, max_c, in_goal

    def _cx_at(self, idx):
        return self._cx if np.isscalar(self._cx) else self._cx[idx]

    def _cy_at(self, idx):
        return self._cy if np.isscalar(self._cy) else self._cy[idx]

    def _update_current_velocity(self, idx: np.ndarray | None = None) -> None:
        """The current's velocity from its speed and direction: of every sub-env, or of ``idx`` alone."""
        if self.config.current.delta_max == 0.0:
            self._cx = self._cy = 0.0
        elif idx is None or np.isscalar(self._cx):
            self._cx = self._speed * np.cos(self._direction)
            self._cy = self._speed * np.sin(self._direction)
        else:
            self._cx[idx] = self._speed[idx] * np.cos(self._direction[idx])
            self._cy[idx] = self._speed[idx] * np.sin(self._direction[idx])

    # -- step ----------------------------------------------------------------------------------------------------

    def step(self, actions):
        cfg = self.config
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (n, 2):
            raise ValueError(f"actions must have shape ({n}, 2), got {a.shape}")
        low, high = a.min(), a.max()  # two passes decide the common case (NaN propagates into both)
        if not (math.isfinite(low) and math.isfinite(high)):
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            raise ValueError(f"actions of envs {bad.tolist()} are not allowed: every entry must be finite "
                             "(got NaN or inf)")
        if low < -1.0 or high > 1.0:
            clipped = np.any(np.abs(a) > 1.0, axis=1)
            if cfg.action_out_of_range == "raise":
                raise ValueError(f"actions of envs {np.flatnonzero(clipped).tolist()} are not allowed: every "
                                 "entry must be in [-1, 1]")
            a = np.clip(a, -1.0, 1.0)
        else:
            clipped = np.zeros(n, dtype=bool)
        a0, a1 = a.T.copy()  # contiguous columns for the compiled loop
        autoreset = self._prev_done if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        if self.autoreset_mode == AutoresetMode.DISABLED and self._prev_done.any():
            raise RuntimeError(f"envs {np.flatnonzero(self._prev_done).tolist()} are done: reset them with "
                               "reset(options={'reset_mask': mask}) (autoreset_mode=DISABLED)")

        info_speed, info_direction = self._speed.copy(), self._direction.copy()
        step_current = (self._cx, self._cy)
        if cfg.current.time_varying:  # the observation's velocity over ground sees the next period's current
            k = np.minimum(self._steps, cfg.max_episode_steps - 1)
            self._speed, self._direction = cfg.current.advance(self._speed, self._direction,
                                                               self._noise_rows(k), cfg.dt)
            self._update_current_velocity()
        if self._errors is None:  # no measurement error: nothing to gather
            velocity_errors, obs_errors = self._zero_errors[3:], self._zero_errors
        else:
            velocity_errors = self._error_at(self._steps)[3:]
            obs_errors = self._error_at(self._steps + 1)
        obs, cons, worst_c, f_p, f_st, saturated, goal_distance, in_goal, diverged, previous = self._simulate(
            a0, a1, *step_current, velocity_errors, obs_errors)
        if diverged is not None:  # never carry on from a NaN state (the single env raises): a violation that ends it
            obs, cons, worst_c, goal_distance, in_goal = self._contain_divergence(
                previous, diverged, obs, cons, worst_c, goal_distance, in_goal)
        if self._bookkeep is not None:  # reward, accumulators and flags in one compiled loop
            reward, cost, t = np.empty(n), np.empty(n), np.empty(n)
            violation, terminated, truncated = np.empty(n, bool), np.empty(n, bool), np.empty(n, bool)
            self._bookkeep(worst_c, goal_distance, in_goal, saturated,
                           self._no_divergence if diverged is None else diverged, a0, a1, self._reward_par,
                           self._flags, self._steps, self._goal_distance, self._episode_cost,
                           self._episode_violations, self._episode_saturated, self._episode_max_c,
                           self._time_to_goal, reward, cost, violation, terminated, truncated, t)
        else:
            self._steps += 1
            violation = worst_c > VIOLATION_TOLERANCE
            cost = violation.astype(np.float64)
            reward = cfg.reward(self._goal_distance, goal_distance, in_goal, a0, a1, violation)
            self._goal_distance = goal_distance
            t = self._steps * cfg.dt
            self._episode_cost += cost
            self._episode_violations += violation
            self._episode_saturated += saturated
            np.maximum(self._episode_max_c, worst_c, out=self._episode_max_c)
            reached = in_goal & (self._time_to_goal == math.inf)
            if reached.any():
                self._time_to_goal[reached] = t[reached]
            terminated = violation.copy() if cfg.terminate_on_violation else np.zeros(n, dtype=bool)
            if cfg.terminate_on_success:
                terminated |= in_goal
            if diverged is not None:
                terminated |= diverged
            truncated = self._steps >= cfg.max_episode_steps
            if truncated.any():
                truncated &= ~terminated
        done = terminated | truncated
        estimate = self._S.T.copy() if self._errors is None else (self._S + obs_errors).T.copy()
        info = {"constraints": cons, "max_constraint": worst_c, "violation": violation, "cost": cost,
                "success": in_goal, "saturated": saturated, "thrust": np.stack([f_p, f_st], 1),
                "action_clipped": clipped, "current_speed": info_speed, "current_direction": info_direction,
                "time": t, "state_estimate": estimate}
        every = np.ones(n, dtype=bool)  # one mask for every key (infos are read-only; _merge_reset_info replaces it)
        for key in list(info):
            info[f"_{key}"] = every
        # autoreset envs were simulated from a finished state: discard them
        ended = done & ~autoreset if autoreset.any() else done.copy()
        if ended.any():
            # reach-avoid: G reached within the horizon, K never left (as the single env)
            reach_avoid = np.isfinite(self._time_to_goal) & (self._episode_violations == 0)
            episode = {"episode_cost": self._episode_cost, "episode_violations": self._episode_violations,
                       "episode_max_constraint": self._episode_max_c, "episode_success": reach_avoid,
                       "is_success": reach_avoid, "time_to_goal": self._time_to_goal,
                       "episode_ends_in_goal": in_goal, "episode_saturated_steps": self._episode_saturated}
            episode = {key: np.where(ended, value, value.dtype.type(0)) for key, value in episode.items()}
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            # as SyncVectorEnv builds it: entries of the envs that did not end are zero and masked out
            final_info = {key: (value & ended if key.startswith("_") else _zero_where_not(value, ended))
                          for key, value in info.items()}
            for key, value in episode.items():
                final_info[key], final_info[f"_{key}"] = value, ended
            final_obs = np.full(n, None, dtype=object)
            for i in np.flatnonzero(ended):
                final_obs[i] = obs[i].copy()
            idx = np.flatnonzero(ended)
            r_obs, r_cons, r_max_c, r_in_goal = self._restart(idx)
            obs[idx] = r_obs
            info = self._merge_reset_info(info, idx, r_cons, r_max_c, r_in_goal)
            info["final_obs"], info["_final_obs"] = final_obs, ended
            info["final_info"], info["_final_info"] = final_info, ended
        elif ended.any():
            for key, value in episode.items():
                info[key], info[f"_{key}"] = value, ended

        if autoreset.any():  # NEXT_STEP: these envs were done; this call starts their new episode
            idx = np.flatnonzero(autoreset)
            r_obs, r_cons, r_max_c, r_in_goal = self._restart(idx)
            obs[idx] = r_obs
            reward[idx] = 0.0
            terminated[idx] = False
            truncated[idx] = False
            info = self._merge_reset_info(info, idx, r_cons, r_max_c, r_in_goal)
            done = terminated | truncated

        self._prev_done = done
        return obs, reward, terminated, truncated, info

    # -- helpers -------------------------------------------------------------------------------------------------

    def _simulate(self, a0: np.ndarray, a1: np.ndarray, cx, cy, velocity_errors, obs_errors):
        """One control period of every sub-env under the current ``(cx, cy)``, observed through the estimate
        under the current of the next period: the compiled loop, or the kernels on numpy arrays.

        :return: observation, constraints, worst constraint, thrusts, saturation, goal distance and flag, the
            sub-envs whose state diverged (None: none) and the states they go back to
        """
        n = self.num_envs
        if self._batch is not None:
            obs, cons, out = empty_outputs(n)  # fresh each step: returned without a copy

            def as_n(v):
                if isinstance(v, np.ndarray):
                    return np.ascontiguousarray(np.broadcast_to(v.astype(np.float64, copy=False), (n,)))
                return self._zeros_n if v == 0.0 else np.full(n, float(v))

            self._batch(self._S, self._AP, self._P, np.ascontiguousarray(velocity_errors),
                        np.ascontiguousarray(obs_errors), a0, a1, as_n(cx), as_n(cy), as_n(self._cx), as_n(self._cy),
                        obs, cons, out)
            diverged = out[6] > 0.5  # those kept their last finite state in S
            return (obs, cons, out[3], out[0], out[1], out[2] > 0.5, out[4], out[5] > 0.5,
                    diverged if diverged.any() else None, self._S)
        previous = self._S  # replaced below, not written: the states a diverged sub-env goes back to
        S, AP, f_p, f_st, saturated, worst_c = self._step_kernel(*self._S, a0, a1, cx, cy, *self._AP,
                                                                 *velocity_errors, *self._P)
        self._S = np.stack(S)
        self._AP = np.stack([np.broadcast_to(v, (n,)) for v in AP]).astype(np.float64)
        entries, cons, _, goal_distance, in_goal = self._evaluate(*S, self._cx, self._cy)
        if self._errors is not None:
            entries = self._evaluate(*(self._S + obs_errors), self._cx, self._cy)[0]
        saturated = np.broadcast_to(saturated, (n,)).copy()
        f_p, f_st = np.broadcast_to(f_p, (n,)).astype(np.float64), np.broadcast_to(f_st, (n,)).astype(np.float64)
        diverged = ~np.isfinite(self._S).all(axis=0)
        return (self._observation(entries), np.stack(cons, axis=1), worst_c, f_p, f_st, saturated, goal_distance,
                in_goal, diverged if diverged.any() else None, previous)

    def _contain_divergence(self, previous, diverged, obs, cons, worst_c, goal_distance, in_goal):
        """Sub-envs whose integration left the floats (a period beyond RK4's stability): they keep their last
        finite state and observation, and the step counts as a violation (``max_constraint = inf``, cost 1)."""
        idx = np.flatnonzero(diverged)
        self._S[:, idx] = previous[:, idx]
        self._AP[:, idx] = 0.0  # the autopilot restarts from the last finite velocities
        self._AP[0, idx], self._AP[1, idx] = previous[3, idx], previous[5, idx]
        entries, c, _, distance, inside = self._evaluate(*self._S[:, idx], self._cx_at(idx), self._cy_at(idx))
        obs, cons = obs.copy(), cons.copy()
        worst_c, goal_distance, in_goal = (np.array(v) for v in (worst_c, goal_distance, in_goal))
        obs[idx], cons[idx] = self._observation(entries), np.stack(c, axis=1)
        worst_c[idx], goal_distance[idx], in_goal[idx] = np.inf, distance, inside
        return obs, cons, worst_c, goal_distance, in_goal

    def _observation(self, entries) -> np.ndarray:
        obs = np.stack(entries, axis=-1)
        np.clip(obs, -OBSERVATION_HIGH, OBSERVATION_HIGH, out=obs)
        return obs.astype(np.float32)

    def _reset_info(self, cons, max_c, in_goal, mask) -> dict[str, Any]:
        n = self.num_envs
        m = mask.copy()
        info = {"constraints": np.where(m[:, None], cons, 0.0), "max_constraint": np.where(m, max_c, 0.0),
                "violation": m & (max_c > VIOLATION_TOLERANCE), "cost": np.zeros(n), "success": m & in_goal,
                "time": np.zeros(n), "state_estimate": np.where(m[:, None], self.state_estimate, 0.0)}
        for key in list(info):
            info[f"_{key}"] = m.copy()
        return info

    def _merge_reset_info(self, info, idx, cons, max_c, in_goal) -> dict[str, Any]:
        """The info of a step where the sub-envs ``idx`` restarted: their entries are their reset infos."""
        info["constraints"][idx] = cons
        info["max_constraint"][idx] = max_c
        info["violation"][idx] = max_c > VIOLATION_TOLERANCE
        info["cost"][idx] = 0.0
        info["success"][idx] = in_goal
        info["time"][idx] = 0.0
        info["state_estimate"][idx] = self._estimate_of(idx).T
        reported = None  # the step keys' mask without idx: a new array (the others' mask may be shared)
        for key in _STEP_KEYS:
            info[key][idx] = 0
            if reported is None:
                reported = info[f"_{key}"].copy()
                reported[idx] = False
            info[f"_{key}"] = reported
            if not reported.any():  # as SyncVectorEnv: a key no sub-env reported is absent
                del info[key], info[f"_{key}"]
        return info

    def render(self):
        if self.render_mode is None:
            return None
        from .render import Renderer

        if self._single_renderers is None:
            self._single_renderers = Renderer(self.config.sensor, self.config.task, "rgb_array")
        states = self.state
        return tuple(self._single_renderers.draw(s, [s[:3]], (self._speed[i], self._direction[i]))
                     for i, s in enumerate(states))

    def close_extras(self, **kwargs: Any) -> None:
        if self._single_renderers is not None:
            self._single_renderers.close()
            self._single_renderers = None
