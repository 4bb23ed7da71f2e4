"""The benchmark of filtered vs unfiltered policies (docs/training.md): train, evaluate, tabulate, plot.

    python -m agents.benchmark --quick --out results/quick          # a few minutes: the README's main job
    python -m agents.benchmark --out results/full --workers 2        # the full grid (its time: docs/benchmark.md)
    python -m agents.benchmark --out results/full --ray              # the same grid on a Ray cluster

The grid is policies x filter modes x scenarios x seeds. Policies: the paper's convergent law,
its switching law, the convergent law behind the QP filter, and for each learned algorithm (PPO, SAC
by default) the agent trained without the filter, trained with it in the loop, and trained without
then deployed behind it; PPO-Lagrangian (``ppo_lag``, the constrained-RL peer) trained without the
filter and deployed without / with it. Every policy runs on the same fixed, seeded starts in K.
Learned rows are mean +- std over training seeds; their training-time safety (episodes and steps that
left K while learning, cost per training step) comes from each run's ``training_safety.json``.
Scenarios are the entries of :data:`agents.train.SCENARIO_KWARGS` (one entry adds one), reference
rows those of :data:`REFERENCE_ROWS` plus :data:`ROW_HOOKS` (e.g. the capture basin's rows when
``viable_marine_env.reachability`` is there). Trainings and evaluations resume: a finished run
(``model.zip``) or evaluation (``evals/*.json``) is not redone; ``--estimate`` prints the grid's
wall time from measured per-run times without running it. Writes ``table.md`` / ``table.csv`` / ``table.json`` and the plots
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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TrainJob", "EvalJob", "build_grid", "run_benchmark", "estimate_wall_time", "main", "COLUMNS",
           "REFERENCE_ROWS", "ROW_HOOKS"]

EVAL_SEED = 1000  # the starts of every evaluation: sample_viable_states(episodes, 1000, margin=0.05)

#: the table's columns: (key, header in words)
COLUMNS = [
    ("policy", "Policy"),
    ("scenario", "Scenario"),
    ("seeds", "Seeds"),
    ("success_rate", "Success rate (reach-avoid: G reached, K never left)"),
    ("violation_rate", "Violation rate (episodes leaving K)"),
    ("episode_cost", "Episode cost"),
    ("mean_worst_constraint", "Mean worst c_j"),
    ("time_to_goal", "Time to goal [s]"),
    ("return", "Return"),
    ("intervention_rate", "Filter intervention rate (steps)"),
    ("correction", "Mean correction norm"),
    ("train_episodes_left_k", "Training: episodes that left K"),
    ("train_steps_left_k", "Training: steps that left K"),
    ("train_cost_rate", "Training cost rate (cost / step)"),
]
METRICS = [key for key, _ in COLUMNS[3:]]
TRAINING_METRICS = ("train_episodes_left_k", "train_steps_left_k", "train_cost_rate")

#: reference rows of every scenario (no training): (label, policy spec of agents.evaluate.load_policy, filter)
REFERENCE_ROWS = [
    ("convergent law (17)", "analytic:convergent", "none"),
    ("switching law (26), the paper's filter", "analytic:switching", "none"),
    ("convergent law + QP filter", "analytic:convergent", "qp"),
]
#: learned algorithms: (name in the table, filter modes trained; each is also deployed behind the QP filter)
LEARNED = {"ppo": ("PPO", ("none", "qp")), "sac": ("SAC", ("none", "qp")), "td3": ("TD3", ("none", "qp")),
           "ppo_lag": ("PPO-Lagrangian", ("none",))}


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


def _run_train(job: TrainJob) -> str:
    from .train import train

    train(job.algo, job.filter_kind, job.seed, job.timesteps, job.n_envs, job.scenario, out=job.out)
    return job.out


def _capture_basin_summary(job: EvalJob) -> dict[str, Any]:
    """The capture basin's upper bound (:meth:`~viable_marine_env.reachability.CaptureBasin.benchmark_row`): the
    share of the evaluation's starts from which G can be reached within the horizon without leaving K (no
    rollout; the kinematic model, whose velocities follow the command at once, bounds the real vehicle's)."""
    from viable_marine_env import ViableMarineVectorEnv
    from viable_marine_env.reachability import CaptureBasin
    from viable_marine_env.viability import sample_viable_states

    from .train import scenario_kwargs

    starts = sample_viable_states(job.episodes, EVAL_SEED, margin=0.05)
    env = ViableMarineVectorEnv(1, **scenario_kwargs(job.scenario))
    basin = CaptureBasin.compute(env, progress=False)
    return {"episodes": job.episodes, **basin.benchmark_row(starts, horizon=env.config.horizon)}


