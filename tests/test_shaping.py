"""agents.shaping: potential-based shaping by the capture basin's minimum time, and the start curriculum."""

import numpy as np
import pytest
import yaml
from gymnasium.vector import AutoresetMode

from agents.sb3 import SB3VecEnv
from agents.shaping import BasinPotential, CurriculumVectorEnv, PotentialShapingVecEnv, StartCurriculum
from agents.train import make_training_env, train
from safety_filter import wrap_with_filter
from viable_marine_env import ViableMarineVectorEnv
from viable_marine_env.reachability import CaptureBasin
from viable_marine_env.viability import viability_constraints


@pytest.fixture(scope="module")
def basin():
    return CaptureBasin.compute(resolution="coarse", progress=False)  # ~2 s, cached on disk


def _venv(n, horizon=1.0):
    base = ViableMarineVectorEnv(n, autoreset_mode=AutoresetMode.SAME_STEP, horizon=horizon)
    return SB3VecEnv(wrap_with_filter(base, "qp"))


def test_the_potential_is_minus_the_capped_minimum_time(basin):
    pot = BasinPotential(basin, weight=3.0, t_cap=5.0)
    eta = np.array([[-0.9, 0.0, 0.0], [-0.3, -1.0, 0.9], [0.5, 0.0, 0.0]])  # easy, hard, off K
    t = basin.time_to_goal(eta)
    assert np.isfinite(t[:2]).all() and np.isinf(t[2])
    np.testing.assert_allclose(pot.of_poses(eta), -3.0 * np.minimum(t, 5.0))
    assert pot.of_poses(eta)[2] == -15.0  # off K: the cap, finite
    with pytest.raises(ValueError, match="weight"):
        BasinPotential(basin, weight=0.0)


def test_shaping_telescopes_over_an_episode(basin):
    """sum_t gamma^t F_t = gamma^T Phi(s_T) - Phi(s_0), and shaped - raw reward = F at every step."""
    n, gamma, steps = 4, 0.97, 20  # a 1 s horizon: every episode ends at step 20 (truncation)
    pot = BasinPotential(basin, weight=2.0)
    raw, shaped = _venv(n), PotentialShapingVecEnv(_venv(n), pot, gamma)
    raw.seed(3)
    shaped.seed(3)
    obs_raw, obs0 = raw.reset(), shaped.reset()
    np.testing.assert_array_equal(obs_raw, obs0)
    rng = np.random.default_rng(0)
    discounted = np.zeros(n)
    total_f = np.zeros(n)
    for t in range(steps):
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        _, r_raw, d_raw, _ = raw.step(a)
        _, r_shaped, done, infos = shaped.step(a)
        f = np.array([info["shaping"] for info in infos])
        scale = max(1.0, np.abs(r_shaped).max())
        np.testing.assert_allclose(r_shaped - r_raw, f, atol=4 * np.finfo(np.float32).eps * scale)
        discounted += gamma ** t * f
        total_f += f
        np.testing.assert_array_equal(done, d_raw)
    assert done.all()
    final = np.array([info["terminal_observation"] for info in infos])
    expected = gamma ** steps * pot(final) - pot(obs0)
    np.testing.assert_allclose(discounted, expected, rtol=1e-12, atol=1e-9)
    assert np.abs(total_f).max() > 1e-3  # the random commands moved the vehicles: the check is not 0 = 0


def test_the_curriculum_draws_in_K_easy_first_then_all(basin):
    cur = StartCurriculum(basin, total_steps=1000, pool_size=2000, start_quantile=0.3, ramp=0.5, hard_time=3.0,
                          hard_weight=4.0, seed=5)
    assert cur.admitted_share(0.0) == pytest.approx(0.3) and cur.admitted_share(0.5) == 1.0
    early = cur.draw(500)
    assert np.max(viability_constraints(early[:, :3], basin.problem.sensor)) <= -0.05 + 1e-12
    limit = np.sort(cur.time)[int(np.ceil(0.3 * len(cur.pool))) - 1]
    assert np.all(basin.time_to_goal(early) <= limit + 1e-9)
    cur.steps = 1000  # past the ramp: the whole pool, hard starts 4 times as likely
    late = basin.time_to_goal(cur.draw(4000))
    share_pool = np.mean(cur.time >= 3.0)
    expected = 4 * share_pool / (4 * share_pool + 1 - share_pool)
    assert np.mean(late >= 3.0) == pytest.approx(expected, abs=0.03)
    assert late.max() > limit
    with pytest.raises(ValueError, match="hard_weight"):
        StartCurriculum(basin, hard_weight=0.5, pool_size=10)


