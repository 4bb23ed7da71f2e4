"""Monte-Carlo viability campaigns: many seeded episodes of a command source behind a filter.

One function, :func:`run_cell`, runs a cell (command source x filter x env configuration) on the native
vector env in batches; ``scripts/monte_carlo_filter.py`` runs the campaigns' grids with it and the test
suite runs the same function on small budgets. Violations are judged on the true state at every RK4
substep; the filter sees the state estimate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safety_filter import wrap_with_filter
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.viability import NUM_CONSTRAINTS, sample_viable_states

from .analytic import ConvergentController
from .policies import AdversarialPolicy, RandomPolicy
from .rollout import run_episodes

__all__ = ["COMMANDS", "run_cell", "first_violated_counts"]

#: the command sources: random commands, an adversary pushing toward the nearest boundary, the paper's
#: plain convergent law (17)
COMMANDS = ("random", "adversarial", "convergent")


def _commands(name: str, env, seed: int):
    if name == "random":
        return RandomPolicy(seed)
    if name == "adversarial":
        return AdversarialPolicy(env.unwrapped.config.sensor)
    if name == "convergent":
        return ConvergentController.from_env(env)
    raise ValueError(f"commands={name!r} is not known: choose one of {COMMANDS}")


def first_violated_counts(first: np.ndarray) -> dict[str, int]:
    """``{"c1": n, ...}``: how many episodes left K by each constraint."""
    return {f"c{j + 1}": int(np.sum(first == j)) for j in range(NUM_CONSTRAINTS) if np.any(first == j)}


def run_cell(commands: str, filter_name: str, episodes: int, env_kwargs: dict[str, Any] | None = None,
             declared_kwargs: dict[str, Any] | None = None, seed: int = 7, batch: int = 5000,
             margin: float = 0.05, horizon: float = 30.0, **filter_kwargs: Any) -> dict[str, Any]:
    """One cell of a campaign: ``episodes`` seeded episodes from states uniform over K (at rest).

    :param commands: one of :data:`COMMANDS`
    :param filter_name: a name of :data:`safety_filter.FILTERS`
    :param env_kwargs: the simulated env's arguments (plant, measurement error, current, ...)
    :param declared_kwargs: the arguments of the env the filter is built from (its declarations); default:
        ``env_kwargs`` (the filter is told what is simulated)
    :param seed: seeds the starts (``sample_viable_states(episodes, seed, margin)``), the envs and the commands
    :param batch: sub-envs per vector env
    :return: counts and rates: violating episodes, worst ``max_j c_j`` (true state), intervention and backup
        rates (steps), reach-avoid success rate, constraint first violated
    """
    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes={episodes!r} is not allowed: an integer >= 1")
    env_kwargs = dict(env_kwargs or {})
    starts = sample_viable_states(int(episodes), seed, margin=margin)
    parts = []
    for k in range(0, int(episodes), batch):
        chunk = starts[k:k + batch]
        base = ViableMarineVectorEnv(len(chunk), horizon=horizon, **env_kwargs)
        declared = None if declared_kwargs is None else ViableMarineVectorEnv(1, horizon=horizon, **declared_kwargs)
        env = wrap_with_filter(base, filter_name, declared_env=declared, **filter_kwargs)
        parts.append(run_episodes(env, _commands(commands, base, seed + k), chunk, seed=seed + k))
    violated = np.concatenate([p.violated for p in parts])
    worst = np.concatenate([p.worst_constraint for p in parts])
    steps = max(sum(float(p.length.sum()) for p in parts), 1.0)
    return {
        "commands": commands, "filter": filter_name, "episodes": int(episodes),
        "violating_episodes": int(violated.sum()), "violation_rate": float(violated.mean()),
        "worst_constraint": float(worst.max()), "median_worst_constraint": float(np.median(worst)),
        "intervention_rate": float(sum(p.interventions.sum() for p in parts) / steps),
        "backup_rate": float(sum(p.backups.sum() for p in parts) / steps),
        "success_rate": float(np.concatenate([p.success for p in parts]).mean()),
        "first_violated": first_violated_counts(np.concatenate([p.first_violated for p in parts])),
        "steps": int(steps),
    }

