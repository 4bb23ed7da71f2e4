algo: ppo
filter: qp
seed: 0
timesteps: 1000000
n_envs: 16
scenario: nominal
vec_env: native
correction_penalty: 0.0
learn_from: nominal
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
filter_kwargs:
  gamma: 4.0
shaping: basin
shaping_weight: 2.0
shaping_gamma: 1.0
curriculum: none
env_kwargs: {}
versions:
  python: 3.11.7
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  numpy: 2.4.6
train_seconds: 584.1978968019994
steps_per_second: 1711.748716443817
training_safety:
  training_steps: 1007616
  training_episodes: 1664
  episodes_left_k: 0
  steps_left_k: 0
  training_cost: 0.0
  cost_rate: 0.0
  episode_violation_rate: 0.0
