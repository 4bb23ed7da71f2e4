"""PPO-Lagrangian: SB3's PPO on a constrained MDP (reward, and a safety cost from ``info["cost"]``).

The problem is ``max_pi J_r(pi)`` subject to ``J_c(pi) <= d``, ``J_c`` the expected episode cost and
``d`` the cost limit. Its Lagrangian relaxation ``min_{lambda >= 0} max_pi J_r - lambda (J_c - d)``
is solved by alternating (as in OmniSafe's ``PPOLag`` and Ray et al., *Benchmarking Safe Exploration*,
2019):

- a **cost critic** ``V_c`` (a second MLP, its own Adam optimizer) fitted to the cost returns;
  cost advantages ``A_c`` by GAE(gamma, gae_lambda) on the step costs ``info["cost"]``, centred over
  the rollout but not scaled (their size is what lambda weighs);
- the **multiplier** ``lambda >= 0`` updated once per rollout from ``J_c``, the mean episode cost of
  the ``cost_window`` most recent finished episodes: projected gradient ascent
  ``lambda <- max(0, lambda + lambda_lr (J_c - d))`` (``lagrangian="gradient"``), or the PID rule of
  Stooke, Achiam & Abbeel, *Responsive Safety in RL by PID Lagrangian Methods* (ICML 2020, Alg. 2):
  ``e = J_c - d; I <- max(0, I + e); D <- max(0, J_c - J_c,prev); lambda <- max(0, Kp e + Ki I + Kd D)``
  (``lagrangian="pid"``);
- the **policy** by PPO's clipped surrogate on ``(A_r - lambda A_c) / (1 + lambda)`` (OmniSafe's
  PPOLag), ``A_r`` standardised per minibatch as SB3 does. Dividing by ``1 + lambda`` keeps the
  step size bounded as lambda grows (the surrogate tends to ``-A_c``).

TensorBoard: ``lagrangian/lambda``, ``lagrangian/cost_limit``, ``safety/ep_cost_mean`` (the ``J_c``
of the update), ``train/cost_value_loss``, ``train/cost_explained_variance``.

    model = PPOLag("MlpPolicy", env, cost_limit=0.05, lagrangian="pid")
    model.learn(100_000)
"""

from __future__ import annotations

from collections import deque
from typing import Any, Generator, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from torch import nn
from torch.nn import functional as F

__all__ = ["PPOLag", "CostRolloutBuffer", "CostRolloutBufferSamples", "gae", "LAGRANGIANS"]

LAGRANGIANS = ("gradient", "pid")


def gae(rewards: np.ndarray, values: np.ndarray, episode_starts: np.ndarray, last_values: np.ndarray,
        dones: np.ndarray, gamma: float, gae_lambda: float) -> np.ndarray:
    """Generalised advantage estimates (Schulman et al. 2016) of a rollout ``(T, n_envs)``.

    ``delta_t = r_t + gamma V(s_{t+1}) (1 - start_{t+1}) - V(s_t)``,
    ``A_t = delta_t + gamma gae_lambda (1 - start_{t+1}) A_{t+1}``, with ``V(s_T) = last_values`` and
    ``start_T = dones`` (SB3's convention: ``episode_starts[t]`` marks that ``s_t`` begins an episode).

    :param rewards: per-step rewards or costs, ``(T, n_envs)``
    :param values: the critic's values of the visited states, ``(T, n_envs)``
    :param episode_starts: 1 where a step starts an episode, ``(T, n_envs)``
    :param last_values: values of the states after the last step, ``(n_envs,)``
    :param dones: whether the last step ended an episode, ``(n_envs,)``
    :param gamma: discount factor
    :param gae_lambda: GAE's bias-variance factor (1: Monte-Carlo returns with bootstrap)
    :return: the advantages, ``(T, n_envs)`` float32
    """
    T = len(rewards)
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in reversed(range(T)):
        if t == T - 1:
            non_terminal, next_values = 1.0 - np.asarray(dones, dtype=np.float64), np.asarray(last_values)
        else:
            non_terminal, next_values = 1.0 - episode_starts[t + 1], values[t + 1]
        delta = rewards[t] + gamma * next_values * non_terminal - values[t]
        last = delta + gamma * gae_lambda * non_terminal * last
        advantages[t] = last
    return advantages


