"""agents: training (PPO, SAC, TD3, with and without the filter), evaluation, benchmark, rl_zoo3 client."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from agents.benchmark import COLUMNS, run_benchmark
from agents.evaluate import evaluate, load_policy
from agents.evaluate import main as evaluate_main
from agents.train import load_hyperparameters, train
from agents.train import main as train_main


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
@pytest.mark.parametrize("filter_kind", ["none", "qp"])
def test_a_few_hundred_steps_save_load_and_evaluate(tmp_path, algo, filter_kind):
    small = {"ppo": {"n_steps": 32, "batch_size": 64, "n_epochs": 1},
             "sac": {"learning_starts": 50, "batch_size": 32, "buffer_size": 2000},
             "td3": {"learning_starts": 50, "batch_size": 32, "buffer_size": 2000}}[algo]
    path = train(algo, filter_kind, seed=1, timesteps=300, n_envs=4, hyperparams=small, out=tmp_path / algo)
    assert path.is_file() and (tmp_path / algo / "config.yaml").is_file()
    assert (tmp_path / algo / "progress.csv").is_file()
    results, summary = evaluate(str(path), filter_kind, "nominal", episodes=2, seed=0)
    assert len(results.violated) == 2 and set(summary) >= {"success_rate", "violation_rate", "intervention_rate"}
    if filter_kind == "qp":
        assert summary["violation_rate"] == 0.0


@pytest.mark.parametrize("vec_env", ["dummy", "subproc"])
def test_sb3_vector_envs_and_the_current_scenario(tmp_path, vec_env):
    """Episodes end (a 1 s horizon) so that the monitors' info keywords and the safety logger are exercised."""
    path = train("ppo", "qp", seed=0, timesteps=256, n_envs=2, scenario="current", vec_env=vec_env,
                 hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1}, out=tmp_path / vec_env,
                 env_kwargs={"horizon": 1.0})
    assert path.is_file()
    rows = list(csv.DictReader(open(tmp_path / vec_env / "progress.csv")))
    assert len(rows) >= 1 and float(rows[0]["intervention_rate"]) > 0  # the filter's intervention rate was logged
    assert json.loads((tmp_path / vec_env / "training_safety.json").read_text())["episodes_left_k"] == 0


def test_learning_from_the_applied_action_fills_the_replay_buffer_with_it(tmp_path):
    from agents.train import _applied_action_buffer

    buffer_cls = _applied_action_buffer()
    import gymnasium as gym

    space = gym.spaces.Box(-1, 1, (2,), np.float32)
    buf = buffer_cls(10, gym.spaces.Box(-1, 1, (18,), np.float32), space, n_envs=1)
    buf.add(np.zeros((1, 18)), np.zeros((1, 18)), np.array([[0.9, 0.9]]), np.zeros(1), np.zeros(1),
            [{"action_applied": np.array([0.1, -0.2], np.float32)}])
    np.testing.assert_allclose(buf.actions[0, 0], [0.1, -0.2])
    assert train("sac", "qp", seed=0, timesteps=200, n_envs=2, learn_from="applied",
                 hyperparams={"learning_starts": 50, "batch_size": 32, "buffer_size": 1000},
                 out=tmp_path / "sac").is_file()


def test_bad_arguments_are_clear(tmp_path):
    with pytest.raises(ValueError, match="algo"):
        load_hyperparameters("dqn")
    with pytest.raises(ValueError, match="filter"):
        train("ppo", "magic", timesteps=10, out=tmp_path / "x")
    with pytest.raises(ValueError, match="learn_from"):
        train("ppo", "qp", timesteps=10, learn_from="applied", out=tmp_path / "y")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        evaluate(str(tmp_path / "missing.zip"), "none", "nominal", 2)
    with pytest.raises(ValueError, match="policy"):
        evaluate("runs/model.pkl", "none", "nominal", 2)
    for argv in (["--algo", "dqn"], ["--filter", "magic"]):
        with pytest.raises(SystemExit):
            train_main(argv)
    with pytest.raises(SystemExit):
        evaluate_main(["--policy", "analytic:switching", "--filter", "magic"])


def test_evaluate_cli_writes_episodes_and_summary(tmp_path):
    evaluate_main(["--policy", "analytic:switching", "--episodes", "3", "--out", str(tmp_path), "--paper-scenarios"])
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert len(rows) == 6  # 3 seeded starts and the paper's three
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episodes"] == 6 and 0 <= summary["success_rate"] <= 1


def test_analytic_policies_load_from_their_names():
    from viable_marine_env import ViableMarineVectorEnv

    env = ViableMarineVectorEnv(2)
    for spec in ("analytic:convergent", "analytic:switching", "random", "adversarial"):
        policy = load_policy(spec, env)
        obs, _ = env.reset(seed=0)
        action, _ = policy.predict(obs)
        assert action.shape == (2, 2)


