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
FILTER_CONFIGS: dict[str, dict[str, Any]] = {"qp": {}, "qp gamma=2": {"gamma": 2.0}, "qp gamma=4": {"gamma": 4.0},
                                             "qp sampled_data_scale=0": {"sampled_data_scale": 0.0}}
#: the configurations a learned row uses: the Monte-Carlo campaign checks them (the default's is results/filter_mc)
MC_CONFIGS = ("qp gamma=4",)
#: the PPO candidates: run name -> (label, filter configuration, train() keyword arguments)
CANDIDATES: dict[str, tuple[str, str, dict[str, Any]]] = {
    "ppo_qp": ("PPO trained behind the QP filter (as the benchmark)", "qp", {}),
    "ppo_qp_shaped": ("PPO behind the QP filter, basin shaping", "qp", {"shaping": "basin"}),
    "ppo_qpg4": ("PPO behind the QP filter gamma=4", "qp gamma=4", {}),
    "ppo_qpg4_shaped": ("PPO behind the QP filter gamma=4, basin shaping", "qp gamma=4", {"shaping": "basin"}),
    "ppo_qpg4_shaped_discounted": ("PPO behind the QP filter gamma=4, basin shaping discounted by the learner's 0.995",
                                   "qp gamma=4", {"shaping": "basin", "shaping_gamma": "learner"}),
    "ppo_qpg4_shaped_curriculum": ("PPO behind the QP filter gamma=4, basin shaping + curriculum", "qp gamma=4",
                                   {"shaping": "basin", "curriculum": "time"}),
    # not PPO's updates: the PPO network fitted to the basin's policy behind the filter (agents.imitation)
    "bc_qpg4": ("PPO network distilled from the basin's policy (DAgger) behind the QP filter gamma=4", "qp gamma=4",
                {"imitation": {"iterations": 8, "episodes": 128, "epochs": 8}}),
    "bc_qpg4_s1": ("the same distillation, seed 1", "qp gamma=4",
                   {"imitation": {"iterations": 8, "episodes": 128, "epochs": 8}, "seed": 1}),
    # PPO's updates from the distilled weights (std 0.2), with the basin shaping, at a lower learning rate
    "bc_qpg4_ppo_shaped": ("PPO fine-tuned from the distilled network behind the QP filter gamma=4, basin shaping",
                           "qp gamma=4", {"shaping": "basin", "init_from": "bc_qpg4", "init_log_std": -1.6,
                                          "hyperparams": {"learning_rate": 1e-4, "ent_coef": 0.0}}),
}
#: runs also deployed behind another filter configuration
CROSS = {"ppo_qp": "qp gamma=4", "bc_qpg4": "qp"}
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
    kwargs = dict(kwargs)
    seed = kwargs.pop("seed", seed)
    if "imitation" in kwargs:
        from agents.imitation import distill_basin_policy

        return distill_basin_policy(run, FILTER_CONFIGS[flt], seed=seed, **kwargs["imitation"])
    if "init_from" in kwargs:  # a run of this table: trained first
        kwargs = {**kwargs, "init_from": train_candidate(out, kwargs["init_from"], timesteps, seed)}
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


def evaluate_rows(out: Path, starts: np.ndarray, names: list[str]) -> list[dict[str, Any]]:
    """The table's rows: every candidate behind the filter it was trained with (and PPO as the benchmark
    trains it behind the gamma=4 filter), the basin's policy behind both filters, the basin's upper bound."""
    from viable_marine_env.reachability import CaptureBasin, simulate_kinematic

    angle = polar_angle_deg(starts)
    basin = CaptureBasin.compute(progress=False)
    rows = [{"label": "capture basin (upper bound: T <= 30 s, kinematic)", "filter": "-", "run": None,
             **success_row(basin.time_to_goal(starts) <= 30.0, np.zeros(len(starts), bool), angle)}]
    jobs = [(f"capture basin's policy behind {flt}", basin.policy(), flt, None) for flt in FILTER_CONFIGS]
    for name in names:
        label, flt, _ = CANDIDATES[name]
        jobs.append((label, out / "runs" / name / "model.zip", flt, name))
        if name in CROSS:  # the same network behind the other filter: policy and filter apart
            jobs.append((label + f", deployed behind {CROSS[name]}", out / "runs" / name / "model.zip", CROSS[name],
                         name))
    for label, policy, flt, run in jobs:
        t = time.perf_counter()
        res, _ = rollout(policy, starts, flt)
        reached = np.isfinite(res.time_to_goal) & res.success
        row = {"label": label, "filter": flt, "run": run, **success_row(res.success, res.violated, angle),
               "intervention_rate": float(res.interventions.sum() / max(res.length.sum(), 1)),
               "time_to_goal": float(res.time_to_goal[reached].mean()) if reached.any() else float("nan"),
               "success_per_start": res.success.astype(int).tolist(), "seconds": time.perf_counter() - t}
        rows.append(row)
        print(f"{label}: success {row['success']:.3f}, above 55 deg {row['hard']:.3f}, violations "
              f"{row['violations']}", flush=True)
    return rows


