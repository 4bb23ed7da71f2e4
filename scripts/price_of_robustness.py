"""The price of robustness: the same policies behind the nominal and the robust QP filter.

    python -m scripts.price_of_robustness --policies analytic:convergent reachability:basin_policy \
        results/robust_ppo/ppo_qp_realistic/model.zip --out results/price_of_robustness

For each policy, on the benchmark's 200 starts (``sample_viable_states(200, 1000, margin=0.05)``), 30 s at dt =
0.05 s: in still water with an exact model and state behind the nominal filter; under ``uncertainty="realistic"``
(a plant drawn per episode within 20%, thrusters at 80-100%, the estimate off by up to 2 cm, 2 deg, 0.02 m/s,
0.02 rad/s, the drifting current at 0.05 m/s) behind the robust filter (what ``QPSafetyFilter.from_env``
builds there), and, as the reference, behind the nominal filter ("qp-nominal", told none of it).
Writes ``table.md`` and ``table.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from agents.evaluate import load_policy, summarize
from agents.rollout import run_episodes
from safety_filter import wrap_with_filter
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.viability import sample_viable_states

from ._report import write_report

CONDITIONS = {  # label: (env kwargs, filter)
    "nominal, nominal filter": ({}, "qp"),
    "realistic, robust filter": ({"uncertainty": "realistic"}, "qp"),
    "realistic, nominal filter": ({"uncertainty": "realistic"}, "qp-nominal"),
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policies", nargs="+", default=["analytic:convergent", "reachability:basin_policy"])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=Path("results/price_of_robustness"))
    args = parser.parse_args(argv)
    starts = sample_viable_states(args.episodes, args.seed, margin=0.05)
    rows, start = [], time.perf_counter()
    for spec in args.policies:
        for condition, (kwargs, flt) in CONDITIONS.items():
            base = ViableMarineVectorEnv(len(starts), **kwargs)
            env = wrap_with_filter(base, flt)
            summary = summarize(run_episodes(env, load_policy(spec, base), starts, seed=args.seed), base.config.dt)
            rows.append({"policy": spec, "condition": condition, **summary})
            print(f"{spec:40s} {condition:28s} success {summary['success_rate']:.3f} violation "
                  f"{summary['violation_rate']:.3f} interventions {summary['intervention_rate']:.3f} backups "
                  f"{summary['backup_rate']:.4f}", flush=True)
    header = ["Policy", "Condition", "Reach-avoid success", "Ends in G", "Violation rate (episodes)",
              "Time to goal [s]", "Intervention rate (steps)", "Backup rate (steps)", "Mean correction"]
    lines = [f"| {r['policy']} | {r['condition']} | {r['success_rate']:.3f} | {r['ends_in_goal_rate']:.3f} | "
             f"{r['violation_rate']:.3f} | {r['time_to_goal']:.2f} | {r['intervention_rate']:.3f} | "
             f"{r['backup_rate']:.4f} | {r['correction']:.3f} |" for r in rows]
    notes = (f"Starts: sample_viable_states({args.episodes}, {args.seed}, margin=0.05), at rest; 30 s at dt = 0.05 s; "
             "reach-avoid success: G reached and K never left (true state); correction: mean weighted norm of "
             "the filter's change to the command.")
    print(write_report(args.out, "price_of_robustness", header, lines, notes,
                       {"rows": rows, "wall_seconds": time.perf_counter() - start}, argv))


if __name__ == "__main__":
    main()