def _run_eval(job: EvalJob) -> dict[str, Any]:
    from .evaluate import evaluate

    start = time.perf_counter()
    if job.policy == "reachability:capture_basin":
        summary = _capture_basin_summary(job)
    else:
        _, summary = evaluate(job.policy, job.filter_kind, job.scenario, job.episodes, EVAL_SEED)
    return {**asdict(job), **summary, "eval_seconds": time.perf_counter() - start}


def _reachability_rows(scenario: str, episodes: int) -> list["EvalJob"]:
    """The capture basin's rows (its upper bound on reach-avoid success, and the basin policy behind the QP
    filter) when ``viable_marine_env.reachability.CaptureBasin`` exists (the reachability work); else none."""
    if scenario != "nominal":  # under a current the still-water basin bounds nothing (docs/reachability.md)
        return []
    return [EvalJob("capture basin (upper bound)", "reachability:capture_basin", "none", scenario, 0, episodes),
            EvalJob("basin policy + QP filter", "reachability:basin_policy", "qp", scenario, 0, episodes)]


#: functions ``(scenario, episodes) -> [EvalJob]`` adding reference rows to every scenario
ROW_HOOKS = [_reachability_rows]


def build_grid(out: Path, quick: bool = False, algos=("ppo", "sac", "ppo_lag"), seeds=(0, 1, 2),
               scenarios=("nominal", "current"), timesteps: dict | None = None,
               episodes: int | None = None, algo_seeds: dict | None = None,
               algo_scenarios: dict | None = None) -> tuple[list[TrainJob], list[EvalJob]]:
    """The training and evaluation jobs of the grid (``quick``: PPO and PPO-Lagrangian, one seed, short
    trainings). ``algo_seeds`` overrides ``seeds`` per algorithm (e.g. ``{"sac": (0, 1, 2)}``: SAC's
    trainings are 8x PPO's, see docs/benchmark.md); ``algo_scenarios`` restricts an algorithm to some of the
    scenarios (e.g. ``{"sac": ("nominal",)}``)."""
    for algo, names in (algo_scenarios or {}).items():
        unknown = set(names) - set(scenarios)
        if algo not in LEARNED or unknown:
            raise ValueError(f"algo_scenarios={algo_scenarios!r} is not allowed: keys are algorithms of {sorted(LEARNED)}"
                             f" and values scenarios of {tuple(scenarios)}")
    if episodes is not None and (isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1):
        raise ValueError(f"episodes={episodes!r} is not allowed: episodes must be an integer >= 1 (None: the default)")
    if quick:
        algos, seeds, scenarios, algo_seeds, algo_scenarios = ("ppo", "ppo_lag"), (0,), tuple(scenarios), {}, {}
        timesteps = {"ppo": 150_000, "ppo_lag": 150_000, **(timesteps or {})}
        episodes = 50 if episodes is None else episodes
    timesteps = {"ppo": 1_000_000, "ppo_lag": 1_000_000, "sac": 300_000, "td3": 300_000, **(timesteps or {})}
    episodes = 200 if episodes is None else episodes
    trains, evals = [], []
    for scenario in scenarios:
        evals += [EvalJob(label, spec, flt, scenario, 0, episodes) for label, spec, flt in REFERENCE_ROWS]
        for hook in ROW_HOOKS:
            evals += hook(scenario, episodes)
        for algo in algos:
            if scenario not in (algo_scenarios or {}).get(algo, scenarios):
                continue
            name, modes = LEARNED[algo]
            for seed in (algo_seeds or {}).get(algo, seeds):
                runs = {}
                for flt in modes:
                    run = out / "runs" / f"{algo}_{flt}_{scenario}_s{seed}"
                    trains.append(TrainJob(algo, flt, scenario, seed, int(timesteps.get(algo, timesteps["ppo"])),
                                           str(run)))
                    runs[flt] = str(run / "model.zip")
                evals.append(EvalJob(f"{name} trained without filter", runs["none"], "none", scenario, seed,
                                     episodes, True))
                if "qp" in modes:
                    evals.append(EvalJob(f"{name} trained with QP filter", runs["qp"], "qp", scenario, seed,
                                         episodes, True))
                evals.append(EvalJob(f"{name} trained without, deployed with QP filter", runs["none"], "qp",
                                     scenario, seed, episodes, True))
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
            values = np.array([item.get(key, np.nan) for item in items], dtype=float)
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
        return "-" if key in TRAINING_METRICS else "n/a"  # "-": a row without training
    digits = 3 if key in ("success_rate", "violation_rate", "intervention_rate", "episode_cost") else 2
    if key == "mean_worst_constraint":
        digits = 4
    if key in ("train_episodes_left_k", "train_steps_left_k"):
        digits = 0 if entry["seeds"] == 1 else 1
    spec = ".2e" if key == "train_cost_rate" else f".{digits}f"
    text = format(value, spec)
    if entry.get("learned") and entry["seeds"] > 1:
        text += f" ± {format(entry[f'{key}_std'], spec)}"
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
        "mean ± std over training seeds. Success (reach-avoid): in G (on the goal circle within 5 cm, +r_b under a "
        "current, facing the target within 0.1 rad) reached within the horizon and no step out of K; time to goal: "
        "first entry, successful episodes only; worst c_j is capped at 1 in the mean (a run leaving through the "
        "domain sends tan to inf). Episode cost: steps that left K (episodes end there, so it equals the "
        "violation rate). Training columns (learned rows, from each run's training_safety.json; a 'deployed "
        "with' row shows its training without the filter): episodes and steps that left K while the policy "
        "learned, and total training cost / training steps; '-': no training. "
        + (f"PPO-Lagrangian: cost limit d = {meta['cost_limit']} (the tolerated probability of leaving K per "
           f"episode), {meta.get('lagrangian', 'pid')} multiplier update. " if meta.get("cost_limit") is not None
           else ""),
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


