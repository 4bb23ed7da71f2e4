"""The benchmark of filtered vs unfiltered policies (SPEC §7): train, evaluate, tabulate, plot.

    python -m agents.benchmark --quick --out results/quick          # a few minutes: the README's main job
    python -m agents.benchmark --out results/full --workers 2        # the full grid (see the README for its time)
    python -m agents.benchmark --out results/full --ray              # the same grid on a Ray cluster

The grid is policies x filter modes x nominal/current x seeds. Policies: the paper's convergent law,
its switching law, the convergent law behind the QP filter, and for each learned algorithm (PPO, SAC
by default) the agent trained without the filter, trained with it in the loop, and trained without
then deployed behind it. Every policy runs on the same fixed, seeded starts in K. Learned rows are
mean +- std over training seeds. Writes ``table.md`` / ``table.csv`` / ``table.json`` and the plots
(``learning_curves.png``, ``success_vs_violation.png``, ``trajectories.png``) into ``--out``.

Jobs fan out over local processes (``--workers``) or, with ``--ray``, over Ray tasks (``ray.init``
with ``--ray-address``, e.g. an existing cluster); the jobs are the same functions either way.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TrainJob", "EvalJob", "build_grid", "run_benchmark", "main", "COLUMNS"]

EVAL_SEED = 1000  # the starts of every evaluation: sample_viable_states(episodes, 1000, margin=0.05)

#: the table's columns: (key, header in words)
COLUMNS = [
    ("policy", "Policy"),
    ("scenario", "Scenario"),
    ("seeds", "Seeds"),
    ("success_rate", "Success rate (in G at the end)"),
    ("violation_rate", "Violation rate (episodes leaving K)"),
    ("mean_worst_constraint", "Mean worst c_j"),
    ("time_to_goal", "Time to goal [s]"),
    ("return", "Return"),
    ("intervention_rate", "Filter intervention rate (steps)"),
    ("correction", "Mean correction norm"),
]
METRICS = [key for key, _ in COLUMNS[3:]]


@dataclass(frozen=True)
class TrainJob:
    """One training run of :func:`agents.train.train`."""

    algo: str
    filter_kind: str
    scenario: str
    seed: int
    timesteps: int
    out: str
    n_envs: int | None = None


@dataclass(frozen=True)
class EvalJob:
    """One evaluation of :func:`agents.evaluate.evaluate`, labelled for the table."""

    label: str
    policy: str
    filter_kind: str
    scenario: str
    seed: int
    episodes: int
    learned: bool = False
    hyper: dict = field(default_factory=dict, hash=False, compare=False)


def _run_train(job: TrainJob) -> str:
    from .train import train

    train(job.algo, job.filter_kind, job.seed, job.timesteps, job.n_envs, job.scenario, out=job.out)
    return job.out


def _run_eval(job: EvalJob) -> dict[str, Any]:
    from .evaluate import evaluate

    _, summary = evaluate(job.policy, job.filter_kind, job.scenario, job.episodes, EVAL_SEED)
    return {**asdict(job), **summary}


def build_grid(out: Path, quick: bool = False, algos=("ppo", "sac"), seeds=(0, 1, 2), scenarios=("nominal", "current"),
               timesteps: dict | None = None, episodes: int | None = None) -> tuple[list[TrainJob], list[EvalJob]]:
    """The training and evaluation jobs of the grid (``quick``: PPO, one seed, short trainings)."""
    if episodes is not None and (isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1):
        raise ValueError(f"episodes={episodes!r} is not allowed: episodes must be an integer >= 1 (None: the default)")
    if quick:
        algos, seeds, scenarios = ("ppo",), (0,), tuple(scenarios)
        timesteps = {"ppo": 150_000, **(timesteps or {})}
        episodes = 50 if episodes is None else episodes
    timesteps = {"ppo": 1_000_000, "sac": 300_000, "td3": 300_000, **(timesteps or {})}
    episodes = 200 if episodes is None else episodes
    trains, evals = [], []
    for scenario in scenarios:
        evals += [
            EvalJob("convergent law (17)", "analytic:convergent", "none", scenario, 0, episodes),
            EvalJob("switching law (26), the paper's filter", "analytic:switching", "none", scenario, 0, episodes),
            EvalJob("convergent law + QP filter", "analytic:convergent", "qp", scenario, 0, episodes),
        ]
        for algo in algos:
            name = algo.upper()
            for seed in seeds:
                runs = {}
                for flt in ("none", "qp"):
                    run = out / "runs" / f"{algo}_{flt}_{scenario}_s{seed}"
                    trains.append(TrainJob(algo, flt, scenario, seed, int(timesteps[algo]), str(run)))
                    runs[flt] = str(run / "model.zip")
                evals += [
                    EvalJob(f"{name} trained without filter", runs["none"], "none", scenario, seed, episodes, True),
                    EvalJob(f"{name} trained with QP filter", runs["qp"], "qp", scenario, seed, episodes, True),
                    EvalJob(f"{name} trained without, deployed with QP filter", runs["none"], "qp", scenario, seed,
                            episodes, True),
                ]
    return trains, evals


def _execute(function, jobs, workers: int, use_ray: bool, ray_address: str | None):
    if not jobs:
        return []
    if use_ray:
        try:
            import ray
        except ImportError:
            raise SystemExit("--ray needs Ray: pip install 'viable-marine[distributed]'") from None
        if not ray.is_initialized():
            ray.init(address=ray_address, ignore_reinit_error=True, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(function)
        return ray.get([remote.remote(job) for job in jobs])
    if workers <= 1:
        return [function(job) for job in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(function, jobs))


def _aggregate(rows: list[dict]) -> list[dict]:
    """Mean and std over seeds of each (policy, scenario)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["label"], row["scenario"]), []).append(row)
    table = []
    for (label, scenario), items in groups.items():
        entry = {"policy": label, "scenario": scenario, "seeds": len(items), "learned": items[0]["learned"]}
        for key in METRICS:
            values = np.array([item[key] for item in items], dtype=float)
            finite = values[np.isfinite(values)]
            entry[key] = float(finite.mean()) if finite.size else float("nan")
            entry[f"{key}_std"] = float(finite.std()) if finite.size > 1 else 0.0
        table.append(entry)
    return table