class CostRolloutBufferSamples(NamedTuple):
    """SB3's rollout samples plus the cost critic's old values, cost advantages and cost returns."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_cost_values: th.Tensor
    cost_advantages: th.Tensor
    cost_returns: th.Tensor


class CostRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` that also stores the step costs and the cost critic's values, and computes
    the cost advantages and returns by the same GAE as the reward's (:func:`gae`)."""

    _COST_ARRAYS = ("costs", "cost_values", "cost_advantages", "cost_returns")

    def reset(self) -> None:
        for name in self._COST_ARRAYS:
            setattr(self, name, np.zeros((self.buffer_size, self.n_envs), dtype=np.float32))
        super().reset()

    def add(self, obs, action, reward, episode_start, value, log_prob, cost=None, cost_value=None) -> None:
        """SB3's ``add`` plus ``cost`` (``(n_envs,)``) and ``cost_value`` (the cost critic's ``V_c(s)``)."""
        pos = self.pos
        super().add(obs, action, reward, episode_start, value, log_prob)
        if cost is not None:
            self.costs[pos] = np.asarray(cost, dtype=np.float32)
        if cost_value is not None:
            self.cost_values[pos] = cost_value.clone().cpu().numpy().flatten()

    def compute_cost_returns_and_advantage(self, last_cost_values: th.Tensor, dones: np.ndarray,
                                           gamma: float | None = None) -> None:
        """GAE of the costs (not centred here: the algorithm centres them) and the TD(lambda) cost returns.

        :param gamma: the costs' discount (None: the buffer's, the reward's)
        """
        last = last_cost_values.clone().cpu().numpy().flatten()
        self.cost_advantages = gae(self.costs, self.cost_values, self.episode_starts, last, dones,
                                   self.gamma if gamma is None else gamma, self.gae_lambda)
        self.cost_returns = self.cost_advantages + self.cost_values

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:
        assert self.full, "the rollout buffer is not full"
        if not self.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns", "cost_values",
                         "cost_advantages", "cost_returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        total = self.buffer_size * self.n_envs
        indices = np.random.permutation(total)
        batch_size = batch_size or total
        for start in range(0, total, batch_size):
            yield self._get_samples(indices[start:start + batch_size])

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> CostRolloutBufferSamples:
        data = (self.observations[batch_inds], self.actions[batch_inds].astype(np.float32, copy=False),
                self.values[batch_inds].flatten(), self.log_probs[batch_inds].flatten(),
                self.advantages[batch_inds].flatten(), self.returns[batch_inds].flatten(),
                self.cost_values[batch_inds].flatten(), self.cost_advantages[batch_inds].flatten(),
                self.cost_returns[batch_inds].flatten())
        return CostRolloutBufferSamples(*map(self.to_torch, data))


