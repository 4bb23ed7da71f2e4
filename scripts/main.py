"""The README's main job: the paper's scenario with its controller, then a quick benchmark table.

    ./dev main            # or: python -m scripts.main --out results/main

The outputs go to ``--out`` (default ``results/main/``, ignored by git: a run leaves the work tree clean).

1. Fig. 7's scenario (the switching law (26) from a start on c2 = c4 = 0, dt = 0.01, thrust actions):
   prints the constraint margins along the run and writes ``paper_fig7.png`` (the path with the
   field-of-view wedges, and every c_j(t)).
2. ``agents.benchmark --quick``: the paper's laws, the QP filter, and PPO trained with and without
   the filter, nominal and with a current; prints the Markdown table (a few minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agents.benchmark import run_benchmark  # noqa: E402
from agents.paper import run_scenario  # noqa: E402
from viable_marine_env import SensorParams, TaskParams  # noqa: E402
from viable_marine_env.plotting import draw_scene, plot_constraints, plot_path  # noqa: E402
from viable_marine_env.viability import CONSTRAINT_NAMES  # noqa: E402

#: where the main job writes by default (listed in .gitignore)
DEFAULT_OUT = "results/main"


def paper_scenario(out: Path) -> None:
    run = run_scenario("paper_fig7", "switching")
    print("Fig. 7 scenario, switching law (26), dt = 0.01 s, thrust actions:")
    print(f"  start {np.round(run.states[0, :3], 4).tolist()}: c = {np.round(run.constraints[0], 4).tolist()}")
    for name, column in zip(CONSTRAINT_NAMES, run.constraints.T):
        print(f"  {name:14s} max over the run {column.max():+.5f} (<= 0: in K), final {column[-1]:+.4f}")
    print(f"  worst max_j c_j at any RK4 substep: {run.max_constraint.max():+.2e}")
    x, y, psi = run.states[-1, :3]
    print(f"  final pose ({x:.4f}, {y:.4f}, {math.degrees(psi):.2f} deg): |r| = {math.hypot(x, y):.4f} m "
          f"(d = 0.5), in G: {run.success}; peak thrust {np.abs(run.thrust).max():.3f} N (bound 4 N)")
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5))
    draw_scene(a, SensorParams(), TaskParams())
    plot_path(a, run.states[1:], laws=run.active, views=10)
    a.set_title("Fig. 7: the switching law from c2 = c4 = 0 (green nominal, red/orange viable, blue final)",
                fontsize=9)
    plot_constraints(b, run.t, run.constraints)
    b.set_title("Fig. 8: every c_j(t) <= 0", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "paper_fig7.png", dpi=110)
    plt.close(fig)
    print(f"  wrote {out / 'paper_fig7.png'}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(DEFAULT_OUT),
                        help=f"output folder (default {DEFAULT_OUT}, ignored by git)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    paper_scenario(args.out)
    print("\nQuick benchmark (python -m agents.benchmark --quick):")
    run_benchmark(args.out / "benchmark", quick=True, workers=args.workers,
                  command=f"python -m agents.benchmark --quick --out {args.out / 'benchmark'} --workers {args.workers}")
    print((args.out / "benchmark" / "table.md").read_text())


if __name__ == "__main__":
    main()
