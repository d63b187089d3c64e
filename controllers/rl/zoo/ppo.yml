# rl-baselines3-zoo hyperparameters of PPO on RmpcLaneChange-v0, the values of the project's
# own recipe (controllers.rl.train.TrainConfig): 2 envs x 1024 steps per update, minibatch 256,
# 10 epochs, lr 3e-4, gamma 0.99, GAE 0.95, clip 0.2, no entropy bonus, 64-64 MLPs.
# The zoo's MultiInputPolicy reads the Dict observation as it is; `normalize` wraps the envs in
# VecNormalize (observations and rewards) and saves its statistics as vecnormalize.pkl.
# Use:  python -m rl_zoo3.train --algo ppo --env RmpcLaneChange-v0 --gym-packages rmpc_env \
#         --conf-file "$(python -m controllers.rl.zoo ppo)"
RmpcLaneChange-v0:
  env_kwargs:
    config:
      randomize_scenario: true
  n_envs: 2
  n_timesteps: !!float 3e5
  policy: 'MultiInputPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True, 'clip_obs': 10.0}"
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))"
