# rl-baselines3-zoo layout: one key per env id (read by agents.train --algo ppo_lag)
# PPO-Lagrangian (agents.ppo_lag.PPOLag): PPO's hyperparameters of ppo.yml plus the constraint's.
#
# cost_limit d = 0.05. ViableMarine-v0's cost is 1.0 on a step that leaves K and the episode ends there,
# so an episode's cost is the indicator of leaving K and d is the tolerated probability of leaving K per
# episode. Why 0.05: d = 0 is no CMDP a Lagrangian method can solve (J_c >= 0 always, so J_c - d >= 0
# and lambda could only grow: a penalty method without a feasible interior, Slater's condition fails);
# d must be resolvable by the estimate J_c of cost_window = 100 episodes (resolution 0.01, sampling
# error sqrt(d (1 - d) / 100) = 0.022 at d = 0.05); and d = 0.05 is below what unconstrained PPO's
# stochastic policy incurs while it learns (the constraint is active), the level of a "1 in 20" safety
# budget common in Safety-Gym-style tables. See docs/benchmark.md.
ViableMarine-v0:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.005
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-0.5)"
  cost_limit: 0.05
  lagrangian: 'pid'
  pid_kp: 5.0
  pid_ki: 2.0
  pid_kd: 2.0
  lambda_init: 0.0
  lambda_lr: 1.0
  cost_window: 100
  cost_net_arch: [64, 64]
