"""Monte-Carlo viability of the safety filters: full dynamics, real control period, violations on the true state.

    python -m scripts.monte_carlo_filter --episodes 10000 --out results/filter_mc
    python -m scripts.monte_carlo_filter --campaign robust --out results/filter_mc_robust

``--campaign nominal`` (the default): for each command source (random commands, an adversary that always
pushes toward the nearest boundary, the paper's plain convergent law), in still water and under an unknown
current at ``delta_max = 0.05 m/s`` whose direction drifts (any direction), and for each filter (QP, the
paper's switching law, none; with ``--filters``, the ablations of :data:`safety_filter.FILTERS`):
``--episodes`` seeded episodes from states uniform over K (margin 0.05), 30 s each at dt = 0.05 s.

``--campaign robust``: the QP filter told the declared sets of ``uncertainty="realistic"`` (coefficients
within 20%, thrusters at 80-100%, the state estimate off by up to 2 cm, 2 deg, 0.02 m/s, 0.02 rad/s) while
the simulated vehicle is each plant of :func:`viable_marine_env.uncertainty.named_plants` and the estimate's
error is none, uniform or a drifting bias within the bounds (and Gaussian, a stress mode outside the bounds,
reported only), in still water or under the drifting current, for each command source.
``--episodes`` per cell for the uniform-error and random-plant cells (but the Gaussian ones),
``--episodes-other`` for the rest.

Reports the violating episodes, the worst ``max_j c_j`` of the true state, the intervention and backup rates
and the reach-avoid success; writes ``table.md`` and ``table.json`` into ``--out``. The test suite runs the
same function (:func:`agents.campaign.run_cell`) on small budgets.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from agents.campaign import COMMANDS, run_cell
from safety_filter import FILTERS
from viable_marine_env import VehicleParams
from viable_marine_env.uncertainty import REALISTIC_MEASUREMENT_ERROR, REALISTIC_UNCERTAINTY, named_plants

from ._report import first_violated_text, write_report

NOMINAL_FILTERS = ("qp", "switching", "none")
CURRENTS = {"nominal": None, "drifting": "drifting"}
MEASUREMENTS = ("none", "uniform", "bias", "gaussian")


def _print(row: dict, label: str) -> None:
    print(f"{label} violating {row['violating_episodes']:5d}/{row['episodes']}  worst c_j {row['worst_constraint']:+.4g}"
          f"  interventions {row['intervention_rate']:.3f}  backups {row['backup_rate']:.5f}"
          f"  success {row['success_rate']:.3f}  first violated {row['first_violated']}", flush=True)


def nominal_campaign(args) -> tuple[list[dict], list[str], list[str], str]:
    rows = []
    for flt in args.filters:
        for current, spec in CURRENTS.items():
            for commands in COMMANDS:
                t = time.perf_counter()
                row = run_cell(commands, flt, args.episodes, {"current": spec}, seed=args.seed)
                row.update(current=current, seconds=time.perf_counter() - t)
                rows.append(row)
                _print(row, f"{flt:18s} {current:8s} {commands:11s}")
    header = ["Filter", "Current", "Commands", "Violating episodes", "Worst max_j c_j", "Intervention rate (steps)",
              "Backup rate (steps)", "Reach-avoid success", "Constraint first violated"]
    lines = [f"| {r['filter']} | {r['current']} | {r['commands']} | {r['violating_episodes']} / {r['episodes']} | "
             f"{r['worst_constraint']:+.4g} | {r['intervention_rate']:.3f} | {r['backup_rate']:.5f} | "
             f"{r['success_rate']:.3f} | {first_violated_text(r['first_violated'])} |" for r in rows]
    notes = ("Starts: sample_viable_states(episodes, seed, margin=0.05), at rest; 30 s at dt = 0.05 s; violations "
             "checked at every RK4 substep; 'drifting': an unknown current of speed 0.05 m/s, any direction, drifting.")
    return rows, header, lines, notes


def robust_campaign(args) -> tuple[list[dict], list[str], list[str], str]:
    model = VehicleParams()
    plants = named_plants(model, REALISTIC_UNCERTAINTY)
    rows = []
    for plant_name in args.plants:
        plant = plants[plant_name]
        for measurement in args.measurements:
            error = None if measurement == "none" else replace(REALISTIC_MEASUREMENT_ERROR, kind=measurement)
            for current, spec in CURRENTS.items():
                # the filter is told the declared sets; the simulation draws one plant and one error kind
                declared = {"model_uncertainty": REALISTIC_UNCERTAINTY, "measurement_error": REALISTIC_MEASUREMENT_ERROR,
                            "current": spec}
                simulated = {"plant": plant, "model_uncertainty": REALISTIC_UNCERTAINTY, "measurement_error": error,
                             "current": spec}
                many = measurement == "uniform" or (plant_name == "random" and measurement != "gaussian")
                episodes = args.episodes if many else args.episodes_other
                for commands in COMMANDS:
                    t = time.perf_counter()
                    row = run_cell(commands, args.filter, episodes, simulated, declared, seed=args.seed)
                    row.update(plant=plant_name, measurement=measurement, current=current,
                               within_bounds=measurement != "gaussian", seconds=time.perf_counter() - t)
                    rows.append(row)
                    _print(row, f"{plant_name:22s} {measurement:8s} {current:8s} {commands:11s}")
    header = ["Plant", "Measurement error", "Current", "Commands", "Violating episodes", "Worst max_j c_j (true state)",
              "Intervention rate (steps)", "Backup rate (steps)", "Reach-avoid success"]
    lines = [f"| {r['plant']} | {r['measurement']}{'' if r['within_bounds'] else ' (outside the bounds)'} | "
             f"{r['current']} | {r['commands']} | {r['violating_episodes']} / {r['episodes']} | "
             f"{r['worst_constraint']:+.4g} | {r['intervention_rate']:.3f} | {r['backup_rate']:.4f} | "
             f"{r['success_rate']:.3f} |" for r in rows]
    inside = [r for r in rows if r["within_bounds"]]
    notes = (f"Filter '{args.filter}' told uncertainty='realistic' (coefficients within 20%, thrusters 80-100%, estimate "
             "within 2 cm, 2 deg, 0.02 m/s, 0.02 rad/s) and the cell's current; the simulated plant and error as in "
             "the row. Starts: sample_viable_states(episodes, seed, margin=0.05), at rest; 30 s at dt = 0.05 s; "
             "violations of the true state checked at every RK4 substep. Cells within the declared bounds: "
             f"{sum(r['violating_episodes'] for r in inside)} violating episodes in {sum(r['episodes'] for r in inside)}.")
    return rows, header, lines, notes


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--campaign", choices=("nominal", "robust"), default="nominal")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--episodes-other", type=int, default=2_000,
                        help="robust campaign: episodes of the cells without uniform error or random plant")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--filters", nargs="+", default=list(NOMINAL_FILTERS), choices=sorted(FILTERS))
    parser.add_argument("--filter", default="qp", choices=sorted(FILTERS), help="robust campaign: the filter")
    parser.add_argument("--plants", nargs="+", default=list(named_plants(VehicleParams(), REALISTIC_UNCERTAINTY)),
                        choices=list(named_plants(VehicleParams(), REALISTIC_UNCERTAINTY)))
    parser.add_argument("--measurements", nargs="+", default=list(MEASUREMENTS), choices=MEASUREMENTS)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.episodes_other < 1:
        parser.error("--episodes and --episodes-other must be >= 1")
    out = args.out or Path("results/filter_mc" if args.campaign == "nominal" else "results/filter_mc_robust")
    start = time.perf_counter()
    rows, header, lines, notes = (nominal_campaign if args.campaign == "nominal" else robust_campaign)(args)
    print(write_report(out, "monte_carlo_filter", header, lines, notes,
                       {"rows": rows, "wall_seconds": time.perf_counter() - start}, argv))


if __name__ == "__main__":
    main()
