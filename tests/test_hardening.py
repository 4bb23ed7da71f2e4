"""Bad input and silent failures (issue 11, "Defects"): each test failed on the code before its fix."""

import shutil
import subprocess
import tracemalloc
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import viable_marine_env  # noqa: F401
from safety_filter import QPSafetyFilter, SwitchingFilter
from viable_marine_env import ViableMarineEnv, ViableMarineVectorEnv
from viable_marine_env.viability import sample_viable_states

ROOT = Path(__file__).resolve().parents[1]


# -- the native vector env -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [lambda: ViableMarineVectorEnv(2), lambda: ViableMarineEnv()])
def test_reset_rejects_velocities_beyond_the_vehicles_range_and_names_the_bound(make):
    env = make()
    state = [-1.0, 0.0, 0.0, 1e3, 0.0, 0.0]
    states = [state, [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]] if isinstance(env, ViableMarineVectorEnv) else state
    with pytest.raises(ValueError, match=r"u_r.*\|u_r\| <= [0-9.]+ m/s"):
        env.reset(options={"state": states})
    limits = env.config.velocity_limits
    ok = [-1.0, 0.0, 0.0, 0.99 * limits[0], -0.99 * limits[1], 0.99 * limits[2]]
    env.reset(options={"state": [ok, ok] if isinstance(env, ViableMarineVectorEnv) else ok})  # inside: accepted
    with pytest.raises(ValueError, match=r"\br\b.*rad/s"):
        bad = [-1.0, 0.0, 0.0, 0.0, 0.0, -1.01 * limits[2]]
        env.reset(options={"state": [bad, bad] if isinstance(env, ViableMarineVectorEnv) else bad})


