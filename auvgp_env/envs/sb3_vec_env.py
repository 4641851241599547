"""``SB3VecEnv``: Stable-Baselines3's ``VecEnv`` over a native (NEXT_STEP) vector env, and ``make_sb3_vec_env``.

SB3 resets a finished env within the same ``step`` (the returned observation is already the
next episode's first; the last one is in ``infos[i]["terminal_observation"]``); Gymnasium 1.x's
vector envs (``AutoresetMode.NEXT_STEP``) reset it at the following step. The adapter turns one
into the other by resetting the finished rows at once with ``options={"reset_mask": done}``, so
the rows' episodes are exactly those of SB3's ``DummyVecEnv`` over the single envs with the same
seeds and actions (tests/test_sb3_vec_env.py)::

    from auvgp_env.envs.sb3_vec_env import make_sb3_vec_env
    venv = make_sb3_vec_env("auvgp_env/FilterTuning-v1", n_envs=64, seed=0, n_particles=100)
    model = stable_baselines3.PPO("MlpPolicy", venv).learn(100_000)
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray
from stable_baselines3.common import env_util
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

__all__ = ["SB3VecEnv", "make_sb3_vec_env", "split_infos"]


def split_infos(infos: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Gymnasium's vector-format infos (``{key: (n, ...) array, "_key": mask}``, nested dicts
    likewise) as ``n`` per-env dicts holding only the keys whose mask is set for that env.

    Row values are what the single env gave: a Python scalar from a 1-D array
    (``info["position_error"]`` is a float there; ``tolist`` converts a whole column at once),
    a row of a copy for an N-D array, the element of an object array."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in infos.items():
        if key.startswith("_") and key[1:] in infos:
            continue
        mask = infos.get(f"_{key}")
        rows = range(n) if mask is None else np.flatnonzero(mask).tolist()
        if isinstance(value, dict):
            subs = split_infos(value, n)
            for k in rows:
                out[k][key] = subs[k]
            continue
        arr = np.asarray(value)
        vals = arr.tolist() if arr.ndim == 1 and arr.dtype != object else (arr if arr.dtype == object else arr.copy())
        for k in rows:
            out[k][key] = vals[k]
    return out


def _obs_rows(obs: Any, k: int) -> Any:
    return {key: np.array(v[k]) for key, v in obs.items()} if isinstance(obs, dict) else np.array(obs[k])


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a Gymnasium NEXT_STEP vector env whose rows are single envs (``venv.envs``).

    - ``step_wait``: the vector env's step; rows that ended get ``infos[i]["terminal_observation"]``
      (their last observation) and ``infos[i]["TimeLimit.truncated"]`` (truncated and not
      terminated), are reset at once (``reset_mask``, no seed: each env's ``np_random``
      continues, as ``DummyVecEnv``'s ``env.reset()``), and their reset observation is returned;
      their reset info is in ``reset_infos[i]``. Rewards are float32 and ``dones`` bool, as ``DummyVecEnv``'s.
    - ``seed(s)`` / ``set_options`` (SB3's semantics): used by the next ``reset()`` only (env ``i``
      gets ``s + i``).
    - Observations: an ``(E, ...)`` array, or a dict of them for a ``Dict`` space.
    - ``get_attr`` / ``set_attr`` / ``env_method`` / ``env_is_wrapped`` act on the single envs
      ``venv.envs`` (their batched state lives in the vector env: setting an attribute of a
      single env does not change a running episode's row).
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(f"SB3VecEnv needs a vector env with metadata['autoreset_mode'] = AutoresetMode.NEXT_STEP, "
                             f"got {mode!r}")
        if not hasattr(venv, "envs"):
            raise ValueError(f"SB3VecEnv needs a vector env that holds its single envs as .envs, got {type(venv).__name__}")
        self.venv: Any = venv  # a Gymnasium vector env; Any: VectorEnv.reset declares an int seed, SyncVectorEnv and ours take lists
        self._actions: NDArray[Any] | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    # ------------------------------------------------------------------ reset / step
    def reset(self) -> VecEnvObs:
        """Reset every env with the seeds and options set by ``seed`` / ``set_options`` (then forgotten)."""
        seeds = list(self._seeds)
        opts = self._options
        if all(o == opts[0] for o in opts):
            obs, infos = self.venv.reset(seed=seeds, options=dict(opts[0]) or None)
            self.reset_infos = split_infos(infos, self.num_envs)
        else:  # per-env options: one masked reset per env (rare)
            for k in range(self.num_envs):
                mask = np.zeros(self.num_envs, dtype=bool)
                mask[k] = True
                obs, info_k = self.venv.reset(seed=seeds, options={**opts[k], "reset_mask": mask})
                self.reset_infos[k] = split_infos(info_k, self.num_envs)[k]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise ValueError("step_wait() without step_async(actions)")
        obs, reward, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        dones = np.asarray(terminated | truncated, dtype=bool)
        info_list = split_infos(infos, self.num_envs)
        for k in range(self.num_envs):
            info_list[k]["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
        if dones.any():
            done_rows = np.flatnonzero(dones)
            for k in done_rows.tolist():
                info_list[k]["terminal_observation"] = _obs_rows(obs, k)
            obs_r, rinfos = self.venv.reset(options={"reset_mask": dones})
            if isinstance(obs, dict):
                for key in obs:
                    obs[key][dones] = obs_r[key][dones]
            else:
                obs[dones] = obs_r[dones]
            rl = split_infos(rinfos, self.num_envs)
            for k in done_rows.tolist():
                self.reset_infos[k] = rl[k]
        return obs, np.asarray(reward, dtype=np.float32), dones, info_list

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        warnings.warn("SB3VecEnv does not render; render a single env (gym.make(id, render_mode='rgb_array'))")
        return [None] * self.num_envs

    # ------------------------------------------------------------------ the single envs
    def _sub_envs(self, indices: VecEnvIndices) -> list[Any]:
        envs: list[Any] = self.venv.envs  # checked in __init__
        return [envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(e, attr_name) for e in self._sub_envs(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for e in self._sub_envs(indices):
            setattr(e, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        return [getattr(e, method_name)(*method_args, **method_kwargs) for e in self._sub_envs(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [env_util.is_wrapped(e, wrapper_class) for e in self._sub_envs(indices)]


def make_sb3_vec_env(env_id: str, n_envs: int, seed: int | None = None, **env_kwargs: Any) -> SB3VecEnv:
    """``SB3VecEnv(gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **env_kwargs))``,
    seeded like SB3's ``make_vec_env``: env ``i``'s first reset uses ``seed + i`` and its action
    space is seeded with ``seed + i``. No ``Monitor``: wrap in SB3's ``VecMonitor`` for episode statistics."""
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **env_kwargs)
    vec = SB3VecEnv(venv)
    if seed is not None:
        vec.seed(seed)
        for i, e in enumerate(vec._sub_envs(None)):
            e.action_space.seed(seed + i)
    return vec
