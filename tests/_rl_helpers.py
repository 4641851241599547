"""Shared fixtures of the RL runner tests: the tiny PPO block (rl-zoo3 layout) that trains in seconds."""

from __future__ import annotations

FT_ENV = "auvgp_env/FilterTuning-v1"


def tiny_ppo_yaml(env_id: str = FT_ENV) -> str:
    """A 64-step PPO block for ``env_id``: one env, 32-step rollouts, minibatches of 16, two epochs, an 8-unit net."""
    return f"""{env_id}:
  n_timesteps: 64
  policy: 'MlpPolicy'
  normalize: true
  n_envs: 1
  n_steps: 32
  batch_size: 16
  n_epochs: 2
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=[8])"
"""
