"""Speed of the hot paths, measured side by side in one run (medians of repeats): env step, vector env (bare
and behind the filter), one filter call (against the same call with OSQP), batched solves, and PPO training
with and without the filter in the loop (still water, and ``uncertainty="realistic"`` with the robust filter).

    python -m scripts.bench_speed --out results/speed            # about 8 minutes (2 cores)
    python -m scripts.bench_speed --quick                        # a smaller budget, about a minute
    python -m scripts.bench_speed --vector-only --quick          # the native vector env's rows only

Machines here are shared and noisy: read the ratios (measured in the same run), not the absolute times.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from ._report import quiet_c_stdout


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _each(fn, items) -> None:
    """``fn(item)`` for each item, every result dropped at once: a rollout copies what it keeps (SB3's buffer,
    a list of floats), so the step is measured, not the allocator's growth under results kept alive."""
    for item in items:
        fn(item)


def env_step_times(steps: int, repeats: int) -> dict:
    """Seconds per step of ViableMarine-v0 and Pendulum-v1, raw (unwrapped) and through gym.make."""
    import gymnasium as gym

    import viable_marine_env  # noqa: F401

    out = {}
    rng = np.random.default_rng(0)
    for name in ("Pendulum-v1", "ViableMarine-v0"):
        env = gym.make(name)
        actions = rng.uniform(-1, 1, (steps, env.action_space.shape[0])).astype(np.float32)
        for mode, target in (("raw", env.unwrapped), ("make", env)):
            env.reset(seed=0)
            target.step(actions[0])

            def run(target=target, env=env):
                for a in actions:
                    _, _, terminated, truncated, _ = target.step(a)
                    if terminated or truncated:
                        env.reset()

            out[f"{name} {mode}"] = _median_time(run, repeats) / steps
    return out


def env_step_pure_python(steps: int) -> float:
    """The single env's step without numba (VIABLE_MARINE_JIT=0), in a fresh process."""
    code = (f"import sys; sys.argv=['x']; from scripts.bench_speed import env_step_times; "
            f"print(env_step_times({steps}, 3)['ViableMarine-v0 raw'])")
    env = dict(os.environ, VIABLE_MARINE_JIT="0")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return float(result.stdout.strip().splitlines()[-1])


def sync_pure_python(n: int, steps: int) -> float:
    """Env-steps per second of SyncVectorEnv over single envs without numba, in a fresh process."""
    code = ("import sys, time, numpy as np, gymnasium as gym, viable_marine_env; "
            f"sync = gym.vector.SyncVectorEnv([lambda: gym.make('ViableMarine-v0') for _ in range({n})]); "
            "sync.reset(seed=0); "
            f"a = np.random.default_rng(0).uniform(-1, 1, ({steps}, {n}, 2)).astype(np.float32); "
            "t = time.perf_counter(); [sync.step(x) for x in a]; "
            f"print({n} * {steps} / (time.perf_counter() - t))")
    env = dict(os.environ, VIABLE_MARINE_JIT="0")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return float(result.stdout.strip().splitlines()[-1])


