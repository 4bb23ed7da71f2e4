algo: ppo
filter: qp
filter_kwargs:
  gamma: 4.0
seed: 1
imitation:
  teacher: reachability:basin_policy
  iterations: 8
  episodes: 128
  epochs: 8
  batch: 1024
  lr: 0.001
  hard_share: 0.5
hyperparameters:
  n_envs: 16
  n_timesteps: 2000000.0
  policy: MlpPolicy
  n_steps: 512
  batch_size: 512
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.005
  max_grad_norm: 0.5
  policy_kwargs: dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-0.5)
versions:
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
