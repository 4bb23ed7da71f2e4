"""Monte-Carlo of the paper's analytic controllers (issue 3): the switching law against the convergent law.

    python -m scripts.monte_carlo_analytic --states 1000 --out results/analytic_mc

From ``--states`` seeded initial states uniform over K (at rest), run as the paper does (dt = 0.01 s,
``action_type="thrust"``, the controllers' own (18)-(19)) for 100 s: the plain convergent law (17),
the paper's switching law (26) over its four constraints, and the same law with our domain
constraint added to the switching (j = 5). Reports the violating runs, the constraint first
violated, the worst ``max_j c_j`` and the fraction ending in G; writes ``table.md``/``table.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agents.analytic import ConvergentController, SwitchingController
from agents.rollout import run_episodes
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.viability import sample_viable_states

from ._report import first_violated_counts, first_violated_text, write_report

CONTROLLERS = {
    "convergent law (17)": (ConvergentController, {}),
    "switching law (26), paper's c1-c4": (SwitchingController, {}),
    "switching law (26) + domain c5": (SwitchingController, {"constraint_ids": (1, 2, 3, 4, 5)}),
}


def run(states: np.ndarray, horizon: float = 100.0) -> list[dict]:
    rows = []
    for name, (cls, options) in CONTROLLERS.items():
        env = ViableMarineVectorEnv(len(states), dt=0.01, action_type="thrust", horizon=horizon)
        t = time.perf_counter()
        res = run_episodes(env, cls.from_env(env, **options), states)
        rows.append({
            "controller": name, "runs": len(states), "violating_runs": int(res.violated.sum()),
            "worst_constraint": float(res.worst_constraint.max()),
            "median_worst_constraint": float(np.median(res.worst_constraint)),
            "reaching_G": float(res.success.mean()),
            "first_violated": first_violated_counts(res.first_violated),
            "seconds": time.perf_counter() - t,
        })
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--states", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--horizon", type=float, default=100.0)
    parser.add_argument("--out", type=Path, default=Path("results/analytic_mc"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = run(sample_viable_states(args.states, args.seed), args.horizon)
    wall = time.perf_counter() - start
    header = ["Controller", "Violating runs", "Constraint first violated", "Worst max_j c_j", "Median worst c_j",
              "Ending in G"]
    lines = [f"| {r['controller']} | {r['violating_runs']} / {r['runs']} | {first_violated_text(r['first_violated'])} | "
             f"{r['worst_constraint']:+.3g} | {r['median_worst_constraint']:+.3f} | {r['reaching_G']:.3f} |"
             for r in rows]
    notes = (f"Starts: sample_viable_states({args.states}, {args.seed}) (uniform over K, at rest); dt = 0.01 s, "
             f"thrust actions, {args.horizon:.0f} s; a run ends at its first violation (checked at every RK4 substep).")
    print(write_report(args.out, "monte_carlo_analytic", header, lines, notes, {"rows": rows, "wall_seconds": wall},
                       argv))

if __name__ == "__main__":
    main()