def test_the_curriculum_env_starts_every_episode_from_the_pool(basin):
    cur = StartCurriculum(basin, total_steps=10_000, pool_size=500, seed=2)
    env = CurriculumVectorEnv(3, cur, autoreset_mode=AutoresetMode.SAME_STEP, horizon=0.2)
    pool = {tuple(s) for s in cur.pool.round(12)}
    env.reset(seed=0)
    starts = [env.state.copy()]
    for _ in range(4):  # 0.2 s horizon: the episodes end at step 4 and restart from the pool
        env.step(np.zeros((3, 2)))
    starts.append(env.state.copy())
    for s in starts:
        assert all(tuple(row) in pool for row in s.round(12))
    assert cur.steps == 12
    given = cur.pool[:3]
    env.reset(options={"state": given})  # a given start still wins
    np.testing.assert_array_equal(env.state, given)


def test_bad_shaping_arguments_are_clear():
    with pytest.raises(ValueError, match="shaping='potential' is not known"):
        make_training_env(2, "qp", shaping="potential")
    with pytest.raises(ValueError, match="curriculum='time' needs vec_env='native'"):
        make_training_env(2, "qp", vec_env="dummy", curriculum="time")
    with pytest.raises(ValueError, match="gamma"):
        PotentialShapingVecEnv(_venv(1), lambda obs: np.zeros(len(obs)), gamma=1.5)


def test_a_few_hundred_steps_with_shaping_curriculum_and_filter_gain(tmp_path):
    path = train("ppo", "qp", seed=0, timesteps=256, n_envs=4, out=tmp_path / "run",
                 hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1}, env_kwargs={"horizon": 1.0},
                 filter_kwargs={"gamma": 4.0}, shaping="basin", shaping_weight=2.0, curriculum="time")
    assert path.is_file()
    config = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert config["shaping"] == "basin" and config["curriculum"] == "time"
    assert config["filter_kwargs"] == {"gamma": 4.0}
    assert config["training_safety"]["episodes_left_k"] == 0


def test_fine_tuning_starts_from_the_given_weights_and_std(tmp_path):
    small = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "learning_rate": 1e-12}
    first = train("ppo", "qp", seed=0, timesteps=64, n_envs=2, hyperparams=small, out=tmp_path / "a")
    second = train("ppo", "qp", seed=1, timesteps=64, n_envs=2, hyperparams=small, out=tmp_path / "b",
                   init_from=first, init_log_std=-1.6)
    from stable_baselines3 import PPO

    a, b = PPO.load(first).policy.state_dict(), PPO.load(second).policy.state_dict()
    for key in a:  # a learning rate of 1e-12: the weights are the first run's up to rounding
        if key != "log_std":
            np.testing.assert_allclose(a[key].numpy(), b[key].numpy(), atol=1e-6)
    np.testing.assert_allclose(b["log_std"].numpy(), -1.6, atol=1e-6)
    with pytest.raises(FileNotFoundError, match="init_from"):
        train("ppo", "qp", timesteps=64, n_envs=2, hyperparams=small, out=tmp_path / "c", init_from=tmp_path / "x.zip")


def test_distillation_fits_the_basin_policy():
    """One DAgger round's fit brings the network's mean action closer to the teacher's labels."""
    import torch
    from stable_baselines3 import PPO

    from agents.imitation import _fit, _rollout_labels
    from agents.sb3 import SB3VecEnv
    from viable_marine_env.viability import sample_viable_states

    teacher = CaptureBasin.compute(progress=False).policy()
    rng = np.random.default_rng(0)
    x, y, success = _rollout_labels(None, teacher, sample_viable_states(3, 77, margin=0.05), {"gamma": 4.0}, 1.0, rng)
    assert len(x) == len(y) > 100 and 0.0 <= success <= 1.0
    model = PPO("MlpPolicy", SB3VecEnv(1), seed=0, device="cpu", n_steps=32, batch_size=32)

    def mse():
        with torch.no_grad():
            mean = model.policy.get_distribution(torch.as_tensor(x)).distribution.mean.numpy()
        return float(np.mean((mean - y) ** 2))

    before = mse()
    _fit(model, x, y, epochs=20, batch=256, lr=1e-3, rng=rng)
    assert mse() < 0.5 * before