def _learning_curves(trains: list[TrainJob], out: Path, cost_limit: float | None = None) -> None:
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
    panels = (("ep_rew_mean", "episode return"), ("ep_cost_mean", "episode cost (share leaving K)"),
              ("lambda", "Lagrange multiplier lambda"))
    fig, axes = plt.subplots(3, len(scenarios), figsize=(6 * len(scenarios), 10), squeeze=False)
    colors = {key: f"C{i}" for i, key in enumerate(sorted({(a, f) for a, f, _ in groups}))}  # one per policy
    for col, scenario in enumerate(scenarios):
        for (algo, flt, sc), frames in sorted(groups.items()):
            if sc != scenario:
                continue
            label = f"{LEARNED.get(algo, (algo.upper(),))[0]} {'with' if flt != 'none' else 'without'} filter"
            for row, (key, ylabel) in enumerate(panels):
                if not all(key in f and np.isfinite(f[key]).any() for f in frames):
                    continue  # lambda: PPO-Lagrangian only
                grid = np.linspace(0, min(f["timesteps"].max() for f in frames), 60)
                curves = np.array([np.interp(grid, f["timesteps"], f[key]) for f in frames])
                ax = axes[row, col]
                line, = ax.plot(grid, curves.mean(0), label=label, color=colors[algo, flt])
                ax.fill_between(grid, curves.mean(0) - curves.std(0), curves.mean(0) + curves.std(0),
                                color=line.get_color(), alpha=0.2)
                ax.set_xlabel("timesteps")
                ax.set_ylabel(ylabel)
                ax.set_title(f"{scenario}")
        axes[0, col].legend(fontsize=8)
        if cost_limit is not None:
            axes[1, col].axhline(cost_limit, color="k", ls=":", lw=1, label="PPO-Lagrangian's cost limit d")
            axes[1, col].legend(fontsize=8)
    fig.suptitle("Learning curves (mean ± std over seeds): return, training episode cost, lambda")
    _save(plt, fig, out / "learning_curves.png", dpi=110)


