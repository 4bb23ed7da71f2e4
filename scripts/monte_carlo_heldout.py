"""A held-out check of the robust filter: a seed, plants and estimate errors that no test or campaign names.

    python -m scripts.monte_carlo_heldout --part 0 --out results/filter_mc_heldout
    python -m scripts.monte_carlo_heldout --part 1 --out results/filter_mc_heldout

Plants: three drawn from the declared set with a generator no other script uses (seed 2027), and one
per-coefficient mix of its bounds (m11, m33 high, m22 low, surge drag low, sway drag high, yaw drag low,
thrusters at 0.8 / 1.0). Errors: a drifting bias with a 3 s time constant, and uniform noise on the heading
and yaw rate only, both within the declared bounds. Starts and commands from seed 424242; the filter is told
uncertainty="realistic". Writes table_<part>.md / .json.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from agents.campaign import run_cell
from viable_marine_env import VehicleParams
from viable_marine_env.uncertainty import REALISTIC_MEASUREMENT_ERROR, REALISTIC_UNCERTAINTY


def plants(plant_seed: int = 2027) -> dict:
    model = VehicleParams()
    rng = np.random.default_rng(plant_seed)
    out = {f"drawn_{k}": REALISTIC_UNCERTAINTY.sample(model, rng) for k in range(3)}
    out["mixed_corner"] = replace(model, m11=1.2 * model.m11, m22=0.8 * model.m22, m33=1.2 * model.m33,
                                  X_u=0.8 * model.X_u, X_uu=0.8 * model.X_uu, Y_v=1.2 * model.Y_v,
                                  Y_vv=1.2 * model.Y_vv, N_r=0.8 * model.N_r, N_rr=0.8 * model.N_rr,
                                  thrust_efficiency=(0.8, 1.0))
    return out


ERRORS = {"bias_3s": replace(REALISTIC_MEASUREMENT_ERROR, kind="bias", bias_time_constant=3.0),
          "uniform_heading_yaw": replace(REALISTIC_MEASUREMENT_ERROR, position=0.0, surge=0.0, sway=0.0)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", type=int, choices=(0, 1), default=0, help="which half of the plants")
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=Path("results/filter_mc_heldout"))
    parser.add_argument("--seed", type=int, default=424242, help="seeds the starts, the envs and the commands")
    parser.add_argument("--plant-seed", type=int, default=2027, help="seeds the three drawn plants")
    args = parser.parse_args(argv)
    table = plants(args.plant_seed)
    names = list(table)[2 * args.part: 2 * args.part + 2]
    rows, start = [], time.perf_counter()
    for name in names:
        for error_name, error in ERRORS.items():
            for current in (None, "drifting"):
                declared = {"model_uncertainty": REALISTIC_UNCERTAINTY,
                            "measurement_error": REALISTIC_MEASUREMENT_ERROR, "current": current}
                simulated = {"plant": table[name], "model_uncertainty": REALISTIC_UNCERTAINTY,
                             "measurement_error": error, "current": current}
                row = run_cell("adversarial", "qp", args.episodes, simulated, declared, seed=args.seed)
                row.update(plant=name, error=error_name, current=current or "none")
                rows.append(row)
                print(f"{name:14s} {error_name:20s} {row['current']:8s} violating {row['violating_episodes']}/"
                      f"{row['episodes']} worst {row['worst_constraint']:+.4f} backups {row['backup_rate']:.4f}",
                      flush=True)
    lines = ["| Plant | Estimate error | Current | Violating episodes | Worst max_j c_j | Backup rate |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['plant']} | {r['error']} | {r['current']} | {r['violating_episodes']} / {r['episodes']} | "
              f"{r['worst_constraint']:+.4f} | {r['backup_rate']:.4f} |" for r in rows]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"table_{args.part}.md").write_text("\n".join(lines) + f"\n\nCommand: `python -m scripts.monte_carlo_heldout "
                                                    f"--part {args.part} --seed {args.seed} --plant-seed {args.plant_seed}` ({(time.perf_counter() - start) / 60:.1f} min); "
                                                    "adversarial commands, 30 s at dt = 0.05 s.\n")
    (args.out / f"table_{args.part}.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
