"""Batched episodes of any policy on the native vector env: the engine under evaluation and Monte-Carlo.

Every episode runs in its own sub-env of one :class:`~viable_marine_env.ViableMarineVectorEnv` (or a
vector wrapper of it, such as the batched safety filter), from a given initial state; the results
are one row per episode, taken from the env's episode totals at the episode's end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from tqdm.auto import tqdm

__all__ = ["EpisodeResults", "run_episodes"]


@dataclass
class EpisodeResults:
    """Per-episode results of :func:`run_episodes` (arrays of length n_episodes)."""

    violated: np.ndarray  # any integration step left K
    worst_constraint: np.ndarray  # max over the episode of max_j c_j
    success: np.ndarray  # reach-avoid: G reached within the horizon and K never left
    ends_in_goal: np.ndarray  # in G at the end of the episode
    time_to_goal: np.ndarray  # first entry into G [s], inf if never
    episode_return: np.ndarray
    length: np.ndarray  # steps
    saturated_steps: np.ndarray
    interventions: np.ndarray  # steps where a safety filter changed the command (0 without a filter)
    backups: np.ndarray  # steps where the filter fell back to its backup law
    correction: np.ndarray  # mean norm of the filter's correction (physical units of the command)
    first_violated: np.ndarray  # index j of the constraint the episode left K by (0-based), -1 if none
    initial_states: np.ndarray
    episode_cost: np.ndarray | None = None  # the env's episode cost (steps that left K)
    traces: dict[str, np.ndarray] = field(default_factory=dict)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: v for k, v in self.__dict__.items() if k != "traces"}


def run_episodes(env, policy, initial_states: np.ndarray | None = None, seed: int = 0, deterministic: bool = True,
                 record: tuple[str, ...] = (), progress: bool = False,
                 callback: Callable[[dict[str, Any]], None] | None = None) -> EpisodeResults:
    """Run one episode per sub-env of a vector env with ``policy`` (SB3's ``predict`` signature).

    :param env: a ``ViableMarineVectorEnv`` (NEXT_STEP autoreset) or a vector wrapper of it
    :param policy: an object with ``predict(obs, state, episode_start, deterministic) -> (action, state)``
    :param initial_states: ``(N, 6)`` initial states (``None``: the env's seeded draws)
    :param seed: the reset seed (sub-env i gets ``seed + i``)
    :param record: names of traces to keep per step: ``"state"``, ``"constraints"``, ``"action"``,
        ``"command"`` (the filtered command, with a filter)
    :param progress: show a progress bar
    """
    n = env.num_envs
    options = None if initial_states is None else {"state": np.asarray(initial_states, dtype=float)}
    obs, info = env.reset(seed=seed, options=options)
    base = env.unwrapped
    start_states = base.state
    active = np.ones(n, dtype=bool)
    results = {k: np.zeros(n) for k in ("worst_constraint", "episode_return", "length", "saturated_steps",
                                         "interventions", "backups", "correction", "episode_cost")}
    results["time_to_goal"] = np.full(n, np.inf)
    violated = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    ends_in_goal = np.zeros(n, dtype=bool)
    first_violated = np.full(n, -1)
    traces: dict[str, list] = {k: [] for k in record}
    state = None
    episode_start = np.ones(n, dtype=bool)
    horizon = base.config.max_episode_steps
    bar = tqdm(total=horizon, disable=not progress, desc="episodes", leave=False)
    for _ in range(horizon + 1):
        action, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        episode_start = np.zeros(n, dtype=bool)
        obs, reward, terminated, truncated, info = env.step(action)
        results["episode_return"] += np.where(active, reward, 0.0)
        results["length"] += active
        flt = info.get("safety_filter")
        if flt is not None:
            counted = active & info["_safety_filter"]
            results["interventions"] += counted & flt["intervened"]
            results["backups"] += counted & flt["backup"]
            results["correction"] += np.where(counted, flt["correction"], 0.0)
        for key in record:
            if key == "state":
                traces[key].append(base.state)
            elif key == "constraints":
                traces[key].append(info["constraints"].copy())
            elif key == "action":
                traces[key].append(np.asarray(action).copy())
            elif key == "command" and flt is not None:
                traces[key].append(flt["u_applied"].copy())
        newly = info["violation"] & active & (first_violated < 0)
        if newly.any():
            c = info["constraints"][newly]
            # past the domain (c5 > 0) the tangents of c1, c2 blow up: name the domain first
            first_violated[newly] = np.where(c[:, 4] > 0, 4, np.argmax(c, axis=1))
        if callback is not None:
            callback({"obs": obs, "info": info, "active": active, "policy": policy})
        done = (terminated | truncated) & active
        if done.any():
            violated[done] = info["episode_violations"][done] > 0
            success[done] = info["episode_success"][done]
            ends_in_goal[done] = info["episode_ends_in_goal"][done]
            results["worst_constraint"][done] = info["episode_max_constraint"][done]
            results["time_to_goal"][done] = info["time_to_goal"][done]
            results["saturated_steps"][done] = info["episode_saturated_steps"][done]
            results["episode_cost"][done] = info["episode_cost"][done]
            active &= ~done
        bar.update(1)
        if not active.any():
            break
    bar.close()
    length = np.maximum(results["length"], 1)
    return EpisodeResults(
        violated=violated, worst_constraint=results["worst_constraint"], success=success, ends_in_goal=ends_in_goal,
        time_to_goal=results["time_to_goal"], episode_return=results["episode_return"], length=results["length"],
        saturated_steps=results["saturated_steps"], interventions=results["interventions"],
        backups=results["backups"], correction=results["correction"] / length, first_violated=first_violated,
        initial_states=start_states, episode_cost=results["episode_cost"],
        traces={k: np.array(v) for k, v in traces.items()})