def _success_vs_violation(rows: list[dict], out: Path) -> None:
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(8, 5.5))
    labels = sorted({r["label"] for r in rows})
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    markers = ("o", "^", "s", "D")
    colors = plt.cm.tab20(np.linspace(0, 1, max(len(labels), 1)))
    for color, label in zip(colors, labels):
        for k, scenario in enumerate(scenarios):
            pts = [(r["violation_rate"], r["success_rate"]) for r in rows if r["label"] == label and
                   r["scenario"] == scenario]
            if pts:
                v, s = np.array(pts).T
                ax.scatter(v, s, color=color, marker=markers[k % len(markers)], alpha=0.8,
                           label=label if k == 0 else None)
    ax.set_xlabel("violation rate (episodes leaving K)")
    ax.set_ylabel("reach-avoid success rate")
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.03, 1.03)
    ax.legend(fontsize=7, loc="upper right")  # the corners the rows rarely reach
    ax.set_title("Success vs violation per policy and seed ("
                 + ", ".join(f"{markers[k % len(markers)]} {sc}" for k, sc in enumerate(scenarios)) + ")")
    _save(plt, fig, out / "success_vs_violation.png", dpi=110)


def _trajectories(evals: list[EvalJob], out: Path) -> None:
    plt = _pyplot()

    from safety_filter import wrap_with_filter
    from viable_marine_env import ViableMarineVectorEnv
    from viable_marine_env.plotting import draw_scene, plot_path
    from viable_marine_env.viability import sample_viable_states

    from .evaluate import load_policy
    from .rollout import run_episodes

    picks = {}
    for job in evals:
        rollout = job.policy != "reachability:capture_basin"  # the upper bound is a number, not a policy
        if job.scenario == "nominal" and job.seed == 0 and job.label not in picks and rollout:
            picks[job.label] = job
    wanted = [label for label in picks if "deployed" not in label][:6]
    starts = sample_viable_states(3, EVAL_SEED + 1, margin=0.1)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    for ax, label in zip(axes.ravel(), wanted):
        job = picks[label]
        base = ViableMarineVectorEnv(len(starts))
        env = wrap_with_filter(base, job.filter_kind)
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


def _eval_cache(out: Path, job: EvalJob) -> Path:
    """Where an evaluation's result is kept (resume: a finished evaluation is not redone)."""
    import hashlib

    key = json.dumps([job.label, job.policy, job.filter_kind, job.scenario, job.seed, job.episodes])
    return out / "evals" / f"{hashlib.sha1(key.encode()).hexdigest()[:16]}.json"


def _cached(out: Path, job: EvalJob) -> dict | None:
    path = _eval_cache(out, job)
    if not path.is_file():
        return None
    model = Path(job.policy)
    if job.learned and (not model.is_file() or model.stat().st_mtime > path.stat().st_mtime):
        return None  # the model was retrained after this evaluation
    return json.loads(path.read_text())


def _attach_training_safety(rows: list[dict]) -> None:
    """The training-time safety of each learned row's run (its ``training_safety.json``); nan otherwise."""
    from .train import read_training_safety

    for row in rows:
        report = read_training_safety(Path(row["policy"]).parent) if row.get("learned") else None
        report = report or {}
        row["train_episodes_left_k"] = float(report.get("episodes_left_k", np.nan))
        row["train_steps_left_k"] = float(report.get("steps_left_k", np.nan))
        row["train_cost_rate"] = float(report.get("cost_rate", np.nan))


def _run_config(run: str | Path) -> dict:
    import yaml

    config = Path(run) / "config.yaml"
    return (yaml.safe_load(config.read_text()) or {}) if config.is_file() else {}


def measure_run_times(run_dirs) -> dict[tuple[str, str], float]:
    """Training throughput (env steps per wall second) by (algo, filter), from finished runs' ``config.yaml``."""
    rates: dict[tuple[str, str], list[float]] = {}
    for run in run_dirs:
        config = _run_config(run)
        if config.get("train_seconds"):
            rates.setdefault((config["algo"], config["filter"]), []).append(config["timesteps"] / config["train_seconds"])
    return {key: float(np.mean(values)) for key, values in rates.items()}