class PPOLag(PPO):
    """PPO-Lagrangian (see the module docstring). The arguments are PPO's, plus:

    :param cost_limit: ``d``, the tolerated mean episode cost (>= 0); with the 0/1 episode cost of
        ``ViableMarine-v0`` (episodes end on leaving K), the tolerated probability of leaving K per episode
    :param lagrangian: ``"gradient"`` (projected gradient ascent) or ``"pid"`` (Stooke et al. 2020)
    :param lambda_init: the initial multiplier (>= 0)
    :param lambda_lr: step size of the gradient update (>= 0)
    :param pid_kp: proportional gain of the PID update (>= 0)
    :param pid_ki: integral gain of the PID update (>= 0)
    :param pid_kd: derivative gain of the PID update (>= 0)
    :param lambda_max: an upper bound of lambda (None: none)
    :param cost_window: number of recent finished episodes whose mean cost is ``J_c`` (>= 1)
    :param cost_gamma: discount of the cost returns (None: ``gamma``)
    :param cost_net_arch: hidden layers of the cost critic (tanh, as SB3's MlpPolicy)
    :param cost_learning_rate: the cost critic's learning rate (None: PPO's ``learning_rate`` if a float)
    """

    def __init__(self, policy, env, *args, cost_limit: float = 0.05, lagrangian: str = "pid",
                 lambda_init: float = 0.0, lambda_lr: float = 1.0, pid_kp: float = 1.0, pid_ki: float = 0.5,
                 pid_kd: float = 1.0, lambda_max: float | None = None, cost_window: int = 100,
                 cost_gamma: float | None = None, cost_net_arch: tuple[int, ...] | list[int] = (64, 64),
                 cost_learning_rate: float | None = None, _init_setup_model: bool = True, **kwargs: Any):
        def non_negative(name, value):
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
                    and value >= 0):
                raise ValueError(f"{name}={value!r} is not allowed: {name} must be a finite number >= 0")
            return float(value)

        if lagrangian not in LAGRANGIANS:
            raise ValueError(f"lagrangian={lagrangian!r} is not known: choose one of {LAGRANGIANS}")
        if isinstance(cost_window, bool) or int(cost_window) != cost_window or cost_window < 1:
            raise ValueError(f"cost_window={cost_window!r} is not allowed: an integer >= 1")
        self.cost_limit = non_negative("cost_limit", cost_limit)
        self.lagrangian = lagrangian
        self.lambda_init = non_negative("lambda_init", lambda_init)
        self.lambda_lr = non_negative("lambda_lr", lambda_lr)
        self.pid_kp, self.pid_ki, self.pid_kd = (non_negative("pid_kp", pid_kp), non_negative("pid_ki", pid_ki),
                                                 non_negative("pid_kd", pid_kd))
        self.lambda_max = None if lambda_max is None else non_negative("lambda_max", lambda_max)
        self.cost_window = int(cost_window)
        self.cost_gamma = None if cost_gamma is None else non_negative("cost_gamma", cost_gamma)
        self.cost_net_arch = [int(n) for n in cost_net_arch]
        self.cost_learning_rate = cost_learning_rate
        self.lagrange_multiplier = self.lambda_init
        # PID state: the integral starts where lambda does (lambda_init = Ki I_0)
        self._pid_integral = self.lambda_init / self.pid_ki if self.pid_ki > 0 else 0.0
        self._pid_previous_cost: float | None = None
        self._episode_costs: deque = deque(maxlen=self.cost_window)
        self._running_cost: np.ndarray | None = None
        kwargs.setdefault("rollout_buffer_class", CostRolloutBuffer)
        super().__init__(policy, env, *args, _init_setup_model=False, **kwargs)
        if _init_setup_model:
            self._setup_model()

    # -- model ---------------------------------------------------------------------------------------------------

    def _setup_model(self) -> None:
        if self.rollout_buffer_class is None:
            self.rollout_buffer_class = CostRolloutBuffer
        if not issubclass(self.rollout_buffer_class, CostRolloutBuffer):
            raise ValueError("PPOLag needs a CostRolloutBuffer (rollout_buffer_class)")
        super()._setup_model()
        n_in = int(np.prod(spaces.flatdim(self.observation_space)))
        layers: list[nn.Module] = []
        for n_out in self.cost_net_arch:
            layers += [nn.Linear(n_in, n_out), nn.Tanh()]
            n_in = n_out
        self.cost_critic = nn.Sequential(*layers, nn.Linear(n_in, 1)).to(self.device)
        lr = self.cost_learning_rate
        if lr is None:
            lr = self.learning_rate if isinstance(self.learning_rate, (int, float)) else 3e-4
        self.cost_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=float(lr))

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, other = super()._get_torch_save_params()
        return state_dicts + ["cost_critic", "cost_optimizer"], other

    def predict_cost_values(self, obs: th.Tensor) -> th.Tensor:
        """``V_c(s)`` of a batch of observations (tensors as the policy takes them)."""
        features = preprocess_obs(obs, self.observation_space, normalize_images=True)
        return self.cost_critic(features.float().reshape(len(features), -1))

    # -- rollouts ------------------------------------------------------------------------------------------------

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
        """SB3's ``OnPolicyAlgorithm.collect_rollouts`` plus the step costs, the cost critic's values and the
        episode costs of the multiplier's update."""
        assert self._last_obs is not None, "No previous observation was provided"
        self.policy.set_training_mode(False)
        n_steps = 0
        rollout_buffer.reset()
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)
        if self._running_cost is None or len(self._running_cost) != env.num_envs:
            self._running_cost = np.zeros(env.num_envs)
        callback.on_rollout_start()
        gamma_c = self.gamma if self.cost_gamma is None else self.cost_gamma
        while n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(env.num_envs)
            with th.no_grad():
                obs_tensor = obs_as_tensor(self._last_obs, self.device)
                actions, values, log_probs = self.policy(obs_tensor)
                cost_values = self.predict_cost_values(obs_tensor)
            actions = actions.cpu().numpy()
            clipped_actions = actions
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            costs = np.array([float(info.get("cost", 0.0)) for info in infos], dtype=np.float64)
            self._running_cost += costs
            for idx in np.flatnonzero(dones):
                self._episode_costs.append(float(self._running_cost[idx]))
                self._running_cost[idx] = 0.0
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            n_steps += 1
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)
            for idx, done in enumerate(dones):  # a horizon cut bootstraps both critics (SB3 issue #633)
                if done and infos[idx].get("terminal_observation") is not None and \
                        infos[idx].get("TimeLimit.truncated", False):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.no_grad():
                        rewards[idx] += self.gamma * self.policy.predict_values(terminal_obs)[0].item()
                        costs[idx] += gamma_c * self.predict_cost_values(terminal_obs)[0].item()
            rollout_buffer.add(self._last_obs, actions, rewards, self._last_episode_starts, values, log_probs,
                               cost=costs, cost_value=cost_values)
            self._last_obs = new_obs
            self._last_episode_starts = dones
        with th.no_grad():
            obs_tensor = obs_as_tensor(new_obs, self.device)
            values = self.policy.predict_values(obs_tensor)
            last_cost_values = self.predict_cost_values(obs_tensor)
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        rollout_buffer.compute_cost_returns_and_advantage(last_cost_values, dones, gamma_c)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    # -- the multiplier ------------------------------------------------------------------------------------------

    @property
    def episode_cost_estimate(self) -> float:
        """``J_c``: the mean cost of the ``cost_window`` most recent finished episodes (nan before any)."""
        return float(np.mean(self._episode_costs)) if self._episode_costs else float("nan")

    def update_lagrange_multiplier(self, episode_cost: float) -> float:
        """One update of lambda from the mean episode cost ``J_c`` (see the module docstring); returns lambda."""
        error = float(episode_cost) - self.cost_limit
        if self.lagrangian == "gradient":
            value = self.lagrange_multiplier + self.lambda_lr * error
        else:
            self._pid_integral = max(0.0, self._pid_integral + error)
            previous = episode_cost if self._pid_previous_cost is None else self._pid_previous_cost
            derivative = max(0.0, float(episode_cost) - previous)
            self._pid_previous_cost = float(episode_cost)
            value = self.pid_kp * error + self.pid_ki * self._pid_integral + self.pid_kd * derivative
        value = max(0.0, value)
        if self.lambda_max is not None:
            value = min(value, self.lambda_max)
        self.lagrange_multiplier = float(value)
        return self.lagrange_multiplier

    # -- the update ----------------------------------------------------------------------------------------------

    def train(self) -> None:
        """Update lambda (once per rollout), then PPO's epochs on the Lagrangian surrogate and both critics."""
        cost_estimate = self.episode_cost_estimate
        if np.isfinite(cost_estimate):
            self.update_lagrange_multiplier(cost_estimate)
            self.logger.record("safety/ep_cost_mean", cost_estimate)
        lam = self.lagrange_multiplier
        self.logger.record("lagrangian/lambda", lam)
        self.logger.record("lagrangian/cost_limit", self.cost_limit)

        self.policy.set_training_mode(True)
        self.cost_critic.train(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)
        cost_mean = float(self.rollout_buffer.cost_advantages.mean())  # centred, not scaled
        entropy_losses, pg_losses, value_losses, cost_value_losses, clip_fractions = [], [], [], [], []
        approx_kl_divs: list = []
        continue_training = True
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for data in self.rollout_buffer.get(self.batch_size):
                actions = data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = data.actions.long().flatten()
                values, log_prob, entropy = self.policy.evaluate_actions(data.observations, actions)
                values = values.flatten()
                advantages = data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                advantages = (advantages - lam * (data.cost_advantages - cost_mean)) / (1.0 + lam)
                ratio = th.exp(log_prob - data.old_log_prob)
                policy_loss = -th.min(advantages * ratio,
                                      advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
                pg_losses.append(policy_loss.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
                if self.clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = data.old_values + th.clamp(values - data.old_values, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(data.returns, values_pred)
                value_losses.append(value_loss.item())
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                entropy_losses.append(entropy_loss.item())
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                with th.no_grad():
                    log_ratio = log_prob - data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)
                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                # the cost critic: its own network and optimizer, the same minibatches
                cost_value_loss = F.mse_loss(self.predict_cost_values(data.observations).flatten(), data.cost_returns)
                cost_value_losses.append(cost_value_loss.item())
                self.cost_optimizer.zero_grad()
                cost_value_loss.backward()
                th.nn.utils.clip_grad_norm_(self.cost_critic.parameters(), self.max_grad_norm)
                self.cost_optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break
        buf = self.rollout_buffer
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/cost_value_loss", np.mean(cost_value_losses) if cost_value_losses else np.nan)
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs) if approx_kl_divs else np.nan)
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/explained_variance", explained_variance(buf.values.flatten(), buf.returns.flatten()))
        self.logger.record("train/cost_explained_variance",
                           explained_variance(buf.cost_values.flatten(), buf.cost_returns.flatten()))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