def test_a_diverging_step_is_a_terminating_violation_with_cost_never_a_nan_state():
    # a control period far beyond the RK4's stability for the yaw drag (0.45 |r| / m33 ~ 70 1/s at r = 1.9)
    env = ViableMarineVectorEnv(2, dt=1.0, substeps=1, terminate_on_violation=False, horizon=100.0)
    r = 0.99 * env.config.velocity_limits[2]
    env.reset(seed=0, options={"state": [[-1.0, 0.0, 0.0, 0.0, 0.0, r], [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the overflow inside the integration is the point
        for _ in range(20):
            obs, reward, terminated, truncated, info = env.step(np.zeros((2, 2)))
            assert np.all(np.isfinite(obs)) and np.all(np.isfinite(env.state)) and np.all(np.isfinite(reward))
            if terminated[0]:
                break
    assert terminated[0] and not terminated[1], "the diverging sub-env must end its episode"
    assert info["violation"][0] and info["cost"][0] == 1.0 and info["max_constraint"][0] == np.inf
    assert info["episode_cost"][0] >= 1.0 and info["_episode_cost"][0]
    assert not info["violation"][1] and info["cost"][1] == 0.0


# -- the filter's input --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [QPSafetyFilter.from_env, SwitchingFilter.from_env])
def test_filter_rejects_states_of_the_wrong_length(make):
    flt = make(gym.make("ViableMarine-v0"))
    with pytest.raises(ValueError, match=r"state.*6"):
        flt.filter(np.zeros((4, 5)) - [1, 0, 0, 0, 0], np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"state.*6"):
        flt.filter(np.array([-1.0, 0, 0, 0, 0, 0, 0]), np.zeros(2))


def test_weights_must_be_finite_and_positive():
    env = gym.make("ViableMarine-v0")
    for bad in [(1.0, np.inf), (1.0, np.nan), (0.0, 1.0), (-1.0, 1.0), (1.0,)]:
        with pytest.raises(ValueError, match=r"weights.*finite.*> 0"):
            QPSafetyFilter.from_env(env, weights=bad)


def _random_problems(n, seed=0):
    rng = np.random.default_rng(seed)
    s = sample_viable_states(n, seed)
    s[:, 3:] = rng.uniform([-0.3, -0.08, -0.6], [0.3, 0.08, 0.6], (n, 3))
    return s, rng.uniform([-0.3, -0.6], [0.3, 0.6], (n, 2))


def test_backend_answers_are_checked_against_the_rows_and_the_box():
    env = gym.make("ViableMarine-v0")
    flt = QPSafetyFilter.from_env(env, solver="osqp", eps_abs=1e-3, eps_rel=1e-3, polish=False)
    states, commands = _random_problems(1500, seed=7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w, info = flt.filter(states, commands)
    kept = info["status"] != "backup"
    row_norm = np.linalg.norm(flt.model.rows(states).A, axis=2)
    # a loose OSQP answers off by up to ~1e-3: each one the filter reports as solved meets every row and the box
    assert np.all(info["margins"][kept] >= -1e-6 * (1.0 + row_norm[kept]))
    assert np.all(np.abs(w) <= flt.model.command_high + 1e-9)
    assert np.all(info["backup_reason"][~kept] != "")


def test_a_wrong_backend_answer_goes_to_the_backup(monkeypatch):
    import qpsolvers

    env = gym.make("ViableMarine-v0")
    flt = QPSafetyFilter.from_env(env, solver="daqp")
    states, commands = _random_problems(200, seed=1)
    _, exact = QPSafetyFilter.from_env(env).filter(states, commands)
    monkeypatch.setattr(qpsolvers, "solve_qp", lambda P, q, *args, **kwargs: -q / np.diag(P.toarray()
                        if hasattr(P, "toarray") else P))  # "answers" the unconstrained minimum: the command
    w, info = flt.filter(states, commands)
    projected = exact["status"] == "active"
    assert projected.sum() > 10
    assert np.all(info["status"][projected] == "backup") and np.all(info["backup_reason"][projected] == "solver")
    assert np.all(info["margins"] >= -1e-6)  # the backup met the rows (the problems are feasible)


def test_solver_options_merge_over_the_tight_defaults_and_unknown_ones_raise():
    env = gym.make("ViableMarine-v0")
    flt = QPSafetyFilter.from_env(env, solver="osqp", max_iter=5000)
    assert flt.solver_options["max_iter"] == 5000
    assert flt.solver_options["eps_abs"] == 1e-10 and flt.solver_options["polish"] is True
    for solver, option in [("osqp", "eps_abss"), ("daqp", "tolerance_typo"), ("quadprog", "foo")]:
        with pytest.raises(ValueError, match=option):
            QPSafetyFilter.from_env(env, solver=solver, **{option: 1e-3})


def test_filter_status_is_an_int_enum_compatible_with_the_codes_and_names():
    from safety_filter import FilterStatus
    from safety_filter.filters import STATUS_NAMES
    from safety_filter.qp import ACTIVE, INACTIVE, INFEASIBLE, solve_batch

    assert (FilterStatus.INACTIVE, FilterStatus.ACTIVE, FilterStatus.BACKUP) == (0, 1, 2)
    assert INACTIVE is FilterStatus.INACTIVE and ACTIVE is FilterStatus.ACTIVE and INFEASIBLE == 2
    assert [STATUS_NAMES[s] for s in FilterStatus] == [s.label for s in FilterStatus] == ["inactive", "active",
                                                                                          "backup"]
    A, b = np.array([[[1.0, 0.0]], [[1.0, 0.0]]]), np.array([[1.0], [0.0]])
    sol = solve_batch(A, b, np.array([[0.5, 0.0], [0.5, 0.0]]), (1.0, 1.0), (-1, -1), (1, 1))
    assert list(sol.status) == [FilterStatus.INACTIVE, FilterStatus.ACTIVE]


def test_relaxed_backup_reports_the_backup_when_the_command_is_the_least_violating_one():
    env = gym.make("ViableMarine-v0")
    flt = QPSafetyFilter.from_env(env)
    # outside K (c1 > 0) and turning the wrong way: no command meets every row; the corner command is
    # itself among the least-violating ones, so the relaxed QP returns it unchanged
    state = np.array([-0.37345952, 1.03325328, -1.14417101, 0.39892352, -0.11738464, 0.96921923])
    command = np.array([0.3, -0.6])
    w, info = flt.filter(state, command)
    np.testing.assert_allclose(w, command)
    assert info["status"] == "backup" and info["backup"] and info["violation"] > 0
    assert info["intervened"], "the backup decided this command: the filter intervened"
    assert info["backup_reason"] == "infeasible"
    _, ok = flt.filter(*(a[0] for a in _random_problems(1)))
    assert ok["backup_reason"] == "" and not ok["backup"]
    _, nan = flt.filter(state, np.array([np.nan, 0.0]))
    assert nan["backup_reason"] == "invalid_command"


# -- the SB3 adapter -----------------------------------------------------------------------------------------------

def test_sb3_vec_env_attr_and_method_calls_respect_indices():
    from agents.sb3 import SB3VecEnv

    venv = SB3VecEnv(3)
    venv.seed(0)
    venv.reset()
    states = venv.get_attr("state", indices=[0, 2])
    assert len(states) == 2
    np.testing.assert_array_equal(states[0], venv.venv.state[0])
    np.testing.assert_array_equal(states[1], venv.venv.state[2])
    assert venv.get_attr("num_envs", indices=1) == [3]
    calls = []
    venv.venv.probe = lambda x: calls.append(x) or np.arange(3) * x
    assert venv.env_method("probe", 2) == [0, 2, 4] and calls == [2]  # one batched call, one result per env
    with pytest.raises(ValueError, match="indices"):
        venv.env_method("probe", 2, indices=[1])  # would act on the whole batch
    assert calls == [2]
    with pytest.raises(ValueError, match="indices"):
        venv.set_attr("probe", None, indices=[0])
    venv.set_attr("probe_value", 1.5)
    assert venv.get_attr("probe_value") == [1.5] * 3
    venv.close()


# -- the env's flags and the current -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["check_substeps", "terminate_on_violation", "terminate_on_success"])
def test_boolean_flags_reject_strings(name):
    with pytest.raises(ValueError, match=rf"{name}='False'.*True or False"):
        gym.make("ViableMarine-v0", **{name: "False"})
    with pytest.raises(ValueError, match=name):
        ViableMarineVectorEnv(2, **{name: "true"})
    assert getattr(ViableMarineEnv(**{name: np.bool_(False)}).config, name) is False


def test_a_tiny_control_period_with_a_random_current_does_not_preallocate_the_episode():
    env = ViableMarineEnv(dt=1e-6, current="random")
    venv = ViableMarineVectorEnv(2, dt=1e-6, current="random")
    env.reset(seed=1)  # the first call imports and compiles
    venv.reset(seed=1)
    tracemalloc.start()
    env.reset(seed=0)
    venv.reset(seed=0)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 5e6, f"a reset allocated {peak / 1e6:.0f} MB"
    for _ in range(3):
        env.step([0.2, 0.1])
        venv.step(np.array([[0.2, 0.1], [0.2, 0.1]]))
    np.testing.assert_allclose(venv.state[0], env.state, atol=1e-12)  # sub-env 0 is the single env of seed 0
    assert np.all(np.isfinite(venv.current[0])) and env.current[0] <= 0.05


def test_long_horizons_keep_the_same_current_noise_as_short_ones():
    from viable_marine_env.currents import GaussMarkovCurrent

    model = GaussMarkovCurrent()
    _, _, short = model.initial(np.random.default_rng(3), 600)
    assert isinstance(short, np.ndarray) and short.shape == (600, 2)  # the usual horizons: drawn at reset, as before
    _, _, long = model.initial(np.random.default_rng(3), 10**7)
    rows = np.array([long[k] for k in (0, 1, 5000, 5000, 10**7 - 1)])
    assert rows.shape == (5, 2) and np.all(np.isfinite(rows)) and np.array_equal(rows[2], rows[3])
    _, _, again = model.initial(np.random.default_rng(3), 10**7)
    assert np.array_equal(again[5000], rows[2]) and np.array_equal(again[10**7 - 1], rows[4])  # reproducible
    assert abs(np.mean([long[k][0] for k in range(0, 40000, 7)])) < 0.05  # standard normal noise


# -- the command lines ---------------------------------------------------------------------------------------------

def test_policy_kwargs_are_parsed_never_evaluated(tmp_path):
    import torch.nn as nn

    from agents.train import _algorithm_kwargs

    flag = tmp_path / "pwned"
    with pytest.raises(ValueError, match="policy_kwargs"):
        _algorithm_kwargs("ppo", {"policy_kwargs": f"__import__('pathlib').Path({str(flag)!r}).touch()"}, 2)
    assert not flag.exists()
    for text in ["dict(net_arch=[64, 64], activation_fn=nn.Tanh)", "{'net_arch': [64, 64], 'activation_fn': nn.Tanh}"]:
        _, kwargs = _algorithm_kwargs("ppo", {"policy_kwargs": text}, 2)
        assert kwargs["policy_kwargs"] == {"net_arch": [64, 64], "activation_fn": nn.Tanh}
    _, kwargs = _algorithm_kwargs("ppo", {"policy_kwargs": "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), "
                                                           "log_std_init=-0.5, ortho_init=False)"}, 2)
    assert kwargs["policy_kwargs"] == {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "log_std_init": -0.5,
                                       "ortho_init": False}
    for bad in ["nn.Module", "dict(net_arch=os.system)", "dict(**x)", "[1, 2]", "nn.Tanh()"]:
        with pytest.raises(ValueError, match="policy_kwargs"):
            _algorithm_kwargs("ppo", {"policy_kwargs": bad}, 2)


@pytest.mark.parametrize("argument, message", [({"checkpoint_freq": -5}, "checkpoint_freq"),
                                               ({"timesteps": -100}, "timesteps"), ({"timesteps": 0}, "timesteps"),
                                               ({"n_envs": -1}, "n_envs")])
def test_train_rejects_negative_counts_before_it_trains(tmp_path, argument, message):
    from agents.train import train

    with pytest.raises(ValueError, match=rf"{message}=-?[0-9]+ is not allowed.*>= "):
        train("ppo", out=tmp_path / "run", **{"timesteps": 64, "n_envs": 2, **argument},
              hyperparams={"n_timesteps": 64, "n_steps": 32, "batch_size": 32, "n_epochs": 1})
    assert not (tmp_path / "run" / "model.zip").exists()


def test_train_cli_rejects_a_negative_timesteps_with_a_nonzero_exit(tmp_path):
    from agents.train import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--timesteps", "-100", "--out", str(tmp_path / "run")])
    assert exit_info.value.code != 0 and not (tmp_path / "run" / "model.zip").exists()


def test_benchmark_rejects_zero_episodes(tmp_path):
    from agents.benchmark import build_grid, main

    with pytest.raises(ValueError, match=r"episodes=0 is not allowed.*>= 1"):
        build_grid(tmp_path, quick=True, episodes=0)
    with pytest.raises(SystemExit) as exit_info:
        main(["--quick", "--episodes", "0", "--out", str(tmp_path / "b")])
    assert exit_info.value.code != 0
    _, evals = build_grid(tmp_path, quick=True, episodes=3)
    assert {job.episodes for job in evals} == {3}


def test_model_is_saved_atomically(tmp_path, monkeypatch):
    import stable_baselines3 as sb3

    from agents.train import train

    def killed_save(self, path, *args, **kwargs):  # a save that dies half-way (as a killed process would)
        Path(path).write_bytes(b"PK\x03\x04 truncated")
        raise KeyboardInterrupt

    monkeypatch.setattr(sb3.PPO, "save", killed_save)
    with pytest.raises(KeyboardInterrupt):
        train("ppo", timesteps=64, n_envs=2, out=tmp_path / "run",
              hyperparams={"n_steps": 32, "batch_size": 32, "n_epochs": 1})
    assert not (tmp_path / "run" / "model.zip").exists()
    assert not list((tmp_path / "run").glob("*.zip*")), "the partial file is removed"


def test_resume_retrains_a_corrupt_model_and_keeps_a_valid_one(tmp_path, monkeypatch, capsys):
    import zipfile

    import agents.benchmark as bench

    trains, _ = bench.build_grid(tmp_path, quick=True)
    corrupt, valid = Path(trains[0].out), Path(trains[1].out)
    for run in (corrupt, valid):
        run.mkdir(parents=True)
    (corrupt / "model.zip").write_bytes(b"PK\x03\x04 truncated by a killed save")
    with zipfile.ZipFile(valid / "model.zip", "w") as z:  # what SB3 writes: data and the policy's weights
        z.writestr("data", "{}")
        z.writestr("policy.pth", b"weights")
    seen = []

    class Stop(Exception):
        pass

    def execute(function, jobs, *args):
        seen.append(list(jobs))
        raise Stop

    monkeypatch.setattr(bench, "_execute", execute)
    with pytest.raises(Stop):
        bench.run_benchmark(tmp_path, quick=True)
    outs = {job.out for job in seen[0]}
    assert str(corrupt) in outs and str(valid) not in outs
    assert "corrupt" in capsys.readouterr().err


# -- the main job's outputs ----------------------------------------------------------------------------------------

def test_main_jobs_default_output_folder_is_ignored_by_git():
    import scripts.main as main_job

    if shutil.which("git") is None or subprocess.run(["git", "rev-parse"], cwd=ROOT, capture_output=True).returncode:
        pytest.skip("not a git work tree")
    probe = Path(main_job.DEFAULT_OUT) / "paper_fig7.png"
    result = subprocess.run(["git", "check-ignore", "-q", str(probe)], cwd=ROOT)
    assert result.returncode == 0, f"{main_job.DEFAULT_OUT}/ is not ignored: ./dev main would leave it untracked"