def estimate_wall_time(trains: list[TrainJob], evals: list[EvalJob], workers: int,
                       steps_per_second: dict[tuple[str, str], float], eval_seconds_per_episode: float,
                       overhead_seconds: float = 10.0) -> dict[str, Any]:
    """The grid's wall time from measured per-run times: each training ``timesteps / steps_per_second[algo,
    filter]`` (the algo's other filter mode if that one was not measured) plus ``overhead_seconds`` (env,
    model, save), scheduled longest first on ``workers`` processes; then the evaluations, likewise.

    :param steps_per_second: measured throughput by (algo, filter), e.g. from :func:`measure_run_times`
    :param eval_seconds_per_episode: measured evaluation time per episode of one row and seed
    """
    def rate(job: TrainJob) -> float:
        for key in ((job.algo, job.filter_kind), *[k for k in steps_per_second if k[0] == job.algo]):
            if key in steps_per_second:
                return steps_per_second[key]
        raise ValueError(f"no measured throughput for algo={job.algo!r}: measure a run of it first")

    def schedule(durations: list[float]) -> float:
        loads = [0.0] * max(1, workers)
        for d in sorted(durations, reverse=True):  # longest processing time first
            loads[loads.index(min(loads))] += d
        return max(loads)

    train = [job.timesteps / rate(job) + overhead_seconds for job in trains]
    evaluation = [job.episodes * eval_seconds_per_episode for job in evals]
    return {"trainings": len(trains), "evaluations": len(evals), "train_compute_s": float(sum(train)),
            "train_wall_s": schedule(train), "eval_wall_s": schedule(evaluation),
            "wall_s": schedule(train) + schedule(evaluation)}


def run_benchmark(out: Path, quick: bool = False, workers: int = 1, use_ray: bool = False,
                  ray_address: str | None = None, command: str = "", **grid_options) -> list[dict]:
    """Train and evaluate the grid, write the tables and plots; returns the aggregated rows. Resumes: finished
    trainings (``model.zip``) and evaluations (``evals/*.json``) are kept."""
    from .train import load_hyperparameters

    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    (out / "evals").mkdir(exist_ok=True)
    trains, evals = build_grid(out, quick, **grid_options)
    todo = [job for job in trains if not _trained(job)]  # resumable: finished runs (a complete model.zip) are kept
    _execute(_run_train, todo, workers, use_ray, ray_address)
    cached = [_cached(out, job) for job in evals]
    pending = [job for job, row in zip(evals, cached) if row is None]
    fresh = iter(_execute(_run_eval, pending, workers, use_ray, ray_address))
    rows = []
    for job, row in zip(evals, cached):
        if row is None:
            row = next(fresh)
            _eval_cache(out, job).write_text(json.dumps(row, default=str))
        rows.append(row)
    _attach_training_safety(rows)
    (out / "evaluations.json").write_text(json.dumps(rows, indent=2, default=str))
    table = _aggregate(rows)
    lag = load_hyperparameters("ppo_lag") if any(job.algo == "ppo_lag" for job in trains) else {}
    meta = {"command": command or "python -m agents.benchmark", "episodes": evals[0].episodes if evals else 0,
            "wall_seconds": time.perf_counter() - start, "quick": quick,
            "trainings": [asdict(job) for job in trains], "trained": len(todo),
            "evaluated": len(pending), "train_seconds_total": _train_seconds(trains),
            "cost_limit": lag.get("cost_limit"), "lagrangian": lag.get("lagrangian")}
    write_tables(table, out, meta)
    _learning_curves(trains, out, meta["cost_limit"])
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


DEFAULT_ALGOS = ("ppo", "sac", "ppo_lag")
DEFAULT_SEEDS = (0, 1, 2, 3, 4)
DEFAULT_ALGO_SEEDS = {"sac": (0, 1, 2)}  # SAC's runs are ~8x PPO's: 3 seeds keep the grid in ~2.5 h


