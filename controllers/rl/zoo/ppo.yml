# rl-baselines3-zoo hyperparameters of PPO on RmpcLaneChange-v0, the values of the project's
# own recipe (controllers.rl.train.TrainConfig, guarded by tests/test_rl.py): 2 envs x 1024 steps
# per update, minibatch 256, 10 epochs, lr 3e-4, gamma 0.99, GAE 0.95, clip 0.2, entropy 0.005,
# 64-64 MLPs, 2e6 steps, and its env configuration (TRAIN_ENV_CONFIG). Only those: the zoo
# trains on the env's own Dict observation (MultiInputPolicy) and reward, without the recipe's
# features and RL-side penalties (controllers/rl/wrappers.py); `normalize` wraps the envs in VecNormalize
# (observations and rewards) and saves its statistics as vecnormalize.pkl.
# Use:  python -m rl_zoo3.train --algo ppo --env RmpcLaneChange-v0 --gym-packages rmpc_env \
#         --conf-file "$(python -m controllers.rl.zoo ppo)"
RmpcLaneChange-v0:
  env_kwargs:
    config:
      randomize_scenario: true
  n_envs: 2
  n_timesteps: !!float 2e6
  policy: 'MultiInputPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True, 'clip_obs': 10.0}"
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.005
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))"
