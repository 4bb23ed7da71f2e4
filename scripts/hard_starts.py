"""The hard starts (issue 12, point 5): learned policies behind the QP filter on the benchmark's 200 starts,
by polar angle, against the capture basin's yardstick; the diagnosis of why the filter stalls them; the
Monte-Carlo check of the filter configuration used.

    python -m scripts.hard_starts --out results/hard_starts

Trains (or, when ``<out>/runs/<name>/model.zip`` exists, loads) the PPO candidates of :data:`CANDIDATES`
with ``agents.train.train`` (PPO behind the filter as the benchmark trains it; behind the filter with the
rows' class-K gain ``gamma = 4``; with potential-based shaping by the capture basin's minimum time; with a
curriculum over starts by minimum time), evaluates each behind the filter it was trained with on
``sample_viable_states(200, 1000, margin=0.05)`` (nominal still water, 30 s), adds the capture basin's policy
behind both filters and the basin's upper bound, and writes ``table.md`` / ``table.json``. ``--diagnose``
adds the rows' diagnosis on the failing starts above 55 deg (``diagnosis.md`` / ``diagnosis.json``);
``--mc-episodes N`` runs ``agents.campaign.run_cell`` with the filter configuration for N episodes per cell
(``monte_carlo.md`` / ``monte_carlo.json``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark import EVAL_SEED
from agents.rollout import run_episodes
from safety_filter import make_filter, wrap_with_filter
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.viability import sample_viable_states

from ._report import write_report
from .benchmark_starts import BINS, polar_angle_deg

#: the filter configurations: name -> keyword arguments of ``make_filter("qp", env, **kwargs)``
FILTER_CONFIGS: dict[str, dict[str, Any]] = {"qp": {}, "qp gamma=4": {"gamma": 4.0}}
#: the PPO candidates: run name -> (label, filter configuration, train() keyword arguments)
CANDIDATES: dict[str, tuple[str, str, dict[str, Any]]] = {
    "ppo_qp": ("PPO trained behind the QP filter (as the benchmark)", "qp", {}),
    "ppo_qp_shaped": ("PPO behind the QP filter, basin shaping", "qp", {"shaping": "basin"}),
    "ppo_qpg4": ("PPO behind the QP filter gamma=4", "qp gamma=4", {}),
    "ppo_qpg4_shaped": ("PPO behind the QP filter gamma=4, basin shaping", "qp gamma=4", {"shaping": "basin"}),
    "ppo_qpg4_shaped_curriculum": ("PPO behind the QP filter gamma=4, basin shaping + curriculum", "qp gamma=4",
                                   {"shaping": "basin", "curriculum": "time"}),
}
HARD_ANGLE = 55.0  # deg: the starts of the last polar-angle bin


def benchmark_starts(episodes: int = 200) -> np.ndarray:
    """The benchmark's evaluation starts, ``sample_viable_states(episodes, 1000, margin=0.05)``."""
    return sample_viable_states(episodes, EVAL_SEED, margin=0.05)


def train_candidate(out: Path, name: str, timesteps: int, seed: int = 0) -> Path:
    """Train the candidate ``name`` of :data:`CANDIDATES` into ``out/runs/<name>`` unless it is there."""
    from agents.train import train

    run = out / "runs" / name
    if (run / "model.zip").is_file():
        return run / "model.zip"
    _, flt, kwargs = CANDIDATES[name]
    return train("ppo", "qp", seed=seed, timesteps=timesteps, out=run, filter_kwargs=FILTER_CONFIGS[flt], **kwargs)


def rollout(policy, starts: np.ndarray, filter_config: str, record: bool = False):
    """Episodes of ``policy`` (SB3 ``predict``) behind the filter configuration, one per start; with ``record``
    the filter's per-step diagnostics too (``(steps, N, ...)`` arrays)."""
    base = ViableMarineVectorEnv(len(starts))
    env = wrap_with_filter(base, "qp", **FILTER_CONFIGS[filter_config])
    if isinstance(policy, (str, Path)):
        from agents.evaluate import load_policy

        policy = load_policy(str(policy), base)
    trace: dict[str, list] = {k: [] for k in ("active", "u_nom", "u_applied", "state", "live")}

    def callback(step: dict) -> None:
        f = step["info"]["safety_filter"]
        trace["active"].append(f["active_rows"].copy())
        trace["u_nom"].append(f["u_nom"].copy())
        trace["u_applied"].append(f["u_applied"].copy())
        trace["state"].append(base.state.copy())
        trace["live"].append(step["active"].copy())

    res = run_episodes(env, policy, starts, callback=callback if record else None)
    return res, ({k: np.array(v) for k, v in trace.items()} if record else None)


def success_row(success: np.ndarray, violated: np.ndarray, angle: np.ndarray) -> dict[str, Any]:
    """Success overall and per polar-angle bin, violations."""
    bins = {f"{lo}-{hi}": float(success[(angle >= lo) & (angle < hi)].mean()) for lo, hi in BINS}
    return {"success": float(success.mean()), "bins": bins, "hard": float(success[angle >= HARD_ANGLE].mean()),
            "violations": int(violated.sum()), "episodes": int(len(success))}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/hard_starts"))
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="PPO steps per candidate")
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    parser.add_argument("--train-only", action="store_true", help="train the missing candidates and stop")
    parser.add_argument("--diagnose", action="store_true", help="the rows' diagnosis on the failing hard starts")
    parser.add_argument("--mc-episodes", type=int, default=0, help="Monte-Carlo episodes per cell (0: none)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    for name in args.candidates:
        t = time.perf_counter()
        train_candidate(args.out, name, args.timesteps)
        print(f"{name}: trained/loaded in {time.perf_counter() - t:.0f} s", flush=True)
    if args.train_only:
        return
    raise SystemExit("evaluation: see below")


if __name__ == "__main__":
    main()