def diagnose(out: Path, starts: np.ndarray) -> dict[str, Any]:
    """Why the filter stalls the hard starts: on the failing starts above 55 deg, per policy and filter."""
    from viable_marine_env.reachability import CaptureBasin, simulate_kinematic

    angle = polar_angle_deg(starts)
    hard = angle >= HARD_ANGLE
    basin = CaptureBasin.compute(progress=False)
    base = ViableMarineVectorEnv(1)
    psi_max = base.config.sensor.psi_max
    cases = [("capture basin's policy", basin.policy(), "qp"), ("capture basin's policy", basin.policy(), "qp gamma=4")]
    for name in ("ppo_qp", "ppo_qpg4_shaped"):
        if (out / "runs" / name / "model.zip").is_file():
            cases.append((CANDIDATES[name][0], out / "runs" / name / "model.zip", CANDIDATES[name][1]))
    grid_u, grid_r = np.linspace(-0.3, 0.3, 61), np.linspace(-0.6, 0.6, 121)
    box = np.stack(np.meshgrid(grid_u, grid_r, indexing="ij"), -1).reshape(-1, 2)
    report = {"cases": []}
    for label, policy, flt in cases:
        model = make_filter("qp", base, **FILTER_CONFIGS[flt]).model
        # the domain row's equilibrium: at rest h5 = c5 ~ -(psi_max - |psi|); r = 0 meets the row only while
        # gamma (psi_max - |psi|) >= margin + scale * |A_r| r_max, |A_r| = tau k_r |psi| / psi_max ~ tau k_r
        gap = (model.sampled_data_margin + model.sampled_data_scale * model.tau * model.k_r * model.command_high[1]
               ) / model.gamma
        res, tr = rollout(policy, starts, flt, record=True)
        fail = np.flatnonzero(hard & ~res.success)
        case = {"policy": label, "filter": flt, "hard_starts": int(hard.sum()), "failing_hard": int(len(fail)),
                "domain_gap_deg": float(np.degrees(gap))}
        if len(fail):
            live = tr["live"][:, fail]
            steps = live.sum()
            share = lambda m: float((m & live).sum() / steps)  # noqa: E731
            un, ua = tr["u_nom"][:, fail], tr["u_applied"][:, fail]
            st = tr["state"][:, fail]
            case["row_active_share"] = {f"c{j + 1}": share(tr["active"][:, fail, j]) for j in range(5)}
            case["applied_zero_share"] = share((np.abs(ua[..., 0]) < 0.01) & (np.abs(ua[..., 1]) < 0.02))
            case["nominal_zero_share"] = share((np.abs(un[..., 0]) < 0.01) & (np.abs(un[..., 1]) < 0.02))
            reverse = (un[..., 0] < -0.05) & live
            case["nominal_reverse_share"] = share(reverse)
            case["reverse_passed_share"] = float((reverse & (ua[..., 0] < -0.02)).sum() / max(reverse.sum(), 1))
            near_edge = np.abs(st[..., 2]) > psi_max - np.radians(2.0)
            case["heading_within_2deg_of_edge_share"] = share(near_edge)
            case["closest_heading_to_edge_deg"] = float(np.degrees(psi_max - np.abs(st[..., 2][live]).max()))
            # the end of each failing episode: stalled or still moving, and where
            stalled, moving, at_edge, info = 0, 0, 0, []
            feasible_share, u_hi, r_span, binding = [], [], [], np.zeros(5)
            outward_push = 0
            for k, i in enumerate(fail):
                length = int(res.length[i])
                path = st[:length, k]
                moved = float(np.linalg.norm(np.diff(path[-100:, :2], axis=0), axis=1).sum())
                end = path[-1]
                stalled += moved < 0.05
                moving += moved > 0.2
                edge = abs(end[2]) > psi_max - np.radians(2.0)
                at_edge += edge
                if moved < 0.05:
                    rows = model.rows(end[None])
                    ok = np.all(rows.A[0] @ box.T <= rows.b[0][:, None], axis=0)
                    feasible_share.append(float(ok.mean()))
                    u_hi.append(float(box[ok, 0].max()) if ok.any() else float("nan"))
                    r_span.append(float(np.ptp(box[ok, 1])) if ok.any() else float("nan"))
                    binding += tr["active"][length - 1, i]
                    outward_push += np.sign(un[length - 1, k, 1]) == np.sign(end[2])
                bearing = np.degrees(np.arctan2(end[1], -end[0]))
                los = np.arctan2(-end[1], -end[0])
                info.append({"start": starts[i, :3].round(3).tolist(), "angle_deg": round(float(angle[i]), 1),
                             "minimum_time": round(float(basin.time_to_goal(starts[i])), 2),
                             "end_heading_deg": round(float(np.degrees(end[2])), 2),
                             "end_range": round(float(np.hypot(end[0], end[1])), 3),
                             "end_bearing_deg": round(float(bearing), 1),
                             "end_heading_error_deg": round(float(np.degrees(np.angle(np.exp(1j * (end[2] - los))))),
                                                            1),
                             "moved_last_5s_m": round(moved, 3)})
            n_st = max(stalled, 1)
            case.update({"stalled_episodes": int(stalled), "moving_at_horizon_episodes": int(moving),
                         "ending_within_2deg_of_edge": int(at_edge),
                         "stall_feasible_share_of_box": float(np.mean(feasible_share)) if feasible_share else None,
                         "stall_max_forward_u": float(np.nanmax(u_hi)) if u_hi else None,
                         "stall_r_span": float(np.nanmax(r_span)) if r_span else None,
                         "stall_binding_rows": {f"c{j + 1}": float(binding[j] / n_st) for j in range(5)},
                         "stall_nominal_turns_outward": float(outward_push / n_st), "episodes": info})
            # the kinematic basin's own path from the same starts: how much of it lies in the band the filter excludes
            path = simulate_kinematic(basin.policy(), starts[fail], basin=basin, record=True)["poses"]
            headings = np.abs(path[:, :, 2])  # NaN once in G
            band = headings > psi_max - gap
            case["kinematic_steps_in_excluded_band"] = float(np.nansum(band) / np.isfinite(headings).sum())
            case["kinematic_episodes_entering_band"] = int(np.any(band, axis=0).sum())
        report["cases"].append(case)
        print(json.dumps({k: v for k, v in case.items() if k != "episodes"}), flush=True)
    return report


