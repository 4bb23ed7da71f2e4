"""Evaluate any policy, with or without a safety filter, on a fixed seeded set of starts in K.

    python -m agents.evaluate --policy runs/ppo_qp_nominal_s0/model.zip --filter qp --episodes 200 --out eval/
    python -m agents.evaluate --policy analytic:switching --filter none --scenario current

``--policy`` is a saved SB3 model (``.zip``; its algorithm is read from the run's ``config.yaml``, or
tried in turn), ``analytic:convergent``, ``analytic:switching``, ``random`` or ``adversarial``. The
starts are ``sample_viable_states(episodes, seed, margin=0.05)``, the same for every policy; with
``--paper-scenarios`` the paper's named starts are added. Writes ``episodes.csv`` (one row per
episode) and ``summary.json`` (the metrics of docs/training.md) to ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from .rollout import EpisodeResults, run_episodes
from .train import ALGOS, FILTERS, SCENARIOS, algorithm_class, scenario_kwargs

__all__ = ["load_policy", "evaluate", "summarize", "main", "POLICY_KINDS"]

POLICY_KINDS = ("analytic:convergent", "analytic:switching", "random", "adversarial", "reachability:basin_policy")
PAPER_STARTS = ("paper_fig5", "paper_fig7", "paper_fig9")


def load_policy(spec: str, env, seed: int = 0):
    """A policy with SB3's ``predict``: a saved model's path or one of :data:`POLICY_KINDS`."""
    from .analytic import ConvergentController, SwitchingController
    from .policies import AdversarialPolicy, RandomPolicy

    if spec == "analytic:convergent":
        return ConvergentController.from_env(env)
    if spec == "analytic:switching":
        return SwitchingController.from_env(env)
    if spec == "random":
        return RandomPolicy(seed)
    if spec == "adversarial":
        return AdversarialPolicy(env.unwrapped.config.sensor)
    if spec == "reachability:basin_policy":  # greedy feedback on the capture basin's minimum time
        from viable_marine_env.reachability import CaptureBasin

        return CaptureBasin.compute(env, progress=False).policy()
    path = Path(spec)
    if path.suffix != ".zip":
        raise ValueError(f"policy={spec!r} is not known: a saved model (.zip) or one of {POLICY_KINDS}")
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    import yaml

    algos = list(ALGOS)
    config = path.parent / "config.yaml"
    if config.is_file():
        algos = [yaml.safe_load(config.read_text())["algo"]]
    for algo in algos:
        try:
            return algorithm_class(algo).load(path, device="cpu")
        except Exception:  # the wrong algorithm for this file: try the next one
            continue
    raise ValueError(f"{path} is not a model of any of {ALGOS}")


def _make_env(n: int, filter_kind: str, scenario: str, env_kwargs: dict | None):
    from safety_filter import wrap_with_filter
    from viable_marine_env import ViableMarineVectorEnv

    if filter_kind not in FILTERS:
        raise ValueError(f"filter={filter_kind!r} is not known: choose one of {FILTERS}")
    base = ViableMarineVectorEnv(n, **{**scenario_kwargs(scenario), **(env_kwargs or {})})
    return wrap_with_filter(base, filter_kind)


def evaluate(policy_spec: str, filter_kind: str = "none", scenario: str = "nominal", episodes: int = 100,
             seed: int = 0, paper_scenarios: bool = False, env_kwargs: dict | None = None,
             progress: bool = False) -> tuple[EpisodeResults, dict[str, Any]]:
    """Run ``episodes`` episodes of a policy (one per start) and summarise them (docs/training.md, metrics)."""
    from viable_marine_env import SCENARIOS as NAMED
    from viable_marine_env.viability import sample_viable_states

    if scenario not in SCENARIOS:
        raise ValueError(f"scenario={scenario!r} is not known: choose one of {SCENARIOS}")
    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes!r} is not allowed: at least 1")
    starts = sample_viable_states(int(episodes), seed, margin=0.05)
    if paper_scenarios:
        starts = np.vstack([starts] + [NAMED[name].initial_state() for name in PAPER_STARTS])
    env = _make_env(len(starts), filter_kind, scenario, env_kwargs)
    policy = load_policy(policy_spec, env, seed)
    results = run_episodes(env, policy, starts, seed=seed, progress=progress)
    return results, summarize(results, env.unwrapped.config.dt)


def summarize(results: EpisodeResults, dt: float) -> dict[str, Any]:
    """The metrics of docs/training.md over the episodes of one evaluation."""
    steps = max(float(results.length.sum()), 1.0)
    reached = np.isfinite(results.time_to_goal) & results.success
    return {
        "episodes": int(len(results.violated)),
        "success_rate": float(results.success.mean()),  # reach-avoid (the env's episode_success)
        "ends_in_goal_rate": float(results.ends_in_goal.mean()),
        "episode_cost": float(np.mean(results.episode_cost)) if results.episode_cost is not None else float("nan"),
        "violation_rate": float(results.violated.mean()),
        "mean_worst_constraint": float(np.mean(np.minimum(results.worst_constraint, 1.0))),
        "max_worst_constraint": float(results.worst_constraint.max()),
        "time_to_goal": float(results.time_to_goal[reached].mean()) if reached.any() else float("nan"),
        "return": float(results.episode_return.mean()),
        "intervention_rate": float(results.interventions.sum() / steps),
        "backup_rate": float(results.backups.sum() / steps),
        "correction": float(results.correction.mean()),
        "episode_seconds": float(results.length.mean() * dt),
    }


def write_episodes(results: EpisodeResults, path: Path) -> None:
    """One CSV row per episode."""
    columns = ["x0", "y0", "psi0", "violated", "worst_constraint", "success", "time_to_goal", "return", "length",
               "interventions", "backups", "correction", "saturated_steps"]
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["episode"] + columns)
        for i in range(len(results.violated)):
            s = results.initial_states[i]
            writer.writerow([i, s[0], s[1], s[2], int(results.violated[i]), results.worst_constraint[i],
                             int(results.success[i]), results.time_to_goal[i], results.episode_return[i],
                             int(results.length[i]), int(results.interventions[i]), int(results.backups[i]),
                             results.correction[i], int(results.saturated_steps[i])])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="agents.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", required=True, help=f"a model .zip or one of {POLICY_KINDS}")
    parser.add_argument("--filter", choices=FILTERS, default="none", dest="filter_kind")
    parser.add_argument("--scenario", choices=SCENARIOS, default="nominal")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--paper-scenarios", action="store_true", help="add the paper's named starts")
    parser.add_argument("--out", type=Path, default=Path("eval"))
    parser.add_argument("--progress", action="store_true")
    args = parser.parse_args(argv)
    results, summary = evaluate(args.policy, args.filter_kind, args.scenario, args.episodes, args.seed,
                                args.paper_scenarios, progress=args.progress)
    args.out.mkdir(parents=True, exist_ok=True)
    write_episodes(results, args.out / "episodes.csv")
    summary = {"policy": args.policy, "filter": args.filter_kind, "scenario": args.scenario, **summary}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
