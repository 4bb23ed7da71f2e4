"""Compiled batch step of the native vector env (used when numba is installed).

A loop over the N vehicles, compiled by numba, calls the same scalar kernels as the single env
(:mod:`simulator`, :mod:`task`) and writes the results into arrays: no temporaries and no Python per
env. Without numba the vector env runs the kernels on numpy arrays instead; both paths give the
same numbers (tests/test_vector_env.py checks it).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from .task import OBSERVATION_HIGH
from .viability import NUM_CONSTRAINTS


@lru_cache(maxsize=4)
def _make_writer(jit: Callable) -> Callable:
    """``write(entries, c, obs, cons, i)``: row ``i`` of the clipped observation and of the constraints."""
    high = OBSERVATION_HIGH.copy()

    def write(entries, c, obs, cons, i):
        for k in range(high.shape[0]):
            obs[i, k] = min(max(entries[k], -high[k]), high[k])
        for k in range(NUM_CONSTRAINTS):
            cons[i, k] = c[k]

    return jit(write)


@lru_cache(maxsize=32)
def make_batch_step(step: Callable, evaluate: Callable, jit: Callable) -> Callable:
    """Build ``batch(S, AP, P, NV, EO, a0, a1, cx, cy, cx_obs, cy_obs, obs, cons, out) -> None`` from compiled
    kernels.

    ``S`` (6, N) is stepped in place under the current ``(cx, cy)``, with the autopilot's state ``AP``
    (4, N, in place), the plants ``P`` (13, N) and the velocity estimate's errors ``NV`` (3, N); it is
    observed through the estimate ``S + EO`` (``EO`` (6, N): the errors of the next period; zeros without
    error) under ``(cx_obs, cy_obs)`` (the next period's current). ``obs`` (N, 18) float32, ``cons`` (N, 5)
    (of the true state) and ``out`` (7, N): ``f_p, f_st, saturated, worst_c, goal_distance, in_goal``
    (true state) and ``diverged`` (the new state is not finite: ``S`` keeps the last finite one) are filled.
    Cached on the kernels (which :meth:`EnvConfig.kernels` caches on the
    parameters): envs of one configuration share one compilation.
    """
    write = _make_writer(jit)

    def batch(S, AP, P, NV, EO, a0, a1, cx, cy, cx_obs, cy_obs, obs, cons, out):
        n = S.shape[1]
        for i in range(n):
            s, ap, f_p, f_st, saturated, worst_c = step(
                S[0, i], S[1, i], S[2, i], S[3, i], S[4, i], S[5, i], a0[i], a1[i], cx[i], cy[i],
                AP[0, i], AP[1, i], AP[2, i], AP[3, i], NV[0, i], NV[1, i], NV[2, i],
                P[0, i], P[1, i], P[2, i], P[3, i], P[4, i], P[5, i], P[6, i], P[7, i], P[8, i], P[9, i], P[10, i],
                P[11, i], P[12, i])
            finite = True
            for k in range(6):
                finite = finite and np.isfinite(s[k])
            if finite:  # a diverged sub-env keeps its last finite state (the vector env ends its episode)
                for k in range(6):
                    S[k, i] = s[k]
            for k in range(4):
                AP[k, i] = ap[k]
            entries, c, max_c, goal_distance, in_goal = evaluate(s[0], s[1], s[2], s[3], s[4], s[5], cx_obs[i],
                                                                 cy_obs[i])
            if EO[0, i] != 0.0 or EO[1, i] != 0.0 or EO[2, i] != 0.0 or EO[3, i] != 0.0 or EO[4, i] != 0.0 \
                    or EO[5, i] != 0.0:  # the policy sees the estimate
                entries = evaluate(s[0] + EO[0, i], s[1] + EO[1, i], s[2] + EO[2, i], s[3] + EO[3, i],
                                   s[4] + EO[4, i], s[5] + EO[5, i], cx_obs[i], cy_obs[i])[0]
            write(entries, c, obs, cons, i)
            out[0, i] = f_p
            out[1, i] = f_st
            out[2, i] = 1.0 if saturated else 0.0
            out[3, i] = worst_c
            out[4, i] = goal_distance
            out[5, i] = 1.0 if in_goal else 0.0
            out[6, i] = 0.0 if finite else 1.0

    return jit(batch)


def empty_outputs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fresh ``obs, cons, out`` of one step (returned to the caller as they are: no copy, nothing reused)."""
    return np.empty((n, len(OBSERVATION_HIGH)), np.float32), np.empty((n, NUM_CONSTRAINTS)), np.empty((7, n))


@lru_cache(maxsize=4)
def make_bookkeeping(jit: Callable) -> Callable:
    """Build ``bookkeep(worst_c, goal_distance, in_goal, saturated, diverged, a0, a1, reward_par, flags, steps,
    goal_before, acc_cost, acc_violations, acc_saturated, acc_max_c, time_to_goal, reward, cost, violation,
    terminated, truncated, t) -> None``: the vector env's bookkeeping of one step in one loop, the same
    operations as its numpy path (:meth:`EnvConfig.reward`, the episode's accumulators, the flags).

    ``reward_par``: ``progress_weight, dt, goal_bonus, time_penalty, effort_weight, violation_penalty,
    violation tolerance``; ``flags``: ``terminate_on_violation, terminate_on_success, max_episode_steps``.
    ``steps``, ``goal_before`` and the accumulators are updated in place; the last six arrays are filled.
    """

    def bookkeep(worst_c, goal_distance, in_goal, saturated, diverged, a0, a1, reward_par, flags, steps,
                 goal_before, acc_cost, acc_violations, acc_saturated, acc_max_c, time_to_goal, reward, cost,
                 violation, terminated, truncated, t):
        progress, dt, bonus, time_penalty, effort, penalty, tolerance = (
            reward_par[0], reward_par[1], reward_par[2], reward_par[3], reward_par[4], reward_par[5], reward_par[6])
        on_violation, on_success, horizon = flags[0] != 0, flags[1] != 0, flags[2]
        for i in range(worst_c.shape[0]):
            steps[i] += 1
            worst = worst_c[i]
            v = worst > tolerance
            c = 1.0 if v else 0.0
            g = 1.0 if in_goal[i] else 0.0
            reward[i] = (progress * (goal_before[i] - goal_distance[i])
                         + dt * (bonus * g - time_penalty - effort * (a0[i] * a0[i] + a1[i] * a1[i]))
                         - penalty * c)
            goal_before[i] = goal_distance[i]
            t[i] = steps[i] * dt
            violation[i], cost[i] = v, c
            acc_cost[i] += c
            acc_violations[i] += 1 if v else 0
            acc_saturated[i] += 1 if saturated[i] else 0
            m = acc_max_c[i]
            if m == m and (worst != worst or worst > m):  # np.maximum: NaN wins
                acc_max_c[i] = worst
            if in_goal[i] and time_to_goal[i] == np.inf:
                time_to_goal[i] = t[i]
            ended = (v and on_violation) or (in_goal[i] and on_success) or diverged[i]
            terminated[i] = ended
            truncated[i] = steps[i] >= horizon and not ended

    return jit(bookkeep)


@lru_cache(maxsize=32)
def make_batch_evaluate(evaluate: Callable, jit: Callable) -> Callable:
    """Build ``evaluate_columns(X, cx, cy, obs, cons, out) -> None``: the task kernel on the states ``X``
    (6, k) under the currents ``(cx, cy)`` (k,), as :func:`make_batch_step` evaluates them: ``obs`` (k, 18)
    float32 (clipped), ``cons`` (k, 5) and ``out`` (3, k): ``max_c, goal_distance, in_goal`` are filled.
    The vector env evaluates the sub-envs it resets with it (a few per step: numpy's per-call cost would
    dominate)."""
    write = _make_writer(jit)

    def evaluate_columns(X, cx, cy, obs, cons, out):
        for i in range(X.shape[1]):
            entries, c, max_c, goal_distance, in_goal = evaluate(X[0, i], X[1, i], X[2, i], X[3, i], X[4, i],
                                                                 X[5, i], cx[i], cy[i])
            write(entries, c, obs, cons, i)
            out[0, i] = max_c
            out[1, i] = goal_distance
            out[2, i] = 1.0 if in_goal else 0.0

    return jit(evaluate_columns)
