"""Native vector env of ``ViableMarine-v0``: N vehicles stepped by one compiled loop.

``gym.make_vec("ViableMarine-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
:class:`ViableMarineVectorEnv`. It runs the same scalar kernels as the single env in a loop over the N
vehicles compiled by numba (:mod:`viable_marine_env._batch`: no Python per env in a step), and
reproduces N single envs: ``reset(seed=s)`` seeds sub-env ``i``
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
from ._batch import (A_TIME_TO_GOAL, B_SUCCESS, B_VIOLATION, BAD_ACTION, F_COST, F_MAX_C, F_TIME, N_STEPS,
                     make_restart, make_vector_step)
from .currents import MAX_PRECOMPUTED_STEPS, ConstantCurrent, NoCurrent
from .env import VIOLATION_TOLERANCE, EnvConfig
from .task import OBSERVATION_HIGH
from .viability import NUM_CONSTRAINTS, RESET_CANDIDATES, first_viable_kernel, sampling_box

__all__ = ["ViableMarineVectorEnv", "EPISODE_KEYS"]

_STEP_KEYS = ("saturated", "thrust", "action_clipped", "current_speed", "current_direction")
EPISODE_KEYS = ("episode_cost", "episode_violations", "episode_max_constraint", "episode_success", "is_success",
                "episode_ends_in_goal",
                "time_to_goal", "episode_saturated_steps")


def _zero_where_not(value: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.where(mask if value.ndim == 1 else mask[:, None], value, value.dtype.type(0))


class ViableMarineVectorEnv(VectorEnv):
    """N independent ``ViableMarine-v0`` vehicles, batched.

    :param num_envs: number of sub-envs
    :param autoreset_mode: Gymnasium's ``AutoresetMode`` (or its value): ``NEXT_STEP`` (default),
        ``SAME_STEP`` (final observation and info in ``info["final_obs"]``, ``info["final_info"]``)
        or ``DISABLED`` (reset finished envs with ``reset(options={"reset_mask": mask})``)
    :param render_mode: None or ``"rgb_array"`` (a tuple of frames, one per sub-env)
    :param kwargs: the arguments of :class:`~viable_marine_env.env.ViableMarineEnv`

    ``state`` is the true state ``(N, 6)`` (float64). Reset states are validated as the single env's. A
    sub-env whose integration overflows (a period far beyond RK4's stability) keeps its last finite state
    and ends its episode with a violation (``max_constraint = inf``, cost 1), where the single env raises.
    A step is two compiled loops (:mod:`viable_marine_env._batch`): the physics with its bookkeeping and
    infos for every sub-env, then the restart of the sub-envs whose episode begins.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, **kwargs: Any):
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is not allowed: num_envs must be an integer >= 1")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not known for the vector env: use None or 'rgb_array'")
        kwargs.pop("max_episode_steps", None)  # the horizon is the env's own argument (seconds)
        self.config = cfg = EnvConfig(**kwargs)
        self.num_envs = n = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode,
                         "render_fps": int(round(1.0 / cfg.dt))}
        self.render_mode = render_mode
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.single_observation_space = spaces.Box(-OBSERVATION_HIGH.astype(np.float32),
                                                   OBSERVATION_HIGH.astype(np.float32), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        ops = kernel_ops.best_scalar_ops()  # numba; plain Python with VIABLE_MARINE_JIT=0 (same loops)
        step_kernel, evaluate, evaluate_observed = cfg.kernels(ops)
        self._kernel = make_vector_step(step_kernel, evaluate, evaluate_observed, ops.jit)
        self._restart = make_restart(evaluate, evaluate_observed, first_viable_kernel(cfg.sensor), ops.jit)
        self._par = np.array([cfg.progress_weight, cfg.dt, cfg.goal_bonus, cfg.time_penalty, cfg.effort_weight,
                              cfg.violation_penalty, VIOLATION_TOLERANCE], dtype=np.float64)
        self._flags = np.array([cfg.terminate_on_violation, cfg.terminate_on_success, cfg.max_episode_steps,
                                cfg.action_out_of_range == "raise"], dtype=np.int64)
        # the sub-envs' state, one column each (layout: viable_marine_env._batch)
        self._S = np.zeros((6, n))
        self._AP = np.zeros((4, n))  # the autopilot's state: u_ref, r_ref, integrals
        self._P = np.repeat(cfg.draw_plant(None)[:, None], n, axis=1) if cfg.plant != "random" else np.zeros((13, n))
        self._E = np.zeros((n, 1, 6))  # the estimate's errors: (N, steps + 1, 6) once an episode draws them
        self._draws_errors = not cfg.measurement_error.is_zero  # else draw_errors is None (and draws nothing)
        self._draws_plant = cfg.plant == "random"
        # a current that draws nothing at reset: every episode starts with the same speed and direction
        fixed = cfg.current.initial(None, 1)[:2] if type(cfg.current) in (NoCurrent, ConstantCurrent) else None
        self._fixed_current = np.array(fixed if fixed is not None else (0.0, 0.0), dtype=np.float64)
        # the common case: a new episode draws its initial pose only, tested in the restart loop itself
        self._draws_pose_only = (fixed is not None and cfg.scenario is None and not self._draws_plant
                                 and not self._draws_errors)
        low, high = sampling_box(cfg.sensor, cfg.initial_margin, cfg.initial_y_max)
        self._box = (low, high - low, cfg.initial_margin)  # the box and its span as Generator.uniform draws
        self._no_draws, self._no_found = np.zeros((0, RESET_CANDIDATES, 3)), np.zeros(0, dtype=bool)  # read only
        self._ACC = np.zeros((4, n))
        self._ACC[A_TIME_TO_GOAL] = math.inf
        self._CNT = np.zeros((3, n), dtype=np.int64)
        self._C = np.zeros((2, n))  # the current's velocity (cx, cy) during the coming step
        self._SD = np.zeros((2, n))  # its speed and direction
        self._rngs: list[np.random.Generator] | None = None
        self._noise = None
        self._prev_done = np.zeros(n, dtype=bool)
        self._no_restart = np.zeros(n, dtype=bool)  # read only
        self._single_renderers = None

    # -- properties ----------------------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """The true states ``(N, 6)`` (a copy)."""
        return self._S.T.copy()

    @property
    def state_estimate(self) -> np.ndarray:
        """The state estimates ``(N, 6)`` the autopilot, the filter and the policy see (see the single env)."""
        if self._E.shape[1] == 1:
            return self._S.T.copy()
        k = np.minimum(self._CNT[N_STEPS], self._E.shape[1] - 1)
        return self._S.T + self._E[np.arange(self.num_envs), k]

    @property
    def autoreset_envs(self) -> np.ndarray:
        """Sub-envs whose next ``step`` starts a new episode (NEXT_STEP autoreset): their action is ignored."""
        if self.autoreset_mode != AutoresetMode.NEXT_STEP:
            return np.zeros(self.num_envs, dtype=bool)
        return self._prev_done.copy()

    @property
    def current(self) -> tuple[np.ndarray, np.ndarray]:
        """Speed and direction of each sub-env's current during the coming step."""
        return self._SD[0].copy(), self._SD[1].copy()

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
        outputs = self._outputs()
        obs, cons, thrust, estimate, F, B, _ = outputs
        self._begin(np.flatnonzero(mask), outputs, states)
        rest = np.flatnonzero(~mask)
        if len(rest):  # the others' current observation; their infos are masked out
            self._begin(rest, outputs, new_episode=False)
        self._prev_done[mask] = False
        info = {"constraints": cons, "max_constraint": F[F_MAX_C], "violation": B[B_VIOLATION], "cost": F[F_COST],
                "success": B[B_SUCCESS], "time": F[F_TIME], "state_estimate": estimate}  # the reset's keys
        mask = mask.copy()  # one mask for every key (infos are read-only)
        for key, value in list(info.items()):
            value[rest] = 0
            info[f"_{key}"] = mask
        return obs, info

    def _begin(self, idx: np.ndarray, outputs: tuple, states: np.ndarray | None = None,
               new_episode: bool = True) -> None:
        """Start the episodes of the sub-envs ``idx`` (``new_episode``) and write their reset rows into
        ``outputs`` (:meth:`_outputs`): one compiled call (:func:`~viable_marine_env._batch.make_restart`)."""
        obs, cons, thrust, estimate, F, B, _ = outputs
        low, span, margin = self._box
        general = not (new_episode and self._draws_pose_only and states is None)
        if general and new_episode:
            self._start_episodes(idx, states)  # may replace self._E
        tail = (self._S, self._AP, self._E, self._ACC, self._CNT, self._C, self._SD, VIOLATION_TOLERANCE, obs, cons,
                thrust, estimate, F, B)
        if general:
            self._restart(idx, self._no_draws, low, span, margin, self._fixed_current, self._no_found,
                          new_episode, *tail)
            return
        rngs = self._rngs
        for _ in range(10_000):  # each sub-env draws candidates from its own generator until one is in K
            draws = np.empty((len(idx), RESET_CANDIDATES, 3))
            for row, i in enumerate(idx.tolist()):
                rngs[i].random(out=draws[row])
            found = np.empty(len(idx), dtype=bool)
            if not self._restart(idx, draws, low, span, margin, self._fixed_current, found, True, *tail):
                return
            idx = idx[~found]
        raise ValueError(f"initial_margin={margin!r} is not allowed: no state of K keeps every c_j <= -margin")

    def _start_episodes(self, idx: np.ndarray, states: np.ndarray | None = None) -> None:
        """Draw the new episodes of the sub-envs ``idx``, each from its own generator in the single env's order:
        the initial state, the current, the plant, the estimate's errors (the general case of :meth:`_begin`)."""
        if not len(idx):
            return
        cfg = self.config
        rngs = [self._rngs[i] for i in idx.tolist()]
        self._S[:, idx] = cfg.initial_states(rngs, None if states is None else states[idx]).T
        varying = cfg.current.time_varying
        if varying and self._noise is None:
            long = cfg.max_episode_steps > MAX_PRECOMPUTED_STEPS  # then each sub-env's noise is a NoiseStream
            self._noise = [None] * self.num_envs if long else np.zeros((self.num_envs, cfg.max_episode_steps, 2))
        for i, rng in zip(idx.tolist(), rngs):  # only the sub-envs that start an episode: rare next to the steps
            self._SD[0, i], self._SD[1, i], noise = cfg.current.initial(rng, cfg.max_episode_steps)
            if varying:
                self._noise[i] = noise
            if self._draws_plant:  # the same draws, in the same order, as the single env's reset
                self._P[:, i] = cfg.draw_plant(rng)
            if self._draws_errors:
                errors = cfg.draw_errors(rng)
                if self._E.shape[1] == 1:
                    self._E = np.zeros((self.num_envs,) + errors.shape)
                self._E[i] = errors

    def _outputs(self) -> tuple[np.ndarray, ...]:
        """Fresh ``obs, cons, thrust, estimate, F, B, I`` of one call (returned to the caller: nothing reused)."""
        n = self.num_envs
        return (np.empty((n, len(OBSERVATION_HIGH)), np.float32), np.empty((n, NUM_CONSTRAINTS)), np.empty((n, 2)),
                np.empty((n, 6)), np.empty((9, n)), np.empty((9, n), dtype=bool), np.empty((2, n), dtype=np.int64))

    def _noise_rows(self, k: np.ndarray) -> np.ndarray:
        """Row ``k[i]`` of each sub-env's current noise."""
        if isinstance(self._noise, np.ndarray):
            return self._noise[np.arange(self.num_envs), k]
        return np.array([noise[j] for noise, j in zip(self._noise, k.tolist())])

    # -- step ----------------------------------------------------------------------------------------------------

    def step(self, actions):
        cfg = self.config
        n = self.num_envs
        a = np.ascontiguousarray(actions, dtype=np.float64)
        if a.shape != (n, 2):
            raise ValueError(f"actions must have shape ({n}, 2), got {a.shape}")
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        if self.autoreset_mode == AutoresetMode.DISABLED and self._prev_done.any():
            raise RuntimeError(f"envs {np.flatnonzero(self._prev_done).tolist()} are done: reset them with "
                               "reset(options={'reset_mask': mask}) (autoreset_mode=DISABLED)")
        restart = self._prev_done if next_step else self._no_restart  # NEXT_STEP: these start their new episode
        sd_step, c_step = self._SD, self._C
        if cfg.current.time_varying:  # the observation's velocity over ground sees the next period's current
            k = np.minimum(self._CNT[N_STEPS], cfg.max_episode_steps - 1)
            speed, direction = cfg.current.advance(sd_step[0], sd_step[1], self._noise_rows(k), cfg.dt)
            self._SD = np.stack([speed, direction])  # new arrays: the step's stay in sd_step, c_step
            self._C = np.stack([speed * np.cos(direction), speed * np.sin(direction)])
        obs, cons, thrust, estimate, F, B, I = self._outputs()
        ended_count = self._kernel(a, restart, self._S, self._AP, self._P, self._E, self._ACC, self._CNT, c_step,
                                   self._C, sd_step, self._par, self._flags, obs, cons, thrust, estimate, F, B, I)
        if ended_count < 0:  # nothing was written
            self._SD, self._C = sd_step, c_step
            self._refuse(a, ended_count)
        every = np.ones(n, dtype=bool)  # one mask for every key every sub-env reports (infos are read-only)
        # the rows of the outputs (one unpacking each: the order of the F_*, B_*, I_* rows of _batch)
        reward, max_c, cost, t, speed, direction, ep_cost, ep_max_c, time_to_goal = F
        terminated, truncated, violation, success, saturated, clipped, ep_success, ep_in_goal, ended = B
        ep_violations, ep_saturated = I
        info = {"constraints": cons, "max_constraint": max_c, "violation": violation, "cost": cost,
                "success": success, "saturated": saturated, "thrust": thrust, "action_clipped": clipped,
                "current_speed": speed, "current_direction": direction, "time": t, "state_estimate": estimate,
                "_constraints": every, "_max_constraint": every, "_violation": every, "_cost": every,
                "_success": every, "_saturated": every, "_thrust": every, "_action_clipped": every,
                "_current_speed": every, "_current_direction": every, "_time": every, "_state_estimate": every}
        if ended_count:
            episode = {"episode_cost": ep_cost, "episode_violations": ep_violations, "episode_max_constraint": ep_max_c,
                       "episode_success": ep_success, "is_success": ep_success, "time_to_goal": time_to_goal,
                       "episode_ends_in_goal": ep_in_goal, "episode_saturated_steps": ep_saturated}
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                # as SyncVectorEnv builds it: entries of the envs that did not end are zero and masked out
                reported = every & ended  # every key's mask is `every` here
                final_info = {key: (reported if key.startswith("_") else _zero_where_not(value, ended))
                              for key, value in info.items()}
                for key, value in episode.items():
                    final_info[key], final_info[f"_{key}"] = value, ended
                final_obs = np.full(n, None, dtype=object)
                for i in np.flatnonzero(ended):
                    final_obs[i] = obs[i].copy()
                info["final_obs"], info["_final_obs"] = final_obs, ended
                info["final_info"], info["_final_info"] = final_info, ended
                restart = ended
            else:
                for key, value in episode.items():
                    info[key], info[f"_{key}"] = value, ended
        done = terminated | truncated
        if restart.any():  # their entries become their reset's
            self._begin(np.flatnonzero(restart), (obs, cons, thrust, estimate, F, B, I))
            reported = ~restart  # the step's own keys are absent for them (as SyncVectorEnv)
            for key in _STEP_KEYS:
                if reported.any():
                    info[f"_{key}"] = reported
                else:
                    del info[key], info[f"_{key}"]
        self._prev_done = done
        return obs, reward, terminated, truncated, info

    def _refuse(self, a: np.ndarray, status: int):
        if status == BAD_ACTION:
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            raise ValueError(f"actions of envs {bad.tolist()} are not allowed: every entry must be finite "
                             "(got NaN or inf)")
        outside = np.flatnonzero(np.any(np.abs(a) > 1.0, axis=1))
        raise ValueError(f"actions of envs {outside.tolist()} are not allowed: every entry must be in [-1, 1]")

    def render(self):
        if self.render_mode is None:
            return None
        from .render import Renderer

        if self._single_renderers is None:
            self._single_renderers = Renderer(self.config.sensor, self.config.task, "rgb_array")
        states = self.state
        return tuple(self._single_renderers.draw(s, [s[:3]], (self._SD[0, i], self._SD[1, i]))
                     for i, s in enumerate(states))

    def close_extras(self, **kwargs: Any) -> None:
        if self._single_renderers is not None:
            self._single_renderers.close()
            self._single_renderers = None