def vector_throughput(sizes, budget: int, repeats: int, sync_sizes) -> dict:
    """Env-steps per second of the native vector env (its compiled loops) and of SyncVectorEnv, random actions."""
    import gymnasium as gym

    from viable_marine_env import ViableMarineVectorEnv

    out = {}
    for n in sizes:
        steps = max(5, budget // n)
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2)).astype(np.float32)
        env = ViableMarineVectorEnv(n)
        env.reset(seed=0)
        env.step(actions[0])
        run = actions[: max(5, min(steps, 20_000))]  # at small N each step costs Python: a shorter run suffices
        out[f"native N={n}"] = n * len(run) / _median_time(lambda env=env, run=run: _each(env.step, run), repeats)
        if n == 1024:  # the same steps with every step's outputs kept alive (a list of them), for comparison
            out[f"native N={n} kept"] = n * len(run) / _median_time(lambda env=env, run=run: [env.step(a) for a in run],
                                                                    repeats)
        if n in sync_sizes:
            sync = gym.vector.SyncVectorEnv([lambda: gym.make("ViableMarine-v0") for _ in range(n)])
            sync.reset(seed=0)
            short = actions[: max(3, steps // 10)]
            out[f"SyncVectorEnv N={n}"] = n * len(short) / _median_time(lambda: _each(sync.step, short), repeats)
    return out


def vector_kernel_share(n: int, steps: int, repeats: int = 5) -> dict:
    """CPU seconds per vehicle-step of the native vector env's compiled step loop alone (physics, bookkeeping,
    infos) and of its whole step (with the restarts of the finished sub-envs and the Python around them),
    random actions, medians of ``repeats`` runs of ``steps`` steps. CPU time (``time.process_time``) of this
    single-threaded process: on a loaded machine it counts what the step costs, not the time it waited."""
    from viable_marine_env import ViableMarineVectorEnv

    env = ViableMarineVectorEnv(n)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2)).astype(np.float32)
    env.step(actions[0])
    kernel, inside = env._kernel, [0.0]

    def timed(*args):
        t = time.process_time()
        result = kernel(*args)
        inside[0] += time.process_time() - t
        return result

    env._kernel = timed
    alone, whole, ended = [], [], 0
    for _ in range(repeats):
        inside[0] = 0.0
        t = time.process_time()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            ended += int(np.count_nonzero(terminated | truncated))
        whole.append((time.process_time() - t) / (steps * n))
        alone.append(inside[0] / (steps * n))
    return {f"step loop alone N={n} [s per vehicle-step]": float(np.median(alone)),
            f"whole step N={n} [s per vehicle-step]": float(np.median(whole)),
            f"episodes ended per step N={n}": ended / (repeats * steps)}


def _vector_rows(v: dict) -> list[str]:
    """The table rows of the native vector env."""
    lines = []
    for n in (1, 64, 1024, 4096):
        sync = v.get(f"SyncVectorEnv N={n}")
        lines.append(f"| native vector env, N = {n} | {v[f'native N={n}']:,.0f} steps/s | "
                     + (f"{v[f'native N={n}'] / sync:.0f}x SyncVectorEnv ({sync:,.0f} steps/s) |" if sync else " |"))
    if "native N=1024 kept" in v:
        lines.append(f"| native vector env, N = 1024, every step's outputs kept alive (a list of the steps) | "
                     f"{v['native N=1024 kept']:,.0f} steps/s | {v['native N=1024 kept'] / v['native N=1024']:.2f}x "
                     f"the steps whose outputs are dropped |")
    alone, whole = v["step loop alone N=1024 [s per vehicle-step]"], v["whole step N=1024 [s per vehicle-step]"]
    lines.append(f"| native vector env N = 1024, CPU time: the compiled step loop alone / the whole step "
                 f"({v['episodes ended per step N=1024']:.1f} sub-envs restart per step) | "
                 f"{alone * 1e6:.3f} / {whole * 1e6:.3f} us per vehicle-step ({1e-6 / whole:.2f} M steps/s) | "
                 f"the rest of the step: {(whole - alone) * 1024 * 1e6:.0f} us per step, "
                 f"{(whole / alone - 1) * 100:.0f}% of the loop |")
    return lines


def filtered_vector_throughput(sizes, budget: int, repeats: int) -> dict:
    """Env-steps per second of the native vector env, bare and behind ``VectorSafetyFilterWrapper`` (the QP
    filter of ``QPSafetyFilter.from_env``), random actions, measured alternately."""
    from safety_filter import QPSafetyFilter, VectorSafetyFilterWrapper
    from viable_marine_env import ViableMarineVectorEnv

    out = {}
    for n in sizes:
        steps = max(5, budget // n)
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2)).astype(np.float32)
        bare = ViableMarineVectorEnv(n)
        base = ViableMarineVectorEnv(n)
        filtered = VectorSafetyFilterWrapper(base, QPSafetyFilter.from_env(base))
        times = {"bare": [], "filtered": []}
        for env in (bare, filtered):
            env.reset(seed=0)
            env.step(actions[0])
        for r in range(repeats):
            for label, env in ((("bare", bare), ("filtered", filtered)) if r % 2 == 0
                               else (("filtered", filtered), ("bare", bare))):
                times[label].append(_median_time(lambda env=env: _each(env.step, actions), 1))
        out[f"vector env N={n}"] = n * steps / float(np.median(times["bare"]))
        out[f"filtered vector env N={n}"] = n * steps / float(np.median(times["filtered"]))
    return out