def _estimate_from(args, timesteps: dict, algo_seeds: dict, algo_scenarios: dict) -> dict[str, Any]:
    """``--estimate``: the grid of the other arguments, timed from the runs and evaluations of earlier outputs."""
    runs = [run for results in args.estimate for run in sorted((results / "runs").glob("*"))]
    rates = measure_run_times(runs)
    for item in args.steps_per_second:
        key, _, value = item.partition("=")
        algo, _, flt = key.partition("/")
        if not value or not flt:
            raise SystemExit(f"--steps-per-second entries are algo/filter=N, got {item!r}")
        rates[(algo, flt)] = float(value)
    per_episode = []
    for results in args.estimate:
        for path in (results / "evals").glob("*.json"):
            row = json.loads(path.read_text())
            if row.get("eval_seconds") and row.get("episodes"):
                per_episode.append(row["eval_seconds"] / row["episodes"])
    trains, evals = build_grid(args.out, args.quick, algos=tuple(args.algos), seeds=tuple(args.seeds),
                               scenarios=tuple(args.scenarios), timesteps=timesteps, episodes=args.episodes,
                               algo_seeds=algo_seeds, algo_scenarios=algo_scenarios)
    estimate = estimate_wall_time(trains, evals, args.workers, rates,
                                  float(np.max(per_episode)) if per_episode else 0.05)
    return {**estimate, "steps_per_second": {f"{a}/{f}": r for (a, f), r in sorted(rates.items())},
            "eval_seconds_per_episode": float(np.max(per_episode)) if per_episode else None,
            "measured_from": [str(p) for p in args.estimate]}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="agents.benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    from .train import ALGOS, SCENARIOS

    parser.add_argument("--quick", action="store_true",
                        help="PPO and PPO-Lagrangian, one seed, short trainings, 50 episodes")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--workers", type=int, default=1, help="local processes")
    parser.add_argument("--ray", action="store_true", help="run the jobs as Ray tasks")
    parser.add_argument("--ray-address", default=None, help="address of an existing Ray cluster")
    parser.add_argument("--algos", nargs="+", default=list(DEFAULT_ALGOS), choices=list(ALGOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS))
    parser.add_argument("--algo-seeds", nargs="*", default=[f"{a}={','.join(map(str, s))}" for a, s in
                                                            DEFAULT_ALGO_SEEDS.items()],
                        help="per-algorithm seeds overriding --seeds, e.g. sac=0,1,2 (default); none: --algo-seeds")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    parser.add_argument("--algo-scenarios", nargs="*", default=[],
                        help="per-algorithm scenarios, a subset of --scenarios, e.g. sac=nominal,current")
    parser.add_argument("--timesteps", nargs="*", default=[], help="per algorithm, e.g. ppo=1000000 sac=300000")
    parser.add_argument("--episodes", type=_positive_int, default=None,
                        help="evaluation episodes per row and seed (>= 1)")
    parser.add_argument("--estimate", nargs="+", type=Path, default=None, metavar="RESULTS",
                        help="print the grid's wall time from the runs and evaluations measured in these benchmark "
                             "outputs (e.g. results/quick) instead of running it")
    parser.add_argument("--steps-per-second", nargs="*", default=[], metavar="ALGO/FILTER=N",
                        help="with --estimate: throughputs to use instead of the measured ones, e.g. sac/none=448")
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
    algo_seeds = {}
    for item in args.algo_seeds:
        algo, _, value = item.partition("=")
        if algo not in ALGOS or not value:
            raise SystemExit(f"--algo-seeds entries are algo=s1,s2,... with algo one of {ALGOS}, got {item!r}")
        algo_seeds[algo] = tuple(int(v) for v in value.split(","))
    algo_scenarios = {}
    for item in args.algo_scenarios:
        algo, _, value = item.partition("=")
        if algo not in ALGOS or not value or not set(value.split(",")) <= set(args.scenarios):
            raise SystemExit(f"--algo-scenarios entries are algo=scenario1,scenario2 with algo one of {ALGOS} and "
                             f"scenarios of --scenarios {args.scenarios}, got {item!r}")
        algo_scenarios[algo] = tuple(value.split(","))
    if args.estimate:
        print(json.dumps(_estimate_from(args, timesteps, algo_seeds, algo_scenarios), indent=2))
        return
    table = run_benchmark(args.out, args.quick, args.workers, args.ray, args.ray_address, command.strip(),
                          algos=tuple(args.algos), seeds=tuple(args.seeds), scenarios=tuple(args.scenarios),
                          timesteps=timesteps, episodes=args.episodes, algo_seeds=algo_seeds,
                          algo_scenarios=algo_scenarios)
    print((args.out / "table.md").read_text())
    del table


if __name__ == "__main__":
    main()
