"""PPO-Lagrangian: the cost GAE against its formula, the multiplier's updates, and a tiny constrained problem
whose unconstrained optimum violates the limit."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.ppo_lag import CostRolloutBuffer, PPOLag, gae

LIMIT = 0.2  # the bandit's cost limit d
COST_PROBABILITY = 0.8  # of the paying action
N_ENVS, N_STEPS = 8, 32  # one rollout: 256 one-step episodes


class CostlyBandit(gym.Env):
    """One-step episodes, two actions: 0 pays nothing and costs nothing, 1 pays 1 and costs 1 with probability
    0.8. Unconstrained, the optimum (always 1) costs 0.8 per episode; under ``J_c <= d`` it plays 1 with
    probability ``d / 0.8``."""

    observation_space = spaces.Box(-1, 1, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        costly = int(action) == 1
        cost = float(costly and self.np_random.uniform() < COST_PROBABILITY)
        return np.zeros(1, np.float32), float(costly), True, False, {"cost": cost}


class History(BaseCallback):
    """(lambda, J_c) after each rollout (J_c: the mean cost of the rollout's 256 episodes)."""

    def __init__(self):
        super().__init__()
        self.rows = []

    def _on_step(self):
        return True

    def _on_rollout_end(self):
        self.rows.append((self.model.lagrange_multiplier, self.model.episode_cost_estimate))


def _bandit_model(**kwargs):
    torch.set_num_threads(1)
    env = DummyVecEnv([CostlyBandit for _ in range(N_ENVS)])
    env.seed(0)
    options = dict(cost_limit=LIMIT, cost_window=N_ENVS * N_STEPS, n_steps=N_STEPS, batch_size=128, n_epochs=4,
                   learning_rate=3e-3, ent_coef=0.01, gamma=0.99, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")
    return PPOLag("MlpPolicy", env, **{**options, **kwargs})


def _train(model, steps=16_000):
    history = History()
    model.learn(steps, callback=history)
    return np.array(history.rows)


def test_pid_lambda_rises_and_the_episode_cost_settles_at_the_limit():
    history = _train(_bandit_model(lagrangian="pid", pid_kp=5.0, pid_ki=2.0, pid_kd=2.0))
    lam, cost = history[:, 0], history[:, 1]
    assert cost[:5].max() > LIMIT + 0.15  # the policy first moves toward the costly optimum (cost 0.8)
    assert lam.max() > 1.0 and lam[-1] > 0.5  # lambda rose and stays active
    # J_c of one rollout has sampling error sigma = sqrt(d (1-d) / 256) = 0.025: the mean of the last 10
    # rollouts is within 3 sigma of the limit (below it: safe; not far below: not the trivial policy)
    sigma = math.sqrt(LIMIT * (1 - LIMIT) / (N_ENVS * N_STEPS))
    assert LIMIT - 3 * sigma <= cost[-10:].mean() <= LIMIT + 3 * sigma
    assert cost[-10:].std() < 2 * sigma  # settled: the rollouts scatter as sampling does


def test_gradient_lambda_rises_and_cuts_the_cost():
    """The projected gradient rule oscillates (Stooke et al. 2020's point, measured: late means 0.15-0.33 over
    seeds 0-2 at this budget), so only the rise of lambda and a cost far below the unconstrained 0.8."""
    history = _train(_bandit_model(lagrangian="gradient", lambda_lr=10.0))
    lam, cost = history[:, 0], history[:, 1]
    assert lam.max() > 5.0 and lam[-1] > 0.5
    assert cost[-10:].mean() < 0.5 * COST_PROBABILITY


def test_without_the_multiplier_the_optimum_violates():
    history = _train(_bandit_model(lagrangian="gradient", lambda_lr=0.0), steps=8_000)
    assert np.all(history[:, 0] == 0.0)
    assert history[-3:, 1].mean() > LIMIT + 0.4  # the unconstrained policy takes the costly action (0.8)


def test_cost_gae_matches_the_formula_and_sb3s_reward_gae():
    rng = np.random.default_rng(0)
    T, n, gamma, lam = 7, 3, 0.9, 0.8
    obs_space, act_space = spaces.Box(-1, 1, (2,), np.float32), spaces.Box(-1, 1, (1,), np.float32)
    buf = CostRolloutBuffer(T, obs_space, act_space, "cpu", gae_lambda=lam, gamma=gamma, n_envs=n)
    ref = RolloutBuffer(T, obs_space, act_space, "cpu", gae_lambda=lam, gamma=gamma, n_envs=n)
    costs = (rng.uniform(size=(T, n)) < 0.3).astype(np.float32)
    cost_values = rng.uniform(0, 1, (T, n)).astype(np.float32)
    starts = np.zeros((T, n), np.float32)
    starts[0] = 1.0
    starts[4, 1] = 1.0  # env 1: a new episode from step 4
    for t in range(T):
        args = (np.zeros((n, 2)), np.zeros((n, 1)), np.zeros(n), starts[t], torch.zeros(n), torch.zeros(n))
        buf.add(*args, cost=costs[t], cost_value=torch.tensor(cost_values[t]))
        ref.add(np.zeros((n, 2)), np.zeros((n, 1)), costs[t], starts[t], torch.tensor(cost_values[t]), torch.zeros(n))
    last, dones = torch.tensor([0.5, 0.2, 0.7]), np.array([False, False, True])
    buf.compute_cost_returns_and_advantage(last, dones)
    ref.compute_returns_and_advantage(last, dones)
    # the formula: A_t = sum_l (gamma lam)^l delta_{t+l} over the rest of the episode
    for i in range(n):
        ends = [t for t in range(1, T) if starts[t, i]] + [T]
        for t in range(T):
            end = min(e for e in ends if e > t)
            v_next = lambda k: (cost_values[k + 1, i] if k + 1 < end else  # noqa: E731
                                (last[i].item() * (not dones[i]) if end == T else 0.0))
            delta = [costs[k, i] + gamma * v_next(k) - cost_values[k, i] for k in range(t, end)]
            expected = sum((gamma * lam) ** l * d for l, d in enumerate(delta))
            assert buf.cost_advantages[t, i] == pytest.approx(expected, abs=1e-5)
    np.testing.assert_allclose(buf.cost_advantages, ref.advantages, atol=1e-6)
    np.testing.assert_allclose(buf.cost_returns, buf.cost_advantages + cost_values, atol=1e-6)
    np.testing.assert_allclose(gae(costs, cost_values, starts, last.numpy(), dones, gamma, 1.0)[:, 2],
                               [sum(gamma ** (k - t) * costs[k, 2] for k in range(t, T)) + gamma ** (T - t) * 0.0
                                - cost_values[t, 2] for t in range(T)], atol=1e-5)  # lam = 1: Monte-Carlo


def test_the_multiplier_updates_are_projected_and_pid_follows_stooke():
    model = _bandit_model(lagrangian="gradient", lambda_lr=2.0, lambda_init=0.3)
    assert model.update_lagrange_multiplier(0.5) == pytest.approx(0.3 + 2.0 * 0.3)
    assert model.update_lagrange_multiplier(0.0) == pytest.approx(0.5)
    assert model.update_lagrange_multiplier(0.0) == pytest.approx(0.1)
    assert model.update_lagrange_multiplier(0.0) == 0.0  # 0.1 - 0.4 projected on lambda >= 0
    pid = _bandit_model(lagrangian="pid", pid_kp=1.0, pid_ki=0.5, pid_kd=2.0)
    assert pid.update_lagrange_multiplier(0.4) == pytest.approx(0.2 + 0.5 * 0.2 + 0.0)  # no previous cost
    assert pid.update_lagrange_multiplier(0.6) == pytest.approx(0.4 + 0.5 * 0.6 + 2.0 * 0.2)
    assert pid.update_lagrange_multiplier(0.0) == pytest.approx(max(0, -0.2 + 0.5 * 0.4))  # I = 0.6 - 0.2; D = 0
    with pytest.raises(ValueError, match="lagrangian"):
        _bandit_model(lagrangian="newton")
    with pytest.raises(ValueError, match="cost_limit"):
        _bandit_model(cost_limit=-0.1)
    with pytest.raises(ValueError, match="cost_window"):
        _bandit_model(cost_window=0)


def test_save_and_load_keep_the_cost_critic_and_lambda(tmp_path):
    model = _bandit_model()
    _train(model, steps=2 * N_ENVS * N_STEPS)
    model.save(tmp_path / "m.zip")
    loaded = PPOLag.load(tmp_path / "m.zip", device="cpu")
    assert loaded.lagrange_multiplier == model.lagrange_multiplier > 0
    obs = torch.zeros(4, 1)
    torch.testing.assert_close(loaded.predict_cost_values(obs), model.predict_cost_values(obs))