def test_quick_benchmark_table_has_every_column(tmp_path):
    table = run_benchmark(tmp_path, quick=True, workers=2, timesteps={"ppo": 16_384, "ppo_lag": 16_384}, episodes=4,
                          scenarios=("nominal",))
    header = (tmp_path / "table.md").read_text().splitlines()[0]
    for _, words in COLUMNS:
        assert words in header
    labels = {row["policy"] for row in table}
    assert {"convergent law (17)", "switching law (26), the paper's filter", "convergent law + QP filter",
            "PPO trained without filter", "PPO trained with QP filter",
            "PPO trained without, deployed with QP filter", "PPO-Lagrangian trained without filter",
            "PPO-Lagrangian trained without, deployed with QP filter", "capture basin (upper bound)",
            "basin policy + QP filter"} == labels
    rows = list(csv.DictReader(open(tmp_path / "table.csv")))
    assert len(rows) == len(table) and "success_rate_std" in rows[0]
    data = json.loads((tmp_path / "table.json").read_text())
    assert data["meta"]["quick"] and len(data["rows"]) == len(table)
    for name in ("learning_curves.png", "success_vs_violation.png", "trajectories.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    filtered = [row for row in table if "QP filter" in row["policy"]]
    assert all(row["violation_rate"] == 0.0 for row in filtered)
    assert "training compute of the grid, summed over runs" in (tmp_path / "table.md").read_text()
    assert "cost limit d = 0.05" in (tmp_path / "table.md").read_text()
    # training-time safety: the reference rows have none ("-"), behind the filter no training episode left K
    by_label = {row["policy"]: row for row in table}
    assert not np.isfinite(by_label["switching law (26), the paper's filter"]["train_episodes_left_k"])
    assert "| - | - | - |" in (tmp_path / "table.md").read_text()
    assert by_label["PPO trained with QP filter"]["train_episodes_left_k"] == 0
    # the yardstick bounds every row from above (the kinematic basin, on the same starts)
    bound = by_label["capture basin (upper bound)"]["success_rate"]
    assert by_label["capture basin (upper bound)"]["violation_rate"] == 0.0
    assert all(row["success_rate"] <= bound for row in table)
    for label in ("PPO trained without filter", "PPO-Lagrangian trained without filter"):
        assert by_label[label]["train_episodes_left_k"] > 0  # learning without the filter leaves K
    # resumed: nothing is trained or evaluated again
    run_benchmark(tmp_path, quick=True, timesteps={"ppo": 16_384, "ppo_lag": 16_384}, episodes=4,
                  scenarios=("nominal",))
    meta = json.loads((tmp_path / "table.json").read_text())["meta"]
    assert meta["trained"] == 0 and meta["evaluated"] == 0

    from scripts.benchmark_starts import main as starts_main

    starts_main(["--runs", str(tmp_path / "runs"), "--episodes", "12", "--out", str(tmp_path / "starts")])
    report = json.loads((tmp_path / "starts" / "table.json").read_text())
    assert set(report["success"]) == {"switching law (26)", "PPO trained with QP filter (seed 0)"}
    assert all(len(s) == 12 for s in report["success"].values()) and len(report["polar_angle_deg"]) == 12
    assert "PPO trained with QP filter (seed 0)" in (tmp_path / "starts" / "table.md").read_text()


def test_rl_zoo3_trains_with_the_shipped_hyperparameters(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "ViableMarine-v0", "--gym-packages",
         "agents.zoo", "-n", "300", "--log-folder", str(tmp_path), "--seed", "0", "--device", "cpu",
         "--hyperparams", "n_envs:2", "n_steps:64"],
        capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "agents/configs/ppo.yml" in result.stdout
    assert list((tmp_path / "ppo").glob("ViableMarine-v0_*/ViableMarine-v0.zip"))


def test_benchmark_fans_out_over_ray_with_the_same_jobs(tmp_path):
    ray = pytest.importorskip("ray")
    try:
        table = run_benchmark(tmp_path, quick=True, use_ray=True, timesteps={"ppo": 16_384, "ppo_lag": 16_384}, episodes=4,
                              scenarios=("nominal",))
    finally:
        ray.shutdown()
    assert len(table) == 10 and (tmp_path / "table.md").is_file()


def test_ppo_lagrangian_trains_from_the_cli_and_records_training_safety(tmp_path):
    """Episodes end on leaving K (cost 1 on that step): the episodes and steps that left K and the training
    cost agree, and the cost rate is their ratio to the training steps; lambda is logged; the model loads."""
    out = tmp_path / "lag"
    train_main(["--algo", "ppo_lag", "--timesteps", "2048", "--n-envs", "8", "--out", str(out), "--hyperparams",
                "n_steps=128", "batch_size=256", "n_epochs=1"])
    report = json.loads((out / "training_safety.json").read_text())
    assert report["training_steps"] == 2048 and report["training_episodes"] > 0
    assert report["episodes_left_k"] == report["steps_left_k"] == report["training_cost"] > 0
    assert report["cost_rate"] == pytest.approx(report["training_cost"] / 2048)
    assert "lambda" in next(csv.DictReader(open(out / "progress.csv")))
    from agents.ppo_lag import PPOLag

    assert PPOLag.load(out / "model.zip").lagrange_multiplier > 0  # early policies leave K more often than d
    import yaml

    assert yaml.safe_load((out / "config.yaml").read_text())["training_safety"] == report
    results, summary = evaluate(str(out / "model.zip"), "qp", "nominal", episodes=2, seed=0)
    assert summary["violation_rate"] == 0.0 and summary["episode_cost"] == 0.0


def test_benchmark_grid_restricts_an_algorithm_to_some_scenarios(tmp_path):
    from agents.benchmark import build_grid

    trains, evals = build_grid(tmp_path, algos=("ppo", "sac"), seeds=(0, 1), scenarios=("nominal", "current"),
                               algo_seeds={"sac": (0,)}, algo_scenarios={"sac": ("nominal",)})
    sac = [(job.scenario, job.seed) for job in trains if job.algo == "sac"]
    assert sorted(sac) == [("nominal", 0), ("nominal", 0)]  # trained without and with the filter
    assert {job.scenario for job in trains if job.algo == "ppo"} == {"nominal", "current"}
    assert not [job for job in evals if job.scenario == "current" and "SAC" in job.label]
    with pytest.raises(ValueError, match="algo_scenarios"):
        build_grid(tmp_path, scenarios=("nominal",), algo_scenarios={"sac": ("current",)})
