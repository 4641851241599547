# SAC hyperparameters for the auvgp environments, in rl-zoo3's layout (keys are the env ids):
#   python -m rl_zoo3.train --gym-packages auvgp_env --env auvgp_env/FilterTuning-v1 --algo sac -conf hyperparams/sac.yml
# Small starting budgets for a 2-core machine (SAC trains every step: ~1e1 steps/s here), not
# tuned results. `normalize: true` wraps the env in VecNormalize (observations and rewards).
# The -v1 ids are the learning-friendly ones; the -v0 ids share the same settings.

auvgp_env/FilterTuning-v1: &filter_tuning
  n_timesteps: !!float 1e4
  policy: 'MlpPolicy'
  normalize: true
  learning_starts: 1000
  buffer_size: 100000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto'
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=[64, 64])"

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
