"""The reach-avoid yardstick campaign: capture basin, grid refinement, simulation checks, viability kernel.

    python -m scripts.reachability --out results/reachability            # about 15 min on this machine
    python -m scripts.reachability --out results/reachability --quick    # coarse grids only, a few minutes

Computes (see docs/reachability.md):

1. the still-water capture basin of G in K on the coarse and the fine grid (cold compute and cached call
   times), the minimum time of the benchmark's 200 starts (``sample_viable_states(200, 1000, margin=0.05)``)
   by polar angle, and whether the two grids classify the starts alike;
2. the basin's policy on those starts in the kinematic model, in the real env (the autopilot's lag, sway;
   no filter: the gap between the kinematic basin and the vehicle, measured), and behind the QP filter
   (which rows are active in the episodes that fail);
3. under an unknown current of 0.05 m/s: the robust basin on three grids (the refinement study), and a
   simulation check of its classification (the basin policy against the worst current in the kinematic
   model, and against constant currents in eight directions);
4. the robust viability kernel at 0.05 m/s (share of K), and the share of kernel starts at rest from which
   the QP filter keeps every episode in K (constant currents of 0.05 m/s in eight directions, nominal
   command zero and adversarial).

Writes ``table.md`` and ``table.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from agents.benchmark import EVAL_SEED
from agents.policies import AdversarialPolicy
from agents.rollout import run_episodes
from safety_filter import QPSafetyFilter, VectorSafetyFilterWrapper
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.reachability import CaptureBasin, ViabilityKernel, simulate_kinematic
from viable_marine_env.viability import CONSTRAINT_NAMES, sample_viable_states

from ._report import first_violated_counts, first_violated_text, write_report
from .benchmark_starts import BINS, polar_angle_deg

DIRECTIONS = np.deg2rad(np.arange(0, 360, 45))


def _by_bin(values: np.ndarray, angle: np.ndarray, fn) -> list[str]:
    out = []
    for lo, hi in BINS:
        m = (angle >= lo) & (angle < hi)
        out.append(fn(values[m]) if m.any() else "-")
    return out


def _real_env_run(basin: CaptureBasin, starts: np.ndarray, filtered: bool):
    base = ViableMarineVectorEnv(len(starts))
    env = VectorSafetyFilterWrapper(base, QPSafetyFilter.from_env(base)) if filtered else base
    active_rows = np.zeros((len(starts), len(CONSTRAINT_NAMES)))

    def count(step):
        flt = step["info"].get("safety_filter")
        if flt is not None:
            active_rows[:] += (flt["active_rows"] & step["active"][:, None])

    res = run_episodes(env, basin.policy(), starts, callback=count)
    return res, active_rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/reachability"))
    parser.add_argument("--quick", action="store_true", help="coarse grids only")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--cache", default=None, help="cache directory (default: $VIABLE_MARINE_CACHE or ~/.cache)")
    args = parser.parse_args(argv)
    cache = True if args.cache is None else args.cache
    wall = time.perf_counter()
    fine = "coarse" if args.quick else "fine"
    lines, data = [], {}
    starts = sample_viable_states(args.episodes, EVAL_SEED, margin=0.05)
    angle = polar_angle_deg(starts)

    # 1. still water: timing, the starts' minimum times, coarse vs fine
    basins, timing = {}, {}
    for res in dict.fromkeys(["coarse", fine]):
        cold = CaptureBasin.compute(resolution=res, cache=False, progress=False)
        basins[res] = CaptureBasin.compute(resolution=res, cache=cache, progress=False)  # fills the cache
        t1 = time.perf_counter()
        CaptureBasin.compute(resolution=res, cache=cache, progress=False)
        timing[res] = {"compute_s": cold.info["seconds"], "cached_call_s": time.perf_counter() - t1,
                       "shape": cold.info["shape"], "sweeps": cold.info["sweeps"], "memory_MB": cold.info["memory_MB"],
                       "share_of_K_30s": cold.share_of_K(30.0)}
    b = basins[fine]
    T = b.time_to_goal(starts)
    T_coarse = basins["coarse"].time_to_goal(starts)
    agree = float(((T <= 30) == (T_coarse <= 30)).mean())
    for res, tm in timing.items():
        lines.append(f"| still water, grid {res} {tuple(tm['shape'])} | compute {tm['compute_s']:.1f} s "
                     f"({tm['sweeps']} sweeps, {tm['memory_MB']:.0f} MB), cached call {tm['cached_call_s'] * 1e3:.0f} ms; "
                     f"share of K reachable within 30 s: {tm['share_of_K_30s']:.4f} | " + " | ".join([""] * len(BINS)) + " |")
    fmt_t = lambda v: f"{np.mean(v):.2f} / {np.max(v):.2f}"  # noqa: E731
    lines.append(f"| minimum time T of the starts, mean / max [s] ({fine}) | reachable within 30 s: {np.mean(T <= 30):.3f}; "
                 f"coarse and {fine} grids classify {agree:.3f} of the starts alike; mean / max T {fmt_t(T)} | "
                 + " | ".join(_by_bin(T, angle, fmt_t)) + " |")
    data["still_water"] = {"timing": timing, "T": T.tolist(), "T_coarse": T_coarse.tolist(), "agree": agree}

    # 2. the basin policy: kinematic, real env, behind the QP filter
    kin = simulate_kinematic(b.policy(), starts, 30.0)
    rate = lambda v: f"{np.mean(v):.3f}"  # noqa: E731
    lines.append(f"| basin policy, kinematic model: reach G without leaving K | {kin['reached'].mean():.3f} | "
                 + " | ".join(_by_bin(kin["reached"], angle, rate)) + " |")
    data["policy_kinematic"] = {"reached": kin["reached"].tolist(), "time_to_goal": kin["time_to_goal"].tolist()}
    for filtered in (False, True):
        res, rows = _real_env_run(b, starts, filtered)
        label = "behind the QP filter" if filtered else "no filter (lag and sway: the gap to the kinematic basin)"
        ok = res.success & ~res.violated
        gap = res.time_to_goal[ok & np.isfinite(T)] - T[ok & np.isfinite(T)]
        steps = max(res.length.sum(), 1)
        text = (f"success {res.success.mean():.3f}, left K {res.violated.mean():.3f} "
                f"({first_violated_text(first_violated_counts(res.first_violated))})")
        if filtered:
            fail = ~res.success
            share = rows[fail].sum(axis=0) / max(res.length[fail].sum(), 1)
            text += (f", intervention {res.interventions.sum() / steps:.2f} of the steps; in the failing episodes the "
                     "rows active on a share of the steps: "
                     + ", ".join(f"{CONSTRAINT_NAMES[j].split('_')[0]} {share[j]:.2f}" for j in range(len(share))))
        text += f"; time to goal minus T, mean / max [s]: {gap.mean():.2f} / {gap.max():.2f}" if gap.size else ""
        lines.append(f"| basin policy, real env, {label} | {text} | "
                     + " | ".join(_by_bin(res.success, angle, rate)) + " |")
        data[f"policy_real_{'qp' if filtered else 'none'}"] = {
            "success": res.success.tolist(), "violated": res.violated.tolist(),
            "time_to_goal": res.time_to_goal.tolist(), "interventions": res.interventions.tolist(),
            "length": res.length.tolist(), "active_rows": rows.tolist(),
            "failing_starts": starts[~res.success, :3].tolist()}

    # 3. under an unknown current of 0.05 m/s: refinement study and simulation check
    refine = ["coarse"] if args.quick else ["coarse", "medium", "fine"]
    robust = {}
    for res in refine:
        rb = CaptureBasin.compute(resolution=res, current_bound=0.05, cache=cache, progress=False)
        Tr = rb.time_to_goal(starts)
        robust[res] = rb
        lines.append(f"| worst-case current 0.05 m/s, grid {res} {tuple(rb.info['shape'])}: share of K robustly "
                     f"reachable within 60 s / 30 s | {rb.share_of_K(60.0):.4f} / {rb.share_of_K(30.0):.4f}; starts "
                     f"within 30 s {np.mean(Tr <= 30):.3f}, mean T {np.mean(Tr[np.isfinite(Tr)]):.2f} s "
                     f"({rb.info['seconds']:.0f} s compute) | " + " | ".join(_by_bin(Tr, angle, fmt_t)) + " |")
        data[f"robust_{res}"] = {"share_of_K_60": rb.share_of_K(60.0), "share_of_K_30": rb.share_of_K(30.0),
                                 "T": Tr.tolist(), "info": rb.info}
    rb = robust[refine[-1]]
    worst = simulate_kinematic(rb.policy(), starts, 30.0, current=("worst", 0.05), basin=rb)
    lines.append(f"| robust basin policy ({refine[-1]}), kinematic model, worst current 0.05 m/s (it answers the "
                 f"command) | {worst['reached'].mean():.3f} (left K {worst['left_K'].mean():.3f}) | "
                 + " | ".join(_by_bin(worst["reached"], angle, rate)) + " |")
    const = np.stack([simulate_kinematic(rb.policy(), starts, 30.0, current=(0.05, beta))["reached"]
                      for beta in DIRECTIONS])
    lines.append(f"| robust basin policy ({refine[-1]}), kinematic model, constant current 0.05 m/s in 8 directions "
                 f"(share of start x direction) | {const.mean():.3f}, every direction: {const.all(axis=0).mean():.3f} | "
                 + " | ".join(_by_bin(const.all(axis=0), angle, rate)) + " |")
    # the nodes of K the grid calls not robustly reachable: does the policy reach G from them anyway?
    nodes = rb.grid.nodes()
    from viable_marine_env.reachability import k_margin  # the same margin of K as the grid's

    in_k = k_margin(nodes, rb.problem) >= 0
    outside = nodes[in_k & ~np.isfinite(rb.time.ravel())]
    rng = np.random.default_rng(0)
    probe = outside[rng.choice(len(outside), min(200, len(outside)), replace=False)] if len(outside) else outside
    if len(probe):
        # the still-water basin's policy (it has a finite time there), against the current that maximises that time
        pw = simulate_kinematic(b.policy(), probe, 60.0, current=("worst", 0.05), basin=b)
        p0 = simulate_kinematic(b.policy(), probe, 60.0)
        lines.append(f"| {len(probe)} nodes of K the {refine[-1]} grid classifies as not robustly reachable: the "
                     f"basin policy reaches G against the worst current / in still water | "
                     f"{pw['reached'].mean():.3f} / {p0['reached'].mean():.3f} | " + " | ".join([""] * len(BINS)) + " |")
        data["probe_outside"] = {"reached_worst": pw["reached"].tolist(), "reached_still": p0["reached"].tolist(),
                                 "states": probe.tolist()}
    data["robust_sim"] = {"worst": worst["reached"].tolist(), "constant": const.tolist()}

    # 4. the robust viability kernel and the QP filter's share of it
    kern_res = "coarse" if args.quick else "medium"
    kern = ViabilityKernel.compute(resolution=kern_res, current_bound=0.05, horizon=30.0, cache=cache, progress=False)
    kern_starts = sample_viable_states(4 * args.episodes, EVAL_SEED + 7, margin=0.0)
    inside = kern.contains(kern_starts)
    ks = kern_starts[inside][: args.episodes]
    kept = {}
    # the zero command for every sub-env, with SB3's predict signature
    zero_command = SimpleNamespace(predict=lambda obs, state=None, **_: (np.zeros((len(obs), 2), np.float32), state))
    for name, policy in (("zero command", zero_command), ("adversarial command", None)):
        stays = []
        for beta in DIRECTIONS:
            base = ViableMarineVectorEnv(len(ks), current=(0.05, float(beta)))
            env = VectorSafetyFilterWrapper(base, QPSafetyFilter.from_env(base))
            pol = policy if policy is not None else AdversarialPolicy(base.config.sensor)
            res = run_episodes(env, pol, ks)
            stays.append(~res.violated)
        kept[name] = np.stack(stays)
    lines.append(f"| robust viability kernel at 0.05 m/s ({kern_res}, 30 s): share of K (nodes; uniform starts at rest) | "
                 f"{kern.share_of_K():.4f}; {inside.mean():.4f} of {len(kern_starts)} uniform starts in K "
                 f"({kern.info['sweeps']} sweeps, converged: {kern.info['converged']}) | "
                 + " | ".join([""] * len(BINS)) + " |")
    # the filter's invariant set is {h <= 0} (h = c + tau (c' + worst current)): at rest near a boundary the
    # worst current can carry the vehicle out before its lagging velocities answer (the kinematic kernel
    # ignores the lag), so its guarantee is for the starts with h <= 0
    barrier = QPSafetyFilter.from_env(ViableMarineVectorEnv(1, current=(0.05, 0.0))).model.rows(ks).barrier
    invariant = barrier.max(axis=1) <= 0.0
    for name, st in kept.items():
        every = st.all(axis=0)
        lines.append(f"| QP filter, {len(ks)} kernel starts at rest x 8 constant currents of 0.05 m/s, {name}: share "
                     f"of episodes kept in K (30 s) | {st.mean():.3f}; starts kept in K in every direction: "
                     f"{every.mean():.3f}; of the {int(invariant.sum())} starts in the filter's invariant set "
                     f"(h <= 0): {every[invariant].mean():.3f}; of the {int((~invariant).sum())} with h > 0: "
                     f"{every[~invariant].mean() if (~invariant).any() else float('nan'):.3f} | "
                     + " | ".join([""] * len(BINS)) + " |")
    data["kernel_invariant_starts"] = int(invariant.sum())
    data["kernel"] = {"share_of_K": kern.share_of_K(), "share_of_starts": float(inside.mean()), "info": kern.info,
                      "kept": {k: v.tolist() for k, v in kept.items()}}

    header = ["Quantity", "Result"] + [f"polar angle {lo}-{hi} deg (n = {int(((angle >= lo) & (angle < hi)).sum())})"
                                       for lo, hi in BINS]
    data["wall_seconds"] = time.perf_counter() - wall
    print(write_report(args.out, "reachability", header, lines,
                       f"Starts: sample_viable_states({args.episodes}, {EVAL_SEED}, margin=0.05), the benchmark's; "
                       "T: minimum time to reach G without leaving K (kinematic model); success: reach-avoid (G reached, K never left).",
                       data, argv))


if __name__ == "__main__":
    main()
