# rl-baselines3-zoo hyperparameters of SAC on RmpcLaneChange-v0: the zoo's usual continuous-control
# values (lr 3e-4, batch 256, tau 0.005, automatic entropy, 256-256 MLPs), observations normalized
# by VecNormalize (the ego's x position grows to hundreds of metres), rewards not.
# Use:  python -m rl_zoo3.train --algo sac --env RmpcLaneChange-v0 --gym-packages rmpc_env \
#         --conf-file "$(python -m controllers.rl.zoo sac)"
RmpcLaneChange-v0:
  env_kwargs:
    config:
      randomize_scenario: true
  n_timesteps: !!float 2e5
  policy: 'MultiInputPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 10000
  gamma: 0.99
  tau: 0.005
  ent_coef: 'auto'
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
