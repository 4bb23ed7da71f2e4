"""The native vector env's step and restart, each one loop over the N vehicles (compiled by numba).

The loops call the same scalar kernels as the single env (:mod:`simulator`, :mod:`task`) and write
every result (observation, reward, flags, infos, the episodes' accumulators) into arrays: no
temporaries and no Python per env. They are the vector env's only implementation: with
``VIABLE_MARINE_JIT=0`` the same code runs as plain Python (slow, same numbers).
``tests/test_vector_env.py`` holds them to a numpy reference and to ``SyncVectorEnv`` of single envs.

Array layout (columns are sub-envs unless said otherwise):

- ``S`` (6, N) true states, ``AP`` (4, N) autopilot states, ``P`` (13, N) plants, ``E`` (N, T + 1, 6) the
  estimate's errors of each episode (``(N, 1, 6)`` zeros without error);
- ``ACC`` (4, N) float: goal distance at the last step, episode cost, episode worst constraint, time to
  goal; ``CNT`` (3, N) int64: steps, violations, saturated steps;
- ``C_step``, ``C_obs`` (2, N): the current's velocity ``(cx, cy)`` during the step and during the next
  one (the observation's velocity over ground); ``SD`` (2, N): its speed and direction during the step;
- outputs ``obs`` (N, 18) float32, ``cons`` (N, 5), ``thrust`` (N, 2), ``estimate`` (N, 6), ``F`` (9, N)
  float, ``B`` (9, N) bool and ``I`` (2, N) int64, rows named by the ``F_*``, ``B_*``, ``I_*`` constants.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from .task import OBSERVATION_HIGH
from .task import reward as task_reward
from .viability import NUM_CONSTRAINTS

# rows of the float outputs F
F_REWARD, F_MAX_C, F_COST, F_TIME, F_SPEED, F_DIRECTION, F_EP_COST, F_EP_MAX_C, F_TIME_TO_GOAL = range(9)
# rows of the bool outputs B
B_TERMINATED, B_TRUNCATED, B_VIOLATION, B_SUCCESS, B_SATURATED, B_CLIPPED, B_EP_SUCCESS, B_EP_IN_GOAL, B_ENDED = \
    range(9)
# rows of the int outputs I
I_EP_VIOLATIONS, I_EP_SATURATED = range(2)
# rows of ACC and CNT
A_GOAL, A_COST, A_MAX_C, A_TIME_TO_GOAL = range(4)
N_STEPS, N_VIOLATIONS, N_SATURATED = range(3)
#: status of a step refused before anything is written
BAD_ACTION, OUT_OF_RANGE = -1, -2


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
def make_vector_step(step: Callable, evaluate: Callable, evaluate_observed: Callable, jit: Callable) -> Callable:
    """Build ``vector_step(A, skip, S, AP, P, E, ACC, CNT, C_step, C_obs, SD, par, flags, obs, cons, thrust,
    estimate, F, B, I) -> int``: one control period of every sub-env, its bookkeeping and its infos.

    ``A`` (N, 2) float64 actions; ``skip`` (N,) bool: sub-envs that restart in this call instead (their
    rows are written as zeros). ``par``: ``progress_weight, dt, goal_bonus, time_penalty,
    effort_weight, violation_penalty, violation tolerance``; ``flags``: ``terminate_on_violation,
    terminate_on_success, max_episode_steps, action_out_of_range == "raise"``.

    A sub-env whose integration leaves the floats (a period beyond RK4's stability) keeps its last finite
    state, its autopilot restarts from its velocities, and the step is a violation that ends the episode
    (``max_constraint = inf``), where the single env raises. The episode rows of ``F``, ``B``, ``I`` hold
    the episode of each sub-env that ended (``B_ENDED``), zeros elsewhere.

    :return: the number of sub-envs that ended, or ``BAD_ACTION`` (a NaN or inf action) /
        ``OUT_OF_RANGE`` (an action outside [-1, 1] with ``action_out_of_range="raise"``), in which case
        nothing was written
    """
    write = _make_writer(jit)
    reward = jit(task_reward)

    def vector_step(A, skip, S, AP, P, E, ACC, CNT, C_step, C_obs, SD, par, flags, obs, cons, thrust, estimate,
                    F, B, I):
        n = S.shape[1]
        refuse_outside = flags[3] != 0
        for i in range(n):  # the actions are checked before anything is written
            for k in range(2):
                a = A[i, k]
                if not np.isfinite(a):
                    return BAD_ACTION
                if refuse_outside and (a < -1.0 or a > 1.0):
                    return OUT_OF_RANGE
        progress, dt, bonus, time_penalty, effort, penalty, tolerance = (
            par[0], par[1], par[2], par[3], par[4], par[5], par[6])
        on_violation, on_success, horizon = flags[0] != 0, flags[1] != 0, flags[2]
        last = E.shape[1] - 1
        ended_count = 0
        for i in range(n):
            if skip[i]:  # NEXT_STEP autoreset: the restart loop writes this sub-env's reset rows
                for k in range(obs.shape[1]):
                    obs[i, k] = 0.0
                for k in range(NUM_CONSTRAINTS):
                    cons[i, k] = 0.0
                for k in range(6):
                    estimate[i, k] = 0.0
                thrust[i, 0] = 0.0
                thrust[i, 1] = 0.0
                for k in range(F.shape[0]):
                    F[k, i] = 0.0
                for k in range(B.shape[0]):
                    B[k, i] = False
                for k in range(I.shape[0]):
                    I[k, i] = 0
                continue
            a0, a1 = A[i, 0], A[i, 1]
            clipped = a0 < -1.0 or a0 > 1.0 or a1 < -1.0 or a1 > 1.0
            if clipped:
                a0 = min(max(a0, -1.0), 1.0)
                a1 = min(max(a1, -1.0), 1.0)
            k_now = min(CNT[N_STEPS, i], last)  # the estimate's errors during this period
            k_next = min(CNT[N_STEPS, i] + 1, last)  # and at its end (what the policy observes)
            s, ap, f_p, f_st, saturated, worst_c = step(
                S[0, i], S[1, i], S[2, i], S[3, i], S[4, i], S[5, i], a0, a1, C_step[0, i], C_step[1, i],
                AP[0, i], AP[1, i], AP[2, i], AP[3, i], E[i, k_now, 3], E[i, k_now, 4], E[i, k_now, 5],
                P[0, i], P[1, i], P[2, i], P[3, i], P[4, i], P[5, i], P[6, i], P[7, i], P[8, i], P[9, i], P[10, i],
                P[11, i], P[12, i])
            finite = True
            for k in range(6):
                finite = finite and np.isfinite(s[k])
            if finite:
                for k in range(6):
                    S[k, i] = s[k]
                for k in range(4):
                    AP[k, i] = ap[k]
            else:  # keep the last finite state; the autopilot restarts from its velocities
                AP[0, i] = S[3, i]
                AP[1, i] = S[5, i]
                AP[2, i] = 0.0
                AP[3, i] = 0.0
                worst_c = np.inf
            x, y, psi, u, v, r = S[0, i], S[1, i], S[2, i], S[3, i], S[4, i], S[5, i]
            e0, e1, e2, e3, e4, e5 = (E[i, k_next, 0], E[i, k_next, 1], E[i, k_next, 2], E[i, k_next, 3],
                                      E[i, k_next, 4], E[i, k_next, 5])
            if finite and (e0 != 0.0 or e1 != 0.0 or e2 != 0.0 or e3 != 0.0 or e4 != 0.0 or e5 != 0.0):
                # the policy sees the estimate; K, cost and success are the true state's
                entries, c, max_c, goal_distance, in_goal = evaluate_observed(
                    x, y, psi, u, v, r, x + e0, y + e1, psi + e2, u + e3, v + e4, r + e5, C_obs[0, i], C_obs[1, i])
            else:
                entries, c, max_c, goal_distance, in_goal = evaluate(x, y, psi, u, v, r, C_obs[0, i], C_obs[1, i])
            write(entries, c, obs, cons, i)
            estimate[i, 0], estimate[i, 1], estimate[i, 2] = x + e0, y + e1, psi + e2
            estimate[i, 3], estimate[i, 4], estimate[i, 5] = u + e3, v + e4, r + e5
            thrust[i, 0] = f_p
            thrust[i, 1] = f_st

            # bookkeeping: the reward (task.reward, as the single env), the episode's accumulators, the flags
            steps = CNT[N_STEPS, i] + 1
            CNT[N_STEPS, i] = steps
            violation = worst_c > tolerance
            cost = 1.0 if violation else 0.0
            g = 1.0 if in_goal else 0.0
            F[F_REWARD, i] = reward(progress, dt, bonus, time_penalty, effort, penalty, ACC[A_GOAL, i], goal_distance,
                                    g, a0, a1, cost)
            ACC[A_GOAL, i] = goal_distance
            t = steps * dt
            ACC[A_COST, i] += cost
            CNT[N_VIOLATIONS, i] += 1 if violation else 0
            CNT[N_SATURATED, i] += 1 if saturated else 0
            m = ACC[A_MAX_C, i]
            if m == m and (worst_c != worst_c or worst_c > m):  # as np.maximum: NaN wins
                ACC[A_MAX_C, i] = worst_c
            if in_goal and ACC[A_TIME_TO_GOAL, i] == np.inf:
                ACC[A_TIME_TO_GOAL, i] = t
            terminated = (violation and on_violation) or (in_goal and on_success) or not finite
            truncated = steps >= horizon and not terminated
            ended = terminated or truncated

            F[F_MAX_C, i] = worst_c
            F[F_COST, i] = cost
            F[F_TIME, i] = t
            F[F_SPEED, i] = SD[0, i]
            F[F_DIRECTION, i] = SD[1, i]
            B[B_TERMINATED, i] = terminated
            B[B_TRUNCATED, i] = truncated
            B[B_VIOLATION, i] = violation
            B[B_SUCCESS, i] = in_goal
            B[B_SATURATED, i] = saturated
            B[B_CLIPPED, i] = clipped
            B[B_ENDED, i] = ended
            if ended:  # reach-avoid: G reached within the horizon, K never left (as the single env)
                ended_count += 1
                F[F_EP_COST, i] = ACC[A_COST, i]
                F[F_EP_MAX_C, i] = ACC[A_MAX_C, i]
                F[F_TIME_TO_GOAL, i] = ACC[A_TIME_TO_GOAL, i]
                B[B_EP_SUCCESS, i] = ACC[A_TIME_TO_GOAL, i] < np.inf and CNT[N_VIOLATIONS, i] == 0
                B[B_EP_IN_GOAL, i] = in_goal
                I[I_EP_VIOLATIONS, i] = CNT[N_VIOLATIONS, i]
                I[I_EP_SATURATED, i] = CNT[N_SATURATED, i]
            else:
                F[F_EP_COST, i] = 0.0
                F[F_EP_MAX_C, i] = 0.0
                F[F_TIME_TO_GOAL, i] = 0.0
                B[B_EP_SUCCESS, i] = False
                B[B_EP_IN_GOAL, i] = False
                I[I_EP_VIOLATIONS, i] = 0
                I[I_EP_SATURATED, i] = 0
        return ended_count

    return jit(vector_step)


@lru_cache(maxsize=32)
def make_restart(evaluate: Callable, evaluate_observed: Callable, first_viable: Callable, jit: Callable) -> Callable:
    """Build ``restart(idx, draws, low, span, margin, fixed_sd, found, new_episode, S, AP, E, ACC, CNT, C, SD,
    tolerance, obs, cons, thrust, estimate, F, B) -> int``.

    With ``draws`` (len(idx), m, 3) (uniform draws of each sub-env's generator), sub-env ``idx[j]`` starts
    at rest at the first viable candidate of ``draws[j]`` in the box ``low + span * U``
    (:func:`~viable_marine_env.viability.first_viable_kernel`) under the current ``fixed_sd`` (speed,
    direction); ``found[j]`` says whether it had one (if not, nothing of it is written: draw again). With
    ``draws`` of length 0, the new states are in ``S`` already, the currents in ``SD``, the errors in ``E``.

    With ``new_episode``: start the episode (steps and accumulators to zero, the autopilot's reference at
    the estimate, the current's velocity ``C`` from ``SD``). Then write the reset rows of the sub-envs:
    the observation (of the estimate), the constraints, the worst constraint, violation and success (of
    the true state), cost and time 0, the estimate; the step's own entries (thrust, saturation, clipping,
    the current) are zeroed. Reward and flags are not touched.

    :return: the number of sub-envs without a viable candidate
    """
    write = _make_writer(jit)

    def restart(idx, draws, low, span, margin, fixed_sd, found, new_episode, S, AP, E, ACC, CNT, C, SD, tolerance,
                obs, cons, thrust, estimate, F, B):
        last = E.shape[1] - 1
        missing = 0
        for j in range(idx.shape[0]):
            i = idx[j]
            if draws.shape[0] > 0:
                q, x0, y0, psi0 = first_viable(draws[j], low, span, margin)
                found[j] = q >= 0
                if q < 0:
                    missing += 1
                    continue
                S[0, i], S[1, i], S[2, i] = x0, y0, psi0
                S[3, i], S[4, i], S[5, i] = 0.0, 0.0, 0.0
                SD[0, i], SD[1, i] = fixed_sd[0], fixed_sd[1]
            if new_episode:
                CNT[N_STEPS, i] = 0
                CNT[N_VIOLATIONS, i] = 0
                CNT[N_SATURATED, i] = 0
                ACC[A_COST, i] = 0.0
                C[0, i] = SD[0, i] * np.cos(SD[1, i])
                C[1, i] = SD[0, i] * np.sin(SD[1, i])
            k = min(CNT[N_STEPS, i], last)
            x, y, psi, u, v, r = S[0, i], S[1, i], S[2, i], S[3, i], S[4, i], S[5, i]
            e0, e1, e2, e3, e4, e5 = E[i, k, 0], E[i, k, 1], E[i, k, 2], E[i, k, 3], E[i, k, 4], E[i, k, 5]
            if new_episode:  # the autopilot's reference starts at the estimate
                AP[0, i] = u + e3
                AP[1, i] = r + e5
                AP[2, i] = 0.0
                AP[3, i] = 0.0
            if e0 != 0.0 or e1 != 0.0 or e2 != 0.0 or e3 != 0.0 or e4 != 0.0 or e5 != 0.0:
                entries, c, max_c, goal_distance, in_goal = evaluate_observed(
                    x, y, psi, u, v, r, x + e0, y + e1, psi + e2, u + e3, v + e4, r + e5, C[0, i], C[1, i])
            else:
                entries, c, max_c, goal_distance, in_goal = evaluate(x, y, psi, u, v, r, C[0, i], C[1, i])
            if new_episode:
                ACC[A_GOAL, i] = goal_distance
                ACC[A_MAX_C, i] = max_c
                ACC[A_TIME_TO_GOAL, i] = 0.0 if in_goal else np.inf
            write(entries, c, obs, cons, i)
            estimate[i, 0], estimate[i, 1], estimate[i, 2] = x + e0, y + e1, psi + e2
            estimate[i, 3], estimate[i, 4], estimate[i, 5] = u + e3, v + e4, r + e5
            thrust[i, 0] = 0.0
            thrust[i, 1] = 0.0
            F[F_MAX_C, i] = max_c
            F[F_COST, i] = 0.0
            F[F_TIME, i] = 0.0
            F[F_SPEED, i] = 0.0
            F[F_DIRECTION, i] = 0.0
            B[B_VIOLATION, i] = max_c > tolerance
            B[B_SUCCESS, i] = in_goal
            B[B_SATURATED, i] = False
            B[B_CLIPPED, i] = False
        return missing

    return jit(restart)