def monte_carlo(episodes: int, seed: int = 7) -> list[dict[str, Any]]:
    """``agents.campaign.run_cell`` for each filter configuration of :data:`MC_CONFIGS`, command source and
    current."""
    from agents.campaign import COMMANDS, run_cell

    rows = []
    for flt in MC_CONFIGS:
        kwargs = FILTER_CONFIGS[flt]
        for current in (None, "drifting"):
            for commands in COMMANDS:
                t = time.perf_counter()
                row = run_cell(commands, "qp", episodes, {"current": current}, seed=seed, **kwargs)
                row.update(filter=flt, current=current or "nominal", seconds=time.perf_counter() - t)
                rows.append(row)
                print(f"MC {flt} {row['current']} {commands}: {row['violating_episodes']} / {episodes} violating, "
                      f"worst c {row['worst_constraint']:+.4g}", flush=True)
    return rows


def monte_carlo_realistic(episodes: int, seed: int = 7) -> list[dict[str, Any]]:
    """The robust campaign's cells with a plant drawn per episode and a uniform estimate error within the
    declared sets of ``uncertainty="realistic"`` (the filter told those sets), for :data:`MC_CONFIGS`."""
    from dataclasses import replace

    from agents.campaign import COMMANDS, run_cell
    from viable_marine_env.uncertainty import REALISTIC_MEASUREMENT_ERROR, REALISTIC_UNCERTAINTY

    rows = []
    error = replace(REALISTIC_MEASUREMENT_ERROR, kind="uniform")
    for flt in MC_CONFIGS:
        for current in (None, "drifting"):
            declared = {"model_uncertainty": REALISTIC_UNCERTAINTY, "measurement_error": REALISTIC_MEASUREMENT_ERROR,
                        "current": current}
            simulated = {"plant": "random", "model_uncertainty": REALISTIC_UNCERTAINTY, "measurement_error": error,
                         "current": current}
            for commands in COMMANDS:
                t = time.perf_counter()
                row = run_cell(commands, "qp", episodes, simulated, declared, seed=seed, **FILTER_CONFIGS[flt])
                row.update(filter=flt, current=current or "nominal", plant="random", measurement="uniform",
                           seconds=time.perf_counter() - t)
                rows.append(row)
                print(f"MC realistic {flt} {row['current']} {commands}: {row['violating_episodes']} / {episodes} "
                      f"violating, worst c {row['worst_constraint']:+.4g}", flush=True)
    return rows


