"""Which starts the benchmark's policies fail from: success rate by the start's polar angle and by its
minimum time to G (the capture basin's, :mod:`viable_marine_env.reachability`).

    python -m scripts.benchmark_starts --runs results/full/runs --out results/full/starts

Re-runs seed 0 of the learned policies behind the QP filter, and the paper's switching law, on the
benchmark's evaluation starts (``agents.benchmark.EVAL_SEED``) in still water, and tabulates success
(reach-avoid: G reached, K never left) by the polar angle of the start seen from the target, ``|atan2(y, -x)|``, and by the
start's minimum time T to reach G without leaving K (kinematic model, fine grid, cached on disk), the
yardstick of how hard a start is.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agents.benchmark import EVAL_SEED
from agents.evaluate import load_policy
from agents.rollout import run_episodes
from safety_filter import wrap_with_filter
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.reachability import CaptureBasin
from viable_marine_env.viability import sample_viable_states

from ._report import write_report

BINS = ((0, 30), (30, 45), (45, 55), (55, 90))
TIME_BINS = ((0.0, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, 30.0))  # minimum time to G [s]


def polar_angle_deg(states: np.ndarray) -> np.ndarray:
    """Angle between the target's axis (-x) and the line from the target to the vehicle, in degrees."""
    return np.degrees(np.abs(np.arctan2(states[:, 1], -states[:, 0])))


def success_by_angle(policies: dict[str, tuple[str, bool]], starts: np.ndarray) -> dict[str, np.ndarray]:
    """``{label: success per start}`` for ``{label: (policy spec or policy object, behind the QP filter)}``."""
    out = {}
    for label, (spec, filtered) in policies.items():
        base = ViableMarineVectorEnv(len(starts))
        env = wrap_with_filter(base, "qp" if filtered else "none")
        policy = load_policy(spec, base) if isinstance(spec, str) else spec
        out[label] = run_episodes(env, policy, starts).success.astype(bool)
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("results/full/runs"))
    parser.add_argument("--episodes", type=int, default=200, help="the benchmark's evaluation starts")
    parser.add_argument("--out", type=Path, default=Path("results/full/starts"))
    parser.add_argument("--resolution", default="fine", help="grid of the capture basin (cached on disk)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    policies = {"switching law (26)": ("analytic:switching", False)}
    for algo in ("ppo", "sac"):
        model = args.runs / f"{algo}_qp_nominal_s0" / "model.zip"
        if model.is_file():
            policies[f"{algo.upper()} trained with QP filter (seed 0)"] = (str(model), True)
    starts = sample_viable_states(args.episodes, EVAL_SEED, margin=0.05)
    angle = polar_angle_deg(starts)
    success = success_by_angle(policies, starts)
    # the yardstick: the capture basin's minimum time, its upper bound and its policy behind the filter
    basin = CaptureBasin.compute(resolution=args.resolution, progress=False)
    t_min = basin.time_to_goal(starts)
    yardstick = success_by_angle({"capture basin's policy + QP filter": (basin.policy(), True)}, starts)
    yardstick["capture basin (upper bound: T <= 30 s)"] = t_min <= 30.0
    masks = [(angle >= lo) & (angle < hi) for lo, hi in BINS]
    time_masks = [(t_min >= lo) & (t_min < hi) for lo, hi in TIME_BINS] + [~(t_min <= 30.0)]
    header = ["Policy (still water, behind the filter if learned)", "all"] + [
        f"polar angle {lo}-{hi} deg (n = {int(m.sum())})" for (lo, hi), m in zip(BINS, masks)] + [
        f"min. time {lo:g}-{hi:g} s (n = {int(m.sum())})" for (lo, hi), m in zip(TIME_BINS, time_masks)] + [
        f"outside the basin (n = {int(time_masks[-1].sum())})"]
    masks = masks + time_masks
    lines = [f"| {label} | {s.mean():.2f} | " + " | ".join(f"{s[m].mean():.2f}" if m.any() else "-" for m in masks)
             + " |" for label, s in {**success, **yardstick}.items()]
    data = {"wall_seconds": time.perf_counter() - start, "bins": BINS,
            "success": {k: v.tolist() for k, v in success.items()}, "polar_angle_deg": angle.tolist(),
            "time_bins": TIME_BINS, "minimum_time": t_min.tolist(),
            "capture_basin": {k: v.tolist() for k, v in yardstick.items()}}
    print(write_report(args.out, "benchmark_starts", header, lines,
                       f"Success: reach-avoid (G reached within 30 s, K never left); starts: sample_viable_states({args.episodes}, "
                       f"{EVAL_SEED}, margin=0.05), the benchmark's; min. time: the capture basin's minimum time to "
                       f"reach G without leaving K (kinematic model, viable_marine_env.reachability, {args.resolution} "
                       "grid).", data, argv))


if __name__ == "__main__":
    main()