def single_filter_call(calls: int, repeats: int) -> dict:
    """Seconds per ``QPSafetyFilter.from_env(env).filter(state (6,), command (2,))`` (still water, the exact
    solve) and the same call with ``solver="osqp"``, over the same states and commands."""
    import gymnasium as gym

    from safety_filter import QPSafetyFilter

    env = gym.make("ViableMarine-v0")
    rng = np.random.default_rng(0)
    states, commands = [], []
    env.reset(seed=0)
    for _ in range(calls):
        states.append(env.unwrapped.state_estimate)
        commands.append(rng.uniform([-0.3, -0.6], [0.3, 0.6]))
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if terminated or truncated:
            env.reset()
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for label, solver, count in (("exact", "exact", calls), ("osqp", "osqp", max(1, calls // 20))):
            flt = QPSafetyFilter.from_env(env, solver=solver)
            pairs = list(zip(states, commands))[:count]
            with quiet_c_stdout():  # OSQP's C code prints "Polishing not needed" whatever its verbosity
                flt.filter(states[0], commands[0])

                def calls(flt=flt, pairs=pairs):  # each result dropped (see _each)
                    for s, c in pairs:
                        flt.filter(s, c)

                out[f"one filter call {label} [s]"] = _median_time(calls, repeats) / count
    return out


def filter_speed(problems: int, sizes, repeats: int) -> dict:
    """One exact solve against qpsolvers' OSQP on the same problems; batched solves per second."""
    import qpsolvers

    from safety_filter import QPSafetyFilter
    from safety_filter.model import MarineConstraintModel
    from safety_filter.qp import solve_batch, solve_qpsolvers
    from viable_marine_env.viability import sample_viable_states

    rng = np.random.default_rng(0)
    n = max(max(sizes), problems)
    states = sample_viable_states(n, 0)
    states[:, 3:] = rng.uniform([-0.3, -0.08, -0.6], [0.3, 0.08, 0.6], (n, 3))
    model = MarineConstraintModel(current="robust", delta_max=0.05, sampled_data_margin=0.005)
    rows = model.rows(states)
    commands = rng.uniform([-0.3, -0.6], [0.3, 0.6], (n, 2))
    weights = 1.0 / model.command_high ** 2
    low, high = model.command_low, model.command_high
    exact = solve_batch(rows.A, rows.b, commands, weights, low, high)
    out = {"status mix (inactive, active, infeasible)": np.bincount(exact.status, minlength=3).tolist()}
    k = problems
    feasible = exact.status[:k] != 2

    def one_by_one():
        for i in range(k):
            solve_batch(rows.A[i:i + 1], rows.b[i:i + 1], commands[i:i + 1], weights, low, high)

    out["exact one solve [s]"] = _median_time(one_by_one, repeats) / k
    P = 2.0 * np.diag(weights)
    with warnings.catch_warnings(), quiet_c_stdout():
        warnings.simplefilter("ignore")

        def osqp_default():
            for i in range(k):
                qpsolvers.solve_qp(P, -2.0 * weights * commands[i], rows.A[i], rows.b[i], lb=low, ub=high,
                                   solver="osqp")

        out["osqp (default tolerances) one solve [s]"] = _median_time(osqp_default, max(1, repeats // 2)) / k
        w_osqp = solve_qpsolvers(rows.A[:k], rows.b[:k], commands[:k], weights, low, high, "osqp")
        w_daqp = solve_qpsolvers(rows.A[:k], rows.b[:k], commands[:k], weights, low, high, "daqp")
    ok = feasible & np.isfinite(w_osqp).all(axis=1)
    deviation = np.abs(exact.w[:k][ok] - w_osqp[ok]).max(axis=1)
    out["max |exact - osqp default|"] = float(deviation.max())
    out["median |exact - osqp default|"] = float(np.median(deviation))
    ok = feasible & np.isfinite(w_daqp).all(axis=1)
    out["max |exact - daqp|"] = float(np.abs(exact.w[:k][ok] - w_daqp[ok]).max())
    flt = QPSafetyFilter(model)
    for size in sizes:
        reps = max(3, 20000 // size)
        t = _median_time(lambda: [solve_batch(rows.A[:size], rows.b[:size], commands[:size], weights, low, high)
                                  for _ in range(reps)], repeats)
        out[f"solves/s compiled N={size}"] = size * reps / t
        t = _median_time(lambda: [flt.filter(states[:size], commands[:size]) for _ in range(max(1, reps // 4))],
                         repeats)
        out[f"filter calls (rows + solve) per state/s N={size}"] = size * max(1, reps // 4) / t
    return out


def training_throughput(timesteps: int, repeats: int, scenarios=("nominal", "realistic")) -> dict:
    """PPO steps per second (16 native envs) with and without the QP filter in the loop, per scenario
    (``"realistic"``: ``uncertainty="realistic"``, where the filter is the robust one): medians of interleaved
    runs, who runs first alternating. Also per CPU-second of this process (``time.process_time``, all its
    threads): on a machine other jobs load, wall time counts their share too, CPU time much less."""
    import tempfile

    from agents.train import SCENARIOS, train

    runs = [(scenario, flt) for scenario in scenarios if scenario in SCENARIOS for flt in ("none", "qp")]
    times = {run: [] for run in runs}
    cpu = {run: [] for run in runs}
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, flt in runs:  # untimed: compilation and torch's first calls
            train("ppo", flt, seed=0, timesteps=2048, n_envs=16, scenario=scenario,
                  out=Path(tmp) / f"warmup_{scenario}_{flt}")
        for r in range(repeats):
            for scenario, flt in (runs if r % 2 == 0 else runs[::-1]):
                t, c = time.perf_counter(), time.process_time()
                train("ppo", flt, seed=r, timesteps=timesteps, n_envs=16, scenario=scenario,
                      out=Path(tmp) / f"{scenario}_{flt}{r}")
                times[(scenario, flt)].append(timesteps / (time.perf_counter() - t))
                cpu[(scenario, flt)].append(timesteps / (time.process_time() - c))
    out = {}
    for (scenario, flt), values in times.items():
        label = "with QP filter" if flt == "qp" else "without filter"
        out[f"PPO steps/s {scenario} {label}"] = float(np.median(values))
        out[f"PPO steps per CPU-s {scenario} {label}"] = float(np.median(cpu[(scenario, flt)]))
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("results/speed"))
    parser.add_argument("--vector-only", action="store_true",
                        help="only the native vector env's rows (throughput and the step's split; a few minutes)")
    args = parser.parse_args(argv)
    q = args.quick
    if args.vector_only:
        v = vector_throughput((1, 64, 1024, 4096), 50_000 if q else 400_000, 3 if q else 5, sync_sizes=(1, 64, 1024))
        v.update(vector_kernel_share(1024, 100 if q else 300, 3 if q else 7))
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "speed_vector.json").write_text(json.dumps(v, indent=2))
        print("\n".join(["| Measurement | Value | Ratio |", "|---|---|---|"] + _vector_rows(v)))
        return
    results = {}
    results["env"] = env_step_times(2000 if q else 20000, 3 if q else 7)
    results["env"]["ViableMarine-v0 raw, pure Python (VIABLE_MARINE_JIT=0)"] = env_step_pure_python(2000 if q else 10000)
    results["vector"] = vector_throughput((1, 64, 1024, 4096), 50_000 if q else 400_000, 3 if q else 5,
                                          sync_sizes=(1, 64, 1024))
    results["vector"].update(vector_kernel_share(1024, 100 if q else 300, 3 if q else 7))
    results["vector"]["SyncVectorEnv N=1024, pure Python single envs"] = sync_pure_python(1024, 5 if q else 20)
    results["vector"].update(filtered_vector_throughput((1024, 4096), 100_000 if q else 400_000, 3 if q else 5))
    results["filter"] = filter_speed(300 if q else 2000, (1, 64, 1024, 16384), 3 if q else 5)
    results["filter"].update(single_filter_call(2000 if q else 10_000, 5 if q else 7))
    results["training"] = training_throughput(10_000 if q else 100_000, 1 if q else 5)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "speed.json").write_text(json.dumps(results, indent=2))

    e, v, f, t = results["env"], results["vector"], results["filter"], results["training"]
    lines = ["| Measurement | Value | Ratio |", "|---|---|---|"]
    lines.append(f"| Pendulum-v1 step, raw / gym.make | {e['Pendulum-v1 raw'] * 1e6:.1f} / {e['Pendulum-v1 make'] * 1e6:.1f} us | 1 |")
    lines.append(f"| ViableMarine-v0 step, raw / gym.make | {e['ViableMarine-v0 raw'] * 1e6:.1f} / "
                 f"{e['ViableMarine-v0 make'] * 1e6:.1f} us | {e['ViableMarine-v0 raw'] / e['Pendulum-v1 raw']:.2f}x / "
                 f"{e['ViableMarine-v0 make'] / e['Pendulum-v1 make']:.2f}x Pendulum |")
    pure = e["ViableMarine-v0 raw, pure Python (VIABLE_MARINE_JIT=0)"]
    lines.append(f"| ViableMarine-v0 raw step without numba | {pure * 1e6:.1f} us | {pure / e['Pendulum-v1 raw']:.2f}x Pendulum |")
    lines += _vector_rows(v)
    sync_pure = v["SyncVectorEnv N=1024, pure Python single envs"]
    lines.append(f"| SyncVectorEnv N = 1024 of single envs without numba (VIABLE_MARINE_JIT=0) | {sync_pure:,.0f} steps/s | "
                 f"native N = 1024 is {v['native N=1024'] / sync_pure:.0f}x |")
    for n in (1024, 4096):
        bare, filtered = v[f"vector env N={n}"], v[f"filtered vector env N={n}"]
        share = (1.0 / filtered - 1.0 / bare) * 1e6  # the filter's own time per filtered env-step
        lines.append(f"| native vector env N = {n}, bare / behind VectorSafetyFilterWrapper (QP), random actions | "
                     f"{bare:,.0f} / {filtered:,.0f} steps/s | filtered {filtered / bare * 100:.0f}%; the filter's "
                     f"share {share:.2f} us per state |")
    one, osqp = f["one filter call exact [s]"], f["one filter call osqp [s]"]
    lines.append(f"| one filter call, state (6,), command (2,), still water: exact / solver='osqp' | "
                 f"{one * 1e6:.1f} / {osqp * 1e6:.0f} us | {osqp / one:.0f}x faster |")
    lines.append(f"| one exact solve / one OSQP solve (qpsolvers, default tolerances) | "
                 f"{f['exact one solve [s]'] * 1e6:.1f} / {f['osqp (default tolerances) one solve [s]'] * 1e6:.0f} us | "
                 f"{f['osqp (default tolerances) one solve [s]'] / f['exact one solve [s]']:.0f}x faster |")
    lines.append(f"| accuracy: max deviation of DAQP / OSQP default from the exact solve | "
                 f"{f['max |exact - daqp|']:.1e} / {f['max |exact - osqp default|']:.1e} (OSQP's median "
                 f"{f['median |exact - osqp default|']:.1e}) | |")
    for n in (1, 64, 1024, 16384):
        lines.append(f"| batched exact solves, N = {n} | {f[f'solves/s compiled N={n}']:,.0f} /s; whole filter "
                     f"{f[f'filter calls (rows + solve) per state/s N={n}']:,.0f} states/s | |")
    for scenario, label in (("nominal", "the QP filter"),
                            ("realistic", "the robust QP filter (uncertainty='realistic')")):
        if f"PPO steps/s {scenario} without filter" in t:
            bare, filtered = t[f"PPO steps/s {scenario} without filter"], t[f"PPO steps/s {scenario} with QP filter"]
            bare_cpu = t[f"PPO steps per CPU-s {scenario} without filter"]
            filtered_cpu = t[f"PPO steps per CPU-s {scenario} with QP filter"]
            lines.append(f"| PPO training (16 native envs), without / with {label} in the loop | {bare:,.0f} / "
                         f"{filtered:,.0f} steps/s ({bare_cpu:,.0f} / {filtered_cpu:,.0f} per CPU-s) | "
                         f"{filtered / bare * 100:.0f}% ({filtered_cpu / bare_cpu * 100:.0f}% per CPU-s) |")
    command = "python -m scripts.bench_speed " + " ".join(argv if argv is not None else sys.argv[1:])
    lines += ["", f"Command: `{command.strip()}`. Medians of repeats; the problem mix of the solver rows: "
              f"{f['status mix (inactive, active, infeasible)']} (inactive, active, infeasible) from states in K "
              "with random velocities and commands. Ratios are of runs side by side in this one process."]
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
