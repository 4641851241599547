# PPO hyperparameters for the auvgp environments, in rl-zoo3's layout (keys are the env ids):
#   python -m rl_zoo3.train --gym-packages auvgp_env --env auvgp_env/FilterTuning-v1 --algo ppo -conf hyperparams/ppo.yml
# Budgets are small starting points for a 2-core machine (FilterTuning-v1 on the bundled UI map:
# ~70 env steps/s per process with the default correlated filter, 3 s per 200-step episode;
# docs/environments.md), not tuned results. `normalize: true` wraps the vector env in VecNormalize
# (observations and rewards), so the rewards in metres need no reward_scale here. The -v1 ids are
# the learning-friendly ones (zero action = the baseline; TerrainLocalization scores estimates
# unclipped); the -v0 ids share the same settings.
#
# log_std_init -1 (std 0.37): a fresh policy explores around the zero action, which in -v1 is the
# baseline filter (FilterTuning), dead reckoning (TerrainLocalization) or straight (ActiveLocalization).

auvgp_env/FilterTuning-v1: &filter_tuning
  n_timesteps: !!float 2e4
  policy: 'MlpPolicy'
  normalize: true
  n_envs: 4
  n_steps: 256
  batch_size: 128
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

auvgp_env/ActiveLocalization-v1: &active_localization
  <<: *filter_tuning

auvgp_env/TerrainLocalization-v1: &terrain_localization
  <<: *filter_tuning
  policy: 'MultiInputPolicy'  # the observation is a Dict

auvgp_env/FilterTuning-v0:
  <<: *filter_tuning

auvgp_env/ActiveLocalization-v0:
  <<: *active_localization

auvgp_env/TerrainLocalization-v0:
  <<: *terrain_localization