def _fmt(entry: dict, key: str) -> str:
    value = entry[key]
    if isinstance(value, str) or key == "seeds":
        return str(value)
    if not math.isfinite(value):
        return "n/a"
    digits = 3 if key in ("success_rate", "violation_rate", "intervention_rate") else 2
    if key == "mean_worst_constraint":
        digits = 4
    text = f"{value:.{digits}f}"
    if entry.get("learned") and entry["seeds"] > 1:
        text += f" ± {entry[f'{key}_std']:.{digits}f}"
    return text


def write_tables(table: list[dict], out: Path, meta: dict) -> None:
    """``table.md`` (headers in words), ``table.csv`` and ``table.json``."""
    lines = ["| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for entry in table:
        lines.append("| " + " | ".join(_fmt(entry, key) for key, _ in COLUMNS) + " |")
    notes = [
        "",
        f"Evaluation: {meta['episodes']} episodes per row and seed from the same seeded starts in K "
        f"(sample_viable_states({meta['episodes']}, {EVAL_SEED}, margin=0.05)); horizon 30 s; 'current' is a "
        "drifting Gauss-Markov current of speed <= 0.05 m/s (directions away from the wall). Learned rows: "
        "mean ± std over training seeds. Success: in G (on the goal circle within 5 cm, +r_b under a current, "
        "facing the target within 0.1 rad) at the end of the episode; time to goal: first entry, successful "
        "episodes only; worst c_j is capped at 1 in the mean (a run leaving through the domain sends tan to inf).",
        f"Command: `{meta['command']}` ({meta['wall_seconds'] / 60:.1f} min on this machine"
        + (f", resumed: {meta['trained']} of {len(meta['trainings'])} trainings ran in this call" if
           meta.get("trained", 0) < len(meta.get("trainings", [])) else "")
        + (f"; training compute of the grid, summed over runs: {meta['train_seconds_total'] / 60:.1f} min"
           if meta.get("train_seconds_total") else "") + ").",
    ]
    (out / "table.md").write_text("\n".join(lines + notes) + "\n")
    import csv

    keys = ["policy", "scenario", "seeds"] + [k for m in METRICS for k in (m, f"{m}_std")]
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(table)
    (out / "table.json").write_text(json.dumps({"meta": meta, "rows": table}, indent=2))


def _pyplot():
    """matplotlib's pyplot on the file backend (the benchmark runs headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path, dpi: int) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def _learning_curves(trains: list[TrainJob], out: Path) -> None:
    plt = _pyplot()
    import pandas as pd

    groups: dict[tuple, list] = {}
    for job in trains:
        path = Path(job.out) / "progress.csv"
        frame = pd.read_csv(path) if path.is_file() else None
        if frame is not None and len(frame) >= 2:  # a run too short to finish episodes has no curve
            groups.setdefault((job.algo, job.filter_kind, job.scenario), []).append(frame.astype(float))
    if not groups:  # keep the set of outputs fixed: say why there is no curve
        fig, ax = plt.subplots(figsize=(6, 2))
        ax.text(0.5, 0.5, "no training run logged a finished episode", ha="center", va="center")
        ax.axis("off")
        fig.savefig(out / "learning_curves.png", dpi=110)
        plt.close(fig)
        return
    scenarios = sorted({k[2] for k in groups})
    fig, axes = plt.subplots(2, len(scenarios), figsize=(6 * len(scenarios), 7), squeeze=False)
    for col, scenario in enumerate(scenarios):
        for (algo, flt, sc), frames in sorted(groups.items()):
            if sc != scenario:
                continue
            label = f"{algo.upper()} {'with' if flt != 'none' else 'without'} filter"
            for row, key in enumerate(("ep_rew_mean", "violation_rate")):
                grid = np.linspace(0, min(f["timesteps"].max() for f in frames), 60)
                curves = np.array([np.interp(grid, f["timesteps"], f[key]) for f in frames])
                ax = axes[row, col]
                line, = ax.plot(grid, curves.mean(0), label=label)
                ax.fill_between(grid, curves.mean(0) - curves.std(0), curves.mean(0) + curves.std(0),
                                color=line.get_color(), alpha=0.2)
                ax.set_xlabel("timesteps")
                ax.set_ylabel("episode return" if row == 0 else "cost: episodes leaving K")
                ax.set_title(f"{scenario}")
        axes[0, col].legend(fontsize=8)
    fig.suptitle("Learning curves (mean ± std over seeds): return, and the share of episodes leaving K")
    _save(plt, fig, out / "learning_curves.png", dpi=110)


def _success_vs_violation(rows: list[dict], out: Path) -> None:
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(8, 5.5))
    labels = sorted({r["label"] for r in rows})
    colors = plt.cm.tab10(np.linspace(0, 1, max(len(labels), 1)))
    for color, label in zip(colors, labels):
        for scenario, marker in (("nominal", "o"), ("current", "^")):
            pts = [(r["violation_rate"], r["success_rate"]) for r in rows if r["label"] == label and
                   r["scenario"] == scenario]
            if pts:
                v, s = np.array(pts).T
                ax.scatter(v, s, color=color, marker=marker, alpha=0.8,
                           label=label if scenario == "nominal" else None)
    ax.set_xlabel("violation rate (episodes leaving K)")
    ax.set_ylabel("success rate (in G at the end)")
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.03, 1.03)
    ax.legend(fontsize=7, loc="center right")
    ax.set_title("Success vs violation per policy and seed (o nominal, ^ current)")
    _save(plt, fig, out / "success_vs_violation.png", dpi=110)


def _trajectories(evals: list[EvalJob], out: Path) -> None:
    plt = _pyplot()

    from safety_filter import QPSafetyFilter, VectorSafetyFilterWrapper
    from viable_marine_env import ViableMarineVectorEnv
    from viable_marine_env.plotting import draw_scene, plot_path
    from viable_marine_env.viability import sample_viable_states

    from .evaluate import load_policy
    from .rollout import run_episodes

    picks = {}
    for job in evals:
        if job.scenario == "nominal" and job.seed == 0 and job.label not in picks:
            picks[job.label] = job
    wanted = [label for label in picks if "deployed" not in label][:6]
    starts = sample_viable_states(3, EVAL_SEED + 1, margin=0.1)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    for ax, label in zip(axes.ravel(), wanted):
        job = picks[label]
        base = ViableMarineVectorEnv(len(starts))
        env = base if job.filter_kind == "none" else VectorSafetyFilterWrapper(base, QPSafetyFilter.from_env(base))
        res = run_episodes(env, load_policy(job.policy, base), starts, record=("state",))
        draw_scene(ax, base.config.sensor, base.config.task, xlim=(-1.7, 0.15), ylim=(-1.6, 1.6))
        for i in range(len(starts)):
            states = res.traces["state"][: int(res.length[i]), i]
            plot_path(ax, np.vstack([starts[i:i + 1], states]), sensor=base.config.sensor, views=4)
        ax.set_title(f"{label}\nleft K: {int(res.violated.sum())}/3, in G: {int(res.success.sum())}/3", fontsize=9)
    for ax in axes.ravel()[len(wanted):]:
        ax.axis("off")
    fig.suptitle("Sample trajectories from the same three starts, with the field-of-view wedges")
    _save(plt, fig, out / "trajectories.png", dpi=100)


def _train_seconds(trains: list[TrainJob]) -> float:
    """Wall seconds of the grid's trainings, read from each run's ``config.yaml`` (also when resumed)."""
    import yaml

    total = 0.0
    for job in trains:
        config = Path(job.out) / "config.yaml"
        if config.is_file():
            total += float((yaml.safe_load(config.read_text()) or {}).get("train_seconds", 0.0))
    return total


def model_zip_problem(path: Path) -> str | None:
    """Why ``path`` is not a complete SB3 model (None if it is one): not a zip, a failed CRC, or no ``data`` /
    ``policy.pth`` entry (a truncated save, e.g. of a run killed before saves became atomic)."""
    try:
        with zipfile.ZipFile(path) as archive:
            broken = archive.testzip()
            names = set(archive.namelist())
    except (zipfile.BadZipFile, OSError) as error:
        return f"not a readable zip ({error})"
    if broken is not None:
        return f"entry {broken!r} fails its CRC"
    missing = {"data", "policy.pth"} - names
    return f"no {sorted(missing)} entries" if missing else None


def _trained(job: TrainJob) -> bool:
    """Whether a resumed grid may skip ``job``: its ``model.zip`` exists and is complete. A corrupt one is
    reported on stderr and the run is trained again (its folder's files are overwritten)."""
    path = Path(job.out) / "model.zip"
    if not path.is_file():
        return False
    problem = model_zip_problem(path)
    if problem is not None:
        print(f"benchmark: {path} is corrupt ({problem}): training {job.out} again", file=sys.stderr)
    return problem is None


def run_benchmark(out: Path, quick: bool = False, workers: int = 1, use_ray: bool = False,
                  ray_address: str | None = None, command: str = "", **grid_options) -> list[dict]:
    """Train and evaluate the grid, write the tables and plots; returns the aggregated rows."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    trains, evals = build_grid(out, quick, **grid_options)
    todo = [job for job in trains if not _trained(job)]  # resumable: finished runs (a complete model.zip) are kept
    _execute(_run_train, todo, workers, use_ray, ray_address)
    rows = _execute(_run_eval, evals, workers, use_ray, ray_address)
    (out / "evaluations.json").write_text(json.dumps(rows, indent=2, default=str))
    table = _aggregate(rows)
    meta = {"command": command or "python -m agents.benchmark", "episodes": evals[0].episodes if evals else 0,
            "wall_seconds": time.perf_counter() - start, "quick": quick,
            "trainings": [asdict(job) for job in trains], "trained": len(todo),
            "train_seconds_total": _train_seconds(trains)}
    write_tables(table, out, meta)
    _learning_curves(trains, out)
    _success_vs_violation(rows, out)
    _trajectories(evals, out)
    return table


def _positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (argparse names the flag in its error)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be >= 1")
    return value


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="agents.benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="PPO only, one seed, short trainings, 50 episodes")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--workers", type=int, default=1, help="local processes")
    parser.add_argument("--ray", action="store_true", help="run the jobs as Ray tasks")
    parser.add_argument("--ray-address", default=None, help="address of an existing Ray cluster")
    parser.add_argument("--algos", nargs="+", default=["ppo", "sac"], choices=["ppo", "sac", "td3"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--scenarios", nargs="+", default=["nominal", "current"], choices=["nominal", "current"])
    parser.add_argument("--timesteps", nargs="*", default=[], help="per algorithm, e.g. ppo=1000000 sac=300000")
    parser.add_argument("--episodes", type=_positive_int, default=None,
                        help="evaluation episodes per row and seed (>= 1)")
    args = parser.parse_args(argv)
    timesteps = {}
    for item in args.timesteps:
        algo, _, value = item.partition("=")
        if not value:
            raise SystemExit(f"--timesteps entries are algo=N, got {item!r}")
        timesteps[algo] = int(float(value))
        if timesteps[algo] < 1:
            raise SystemExit(f"--timesteps {item!r} is not allowed: the number of steps must be >= 1")
    if args.workers < 1:
        raise SystemExit("--workers must be >= 1")
    command = "python -m agents.benchmark " + " ".join(sys.argv[1:] if argv is None else argv)
    table = run_benchmark(args.out, args.quick, args.workers, args.ray, args.ray_address, command.strip(),
                          algos=tuple(args.algos), seeds=tuple(args.seeds), scenarios=tuple(args.scenarios),
                          timesteps=timesteps, episodes=args.episodes)
    print((args.out / "table.md").read_text())
    del table


if __name__ == "__main__":
    main()
