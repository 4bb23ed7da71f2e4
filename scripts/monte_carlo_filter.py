"""Monte-Carlo viability of the safety filters (issue 4, SPEC §7): full dynamics, real control period.

    python -m scripts.monte_carlo_filter --episodes 10000 --out results/filter_mc

For each command source (random commands, an adversary that always pushes toward the nearest
boundary, the paper's plain convergent law), in still water and under an unknown current at
``delta_max = 0.05 m/s`` whose direction drifts (any direction), and for each filter (QP, the
paper's switching law, none; and, with ``--filters``, ablations of the QP filter: ``qp-no-lag``,
``qp-no-margin``, ``qp-constant-margin``): ``--episodes`` seeded episodes from states uniform over K (margin
0.05), 30 s each at dt = 0.05 s, violations checked at every RK4 substep. Reports the violating
episodes, the worst ``max_j c_j``, the intervention and backup rates; writes ``table.md`` and
``table.json`` into ``--out``. The test suite runs the same function on 300 episodes.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from agents.analytic import ConvergentController
from agents.policies import AdversarialPolicy, RandomPolicy
from agents.rollout import run_episodes
from safety_filter import QPSafetyFilter, SwitchingFilter, VectorSafetyFilterWrapper
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.currents import GaussMarkovCurrent
from viable_marine_env.viability import sample_viable_states

from ._report import first_violated_counts, first_violated_text, write_report

POLICIES = ("random", "adversarial", "convergent")
FILTERS = ("qp", "switching", "none")
#: ablations of the QP filter (--filters): no lag model (the paper's first-order rows on the command),
#: no sampled-data tightening, the constant part of the tightening only
ABLATIONS = {"qp-no-lag": {"lag": False}, "qp-no-margin": {"sampled_data_margin": 0.0, "sampled_data_scale": 0.0},
             "qp-constant-margin": {"sampled_data_scale": 0.0}}
CURRENTS = ("nominal", "drifting")


def drifting_current(delta_max: float = 0.05) -> GaussMarkovCurrent:
    """An unknown current at delta_max whose direction starts anywhere and drifts (a random walk)."""
    return GaussMarkovCurrent(delta_max=delta_max, speed_range=(delta_max, delta_max), speed_sigma=0.0,
                              direction_range=(0.0, 2 * math.pi), direction_sigma=0.3)


def run_cell(policy: str, current: str, flt: str, episodes: int, seed: int = 7, batch: int = 5000) -> dict:
    """One cell of the campaign; episodes run in batches of ``batch`` sub-envs."""
    out = {"policy": policy, "current": current, "filter": flt, "episodes": episodes}
    starts = sample_viable_states(episodes, seed, margin=0.05)
    parts = []
    for k in range(0, episodes, batch):
        chunk = starts[k:k + batch]
        base = ViableMarineVectorEnv(len(chunk), current=None if current == "nominal" else drifting_current(),
                                     horizon=30.0)
        env = base
        if flt == "qp" or flt in ABLATIONS:
            env = VectorSafetyFilterWrapper(base, QPSafetyFilter.from_env(base, **ABLATIONS.get(flt, {})))
        elif flt == "switching":
            env = VectorSafetyFilterWrapper(base, SwitchingFilter.from_env(base))
        commands = {"random": RandomPolicy(seed + k), "adversarial": AdversarialPolicy(),
                    "convergent": ConvergentController.from_env(base)}[policy]
        parts.append(run_episodes(env, commands, chunk, seed=seed + k))
    violated = np.concatenate([p.violated for p in parts])
    worst = np.concatenate([p.worst_constraint for p in parts])
    steps = sum(p.length.sum() for p in parts)
    out.update(
        violating_episodes=int(violated.sum()),
        violation_rate=float(violated.mean()),
        worst_constraint=float(worst.max()),
        median_worst_constraint=float(np.median(worst)),
        intervention_rate=float(sum(p.interventions.sum() for p in parts) / steps),
        backup_rate=float(sum(p.backups.sum() for p in parts) / steps),
        success_rate=float(np.concatenate([p.success for p in parts]).mean()),
        first_violated=first_violated_counts(np.concatenate([p.first_violated for p in parts])),
    )
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--filters", nargs="+", default=list(FILTERS), choices=list(FILTERS) + list(ABLATIONS))
    parser.add_argument("--out", type=Path, default=Path("results/filter_mc"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    start = time.perf_counter()
    for flt in args.filters:
        for current in CURRENTS:
            for policy in POLICIES:
                t = time.perf_counter()
                row = run_cell(policy, current, flt, args.episodes, args.seed)
                row["seconds"] = time.perf_counter() - t
                rows.append(row)
                print(f"{flt:9s} {current:8s} {policy:11s} violating {row['violating_episodes']:5d}/{args.episodes}"
                      f"  worst c_j {row['worst_constraint']:+.4g}  interventions {row['intervention_rate']:.3f}"
                      f"  backups {row['backup_rate']:.5f}  first violated {row['first_violated']}", flush=True)
    wall = time.perf_counter() - start
    header = ["Filter", "Current", "Commands", "Violating episodes", "Worst max_j c_j", "Intervention rate (steps)",
              "Backup rate (steps)", "Constraint first violated"]
    lines = [f"| {r['filter']} | {r['current']} | {r['policy']} | {r['violating_episodes']} / {r['episodes']} | "
             f"{r['worst_constraint']:+.4g} | {r['intervention_rate']:.3f} | {r['backup_rate']:.5f} | "
             f"{first_violated_text(r['first_violated'])} |" for r in rows]
    notes = ("Starts: sample_viable_states(episodes, seed, margin=0.05), at rest; 30 s at dt = 0.05 s; violations "
             "checked at every RK4 substep; 'drifting': an unknown current of speed 0.05 m/s, any direction, drifting.")
    print(write_report(args.out, "monte_carlo_filter", header, lines, notes, {"rows": rows, "wall_seconds": wall},
                       argv))

if __name__ == "__main__":
    main()
