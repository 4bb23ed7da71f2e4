"""The numbers of docs/hardening.md: the filter with a loose OSQP, and the relaxed backup's reports.

    python -m scripts.hardening_numbers

1. 1,500 random problems in K (seed 7) through ``QPSafetyFilter(solver="osqp")`` with user options: how
   many answers the filter reports as solved, and how many of those break a row or the command box.
2. 20,000 states anywhere (outside K too, velocities beyond the command range; seed 0) with bang-bang
   commands: the infeasible problems, those whose backup returned the command unchanged, and whether the
   filter reports them as interventions.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np

import viable_marine_env  # noqa: F401
from safety_filter import QPSafetyFilter
from viable_marine_env.viability import sample_viable_states

from ._report import quiet_c_stdout


def main() -> None:
    warnings.simplefilter("ignore")
    env = gym.make("ViableMarine-v0")
    rng = np.random.default_rng(7)
    n = 1500
    states = sample_viable_states(n, 7)
    states[:, 3:] = rng.uniform([-0.3, -0.08, -0.6], [0.3, 0.08, 0.6], (n, 3))
    commands = rng.uniform([-0.3, -0.6], [0.3, 0.6], (n, 2))
    for options in ({"eps_abs": 1e-3}, {"eps_abs": 1e-3, "eps_rel": 1e-3, "polish": False}):
        flt = QPSafetyFilter.from_env(env, solver="osqp", **options)
        with quiet_c_stdout():
            w, info = flt.filter(states, commands)
        norm = np.linalg.norm(flt.model.rows(states).A, axis=2)
        solved = info["status"] != "backup"
        broke = solved & np.any(info["margins"] < -1e-6 * (1 + norm), axis=1)
        outside = np.any(np.abs(w) > flt.model.command_high + 1e-9, axis=1)
        print(f"osqp {options}: {solved.sum()} of {n} reported solved, {broke.sum()} of them break a row, "
              f"{outside.sum()} outside the box; backup (reason 'solver'): {(info['backup_reason'] == 'solver').sum()}")
    flt = QPSafetyFilter.from_env(env)
    rng = np.random.default_rng(0)
    n = 20000
    states = np.column_stack([rng.uniform(-2, 0, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n),
                              rng.uniform(-0.8, 0.8, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-1.5, 1.5, n)])
    commands = rng.choice([-1, 0, 1], (n, 2)) * [0.3, 0.6]
    w, info = flt.filter(states, commands)
    backup = info["status"] == "backup"
    unchanged = backup & (info["correction"] <= 1e-12)
    reasons = dict(zip(*np.unique(info["backup_reason"][backup], return_counts=True)))
    print(f"relaxed backup: {backup.sum()} of {n} infeasible, {unchanged.sum()} returned the command unchanged, "
          f"{info['intervened'][unchanged].sum()} of those reported as interventions; reasons "
          f"{ {str(k): int(v) for k, v in reasons.items()} }")


if __name__ == "__main__":
    main()