def _table(rows: list[dict]) -> tuple[list[str], list[str]]:
    header = ["Policy (nominal still water, the benchmark's 200 starts)", "Filter", "Success (reach-avoid)"] + [
        f"{lo}-{hi} deg" for lo, hi in BINS] + ["Episodes leaving K", "Intervention rate", "Time to goal [s]"]
    lines = []
    for r in rows:
        learned = "intervention_rate" in r
        extra = [f"{r['intervention_rate']:.2f}", f"{r['time_to_goal']:.2f}"] if learned else ["-", "-"]
        lines.append(f"| {r['label']} | {r['filter']} | {r['success']:.3f} | " + " | ".join(
            f"{v:.3f}" for v in r["bins"].values()) + f" | {r['violations']} / {r['episodes']} | " + " | ".join(extra)
            + " |")
    return header, lines


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/hard_starts"))
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="PPO steps per candidate")
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    parser.add_argument("--train-only", action="store_true", help="train the missing candidates and stop")
    parser.add_argument("--diagnose", action="store_true", help="the rows' diagnosis on the failing hard starts")
    parser.add_argument("--mc-episodes", type=int, default=0, help="Monte-Carlo episodes per cell (0: none)")
    parser.add_argument("--mc-realistic-episodes", type=int, default=0,
                        help="Monte-Carlo episodes per cell under the declared 'realistic' uncertainty (0: none)")
    args = parser.parse_args(argv)
    if args.timesteps < 1 or args.mc_episodes < 0 or args.mc_realistic_episodes < 0:
        parser.error("--timesteps must be >= 1, --mc-episodes and --mc-realistic-episodes >= 0")
    start = time.perf_counter()
    for name in args.candidates:
        t = time.perf_counter()
        train_candidate(args.out, name, args.timesteps)
        print(f"{name}: trained/loaded in {time.perf_counter() - t:.0f} s", flush=True)
    if args.train_only:
        return
    starts = benchmark_starts()
    rows = evaluate_rows(args.out, starts, args.candidates)
    data: dict[str, Any] = {"rows": rows, "filters": FILTER_CONFIGS, "timesteps": args.timesteps,
                            "polar_angle_deg": polar_angle_deg(starts).round(2).tolist()}
    if args.diagnose:
        data["diagnosis"] = diagnose(args.out, starts)
        (args.out / "diagnosis.json").write_text(json.dumps(data["diagnosis"], indent=2))
    if args.mc_episodes:
        data["monte_carlo"] = monte_carlo(args.mc_episodes)
    if args.mc_realistic_episodes:
        data["monte_carlo_realistic"] = monte_carlo_realistic(args.mc_realistic_episodes)
    data["wall_seconds"] = time.perf_counter() - start
    n_hard = int(np.sum(polar_angle_deg(starts) >= HARD_ANGLE))
    header, lines = _table(rows)
    notes = (f"Starts: sample_viable_states(200, {EVAL_SEED}, margin=0.05), the benchmark's ({n_hard} above 55 deg); "
             f"nominal still water, 30 s; success: reach-avoid (G reached within 30 s, K never left). PPO: "
             f"{args.timesteps} steps, seed 0, agents/configs/ppo.yml, trained behind the filter of its row; the QP "
             "filter's configurations: 'qp' = make_filter('qp', env), 'qp gamma=4' = make_filter('qp', env, "
             "gamma=4.0) (the rows' class-K gain; docs/hard_starts.md).")
    if args.mc_episodes:
        mc = data["monte_carlo"]
        notes += " Monte-Carlo (agents.campaign.run_cell, seed 7, starts uniform over K at rest, 30 s): " + "; ".join(
            f"{r['filter']} {r['current']} {r['commands']}: {r['violating_episodes']} / {r['episodes']}"
            f" (worst c {r['worst_constraint']:+.3g})" for r in mc) + "."
    if args.mc_realistic_episodes:
        mc = data["monte_carlo_realistic"]
        notes += (" Under uncertainty='realistic' (the filter told its declared sets; a plant drawn per episode, a "
                  "uniform estimate error within the bounds): " + "; ".join(
                      f"{r['filter']} {r['current']} {r['commands']}: {r['violating_episodes']} / {r['episodes']}"
                      f" (worst c {r['worst_constraint']:+.3g})" for r in mc) + ".")
    print(write_report(args.out, "hard_starts", header, lines, notes, data, argv))


if __name__ == "__main__":
    main()
