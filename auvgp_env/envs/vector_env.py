"""``AUVVectorEnv``: the base of the native vector environments (``gym.make_vec(id, vectorization_mode="vector_entry_point")``).

A native vector env holds ``E`` single ``-v1`` envs (``self.envs[k]``, built with the same
kwargs), resets env ``k`` through that env's own ``reset`` (so its random draws, and hence its
episode, are the single env's by construction), imports the state into batched arrays, and
steps all rows as one array program. This base does everything that is not the environment's
own physics: spaces, seeds, ``reset_mask``, NEXT_STEP autoreset, action checks, counters and the
Gymnasium vector-format infos.

Hook API for subclasses (``single_env_cls`` plus three methods)::

    class MyVectorEnv(AUVVectorEnv):
        single_env_cls = MySingleV1Env            # an AUVEnvBase subclass with one_step_knob

        def _setup(self) -> None: ...             # optional: allocate batched buffers (after self.envs exist)

        def _load_row(self, k, obs, info) -> None:
            # env k was just reset by the base (self.envs[k].reset(...) returned obs, info):
            # copy its state (mission arrays, filter rows, ...) into the batched buffers.

        def _step_rows(self, actions, rows):
            # actions: (E, n) float64, already checked: finite, clipped into [-1, 1]
            #          (non-finite rows replaced by the neutral action)
            # rows:    (E,) bool, the rows to advance; the others were just reset (or are being
            #          reset) and must not change. Values computed for them are discarded.
            # return obs, reward_m_scaled, terminated, truncated, infos:
            #   obs: the batched observation (an (E, ...) array, or a dict of them for a Dict
            #        space); only rows in ``rows`` are read
            #   reward, terminated, truncated: (E,) float64 / bool / bool
            #   infos: {key: (E, ...) array or nested dict of them}, the single env's step info
            #          keys with the dtypes Gymnasium's VectorEnv._add_info makes from them
            #          (Python float -> float64, int -> int64, bool -> bool, ndarray -> its own);
            #          the base masks them to ``rows`` (zeros elsewhere, like SyncVectorEnv) and
            #          adds the counters below.
            # Also add the step's observation-clip counts to self.n_obs_clipped[rows].
            # When it runs, self.steps[rows] already counts this step (the single env's _k + 1),
            # and n_action_clipped / n_action_nonfinite include this step's action.

The base keeps, per row, ``n_action_clipped``, ``n_obs_clipped`` (set from the env's own count
after its reset: the reset observation's clips), ``steps`` and ``n_action_nonfinite`` ((E,) int64),
and adds ``action_clipped``, ``n_action_clipped``, ``n_obs_clipped``, ``step`` (the single env's
keys) and ``action_nonfinite``, ``n_action_nonfinite`` (vector only) to every stepped row's info.
:func:`clip_obs_rows` is the batched ``AUVEnvBase._clip_obs`` (same float32 values, counts per row).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space, create_empty_array
from numpy.typing import NDArray

from auvgp_env.envs.base import AUVEnvBase
from auvgp_env.envs.scoring import clip_into_rows, real_action_array
from auvgp_env.limits import check_count

__all__ = ["AUVVectorEnv", "clip_obs_rows", "check_actions"]


def check_actions(actions: Any, num_envs: int, n: int,
                  neutral: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """Batched :func:`auvgp_env.envs.scoring.check_action` for ``E`` rows of ``Box(-1, 1, (n,))``.

    Returns ``(actions (E, n) float64 clipped into [-1, 1], n clipped per row (E,), non-finite
    rows (E,))``. A row with any NaN/inf becomes ``neutral`` (and counts no clip) instead of
    raising, so one bad row cannot stop or affect the others. None, strings, complex or object
    arrays, or a shape other than ``(E, n)`` are a ValueError naming what actions must be.
    """
    want = f"actions must be real numbers in [-1, 1] of shape ({num_envs}, {n})"
    raw = real_action_array(actions, want)
    if raw.size != num_envs * n:
        raise ValueError(f"{want}, got shape {raw.shape}")
    a = raw.astype(np.float64).reshape(num_envs, n)
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        a = np.where(bad[:, None], neutral[None, :], a)
    c = np.clip(a, -1.0, 1.0)
    return c, np.count_nonzero(c != a, axis=1).astype(np.int64), bad


def clip_obs_rows(x: NDArray[Any], space: spaces.Box) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """``x`` ``(..., d)`` clipped into the 1-D Box ``space`` as ``AUVEnvBase._clip_obs`` does
    (NaN -> 0, then clip, float32, bounds pinned), and the count changed per leading index ``(...)``:
    :func:`auvgp_env.envs.scoring.clip_into_rows`, the code the single env's ``clip_into`` runs."""
    return clip_into_rows(x, space.low.astype(np.float64), space.high.astype(np.float64))


def _obs_set_row(buf: Any, k: int, obs: Any) -> None:
    if isinstance(buf, dict):
        for key in buf:
            buf[key][k] = obs[key]
    else:
        buf[k] = obs


def _obs_copy_rows(buf: Any, src: Any, rows: NDArray[np.bool_]) -> None:
    if isinstance(buf, dict):
        for key in buf:
            buf[key][rows] = np.asarray(src[key])[rows]
    else:
        buf[rows] = np.asarray(src)[rows]


def _obs_copy(buf: Any) -> Any:
    return {key: v.copy() for key, v in buf.items()} if isinstance(buf, dict) else buf.copy()


class AUVVectorEnv(gym.vector.VectorEnv):
    """``E`` copies of a ``-v1`` environment stepped as one batch (subclassed per id; not registered itself).

    | | |
    |---|---|
    | Observation | the single env's space batched (``batch_space``): ``(E, d)`` for a Box, a Dict of ``(E, ...)`` arrays for a Dict |
    | Action | ``Box(-1, 1, (E, n), float32)``: row ``k`` is env ``k``'s action. Out-of-bounds values are clipped and counted per env (``info["n_action_clipped"]``) as the single env does; a row with NaN/inf does not raise: it gets the neutral action (zeros for ``-v1``), flagged in ``info["action_nonfinite"]`` and counted in ``info["n_action_nonfinite"]`` (episode total) |
    | Reward | ``(E,)`` float64: env ``k``'s reward, identical to the single env's |
    | Termination | ``(E,)`` bool, the single env's ``terminated`` / ``truncated`` per row; ``max_episode_steps`` (``gym.make_vec``'s) is the single ``-v1`` env's one episode-length knob (``set_episode_steps``) |
    | Autoreset | ``AutoresetMode.NEXT_STEP`` (``metadata["autoreset_mode"]``): the step after a row ended resets that env (no seed: its ``np_random`` continues) and returns its reset observation, reward 0, ``terminated = truncated = False`` and its reset info |
    | Seeding | ``reset(seed=s)`` resets env ``k`` with seed ``s + k`` (``SyncVectorEnv``'s scheme); a list of ``E`` seeds (int or None) is used as is; ``options={"reset_mask": (E,) bool}`` resets only those rows (seeds as above, index ``k``); other options go to every reset env |
    | Info | Gymnasium's vector format: ``{key: (E, ...) array, "_key": (E,) bool mask}`` (nested dicts likewise), values equal to the single env's info of each row, zeros where the mask is False |

    Rendering: ``render_mode`` must be None; render a single env (``gym.make(id, render_mode="rgb_array")``).
    ``get_attr`` / ``set_attr`` / ``call`` reach the single envs (``self.envs``); their batched
    state lives in this env, so a single env's step counters are not those of its row.
    """

    single_env_cls: ClassVar[type[AUVEnvBase]]
    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, *, max_episode_steps: int | None = None,
                 render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None:
            raise ValueError(f"{type(self).__name__} does not render (render_mode={render_mode!r}); render a single "
                             "env instead: gym.make(id, render_mode='rgb_array')")
        self.num_envs = check_count(num_envs, "num_envs", 1)
        self.render_mode = None
        self.envs: list[Any] = [self.single_env_cls(**kwargs) for _ in range(self.num_envs)]
        if max_episode_steps is not None:
            for env in self.envs:
                env.set_episode_steps(max_episode_steps)
        e0 = self.envs[0]
        self.single_observation_space = e0.observation_space
        self.single_action_space = e0.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        shape = self.single_action_space.shape
        if not isinstance(self.single_action_space, spaces.Box) or shape is None or len(shape) != 1:
            raise ValueError(f"{type(self).__name__} needs a 1-D Box action space, got {self.single_action_space}")
        self._n_act = int(shape[0])
        self._neutral = self._neutral_action()
        E = self.num_envs
        self._obs_buf: Any = create_empty_array(self.single_observation_space, n=E, fn=np.zeros)
        self._has_state = np.zeros(E, dtype=bool)
        self._autoreset = np.zeros(E, dtype=bool)
        self.n_action_clipped = np.zeros(E, dtype=np.int64)
        self.n_obs_clipped = np.zeros(E, dtype=np.int64)
        self.n_action_nonfinite = np.zeros(E, dtype=np.int64)
        self.steps = np.zeros(E, dtype=np.int64)
        self._setup()

    # ------------------------------------------------------------------ hooks
    def _setup(self) -> None:
        """Allocate the subclass's batched buffers (``self.envs`` exist; called once from ``__init__``)."""

    def _load_row(self, k: int, obs: Any, info: dict[str, Any]) -> None:
        """Import env ``k``'s state right after its reset (``obs``, ``info``: what its reset returned)."""
        raise NotImplementedError

    def _step_rows(self, actions: NDArray[np.float64], rows: NDArray[np.bool_]) -> tuple[
            Any, NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Advance ``rows`` by one step with the checked ``actions`` (see the module docstring)."""
        raise NotImplementedError

    def _neutral_action(self) -> NDArray[np.float64]:
        """The action a non-finite row gets: zeros (the ``-v1`` ids' neutral action)."""
        return np.zeros(self._n_act, dtype=np.float64)

    # ------------------------------------------------------------------ API
    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        E = self.num_envs
        if seed is None:
            return [None] * E
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + k for k in range(E)]
        if isinstance(seed, (list, tuple)) and len(seed) == E:
            return [None if s is None else int(s) for s in seed]
        raise ValueError(f"seed must be None, an int (env k gets seed + k) or a list of {E} ints/None, got {seed!r}")

    def _reset_row(self, k: int, seed: int | None, options: dict[str, Any] | None,
                   infos: dict[str, Any]) -> None:
        env = self.envs[k]
        obs, info = env.reset(seed=seed, options=options)
        _obs_set_row(self._obs_buf, k, obs)
        self.n_action_clipped[k] = 0
        self.n_obs_clipped[k] = int(env.n_obs_clipped)  # the reset observation's clips, as the single env counts
        self.n_action_nonfinite[k] = 0
        self.steps[k] = 0
        self._autoreset[k] = False
        self._has_state[k] = True
        self._load_row(k, obs, info)
        self._add_info(infos, info, k)

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset every env (or those in ``options["reset_mask"]``); see the class docstring for seeds."""
        seeds = self._seeds(seed)
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) with at "
                                 f"least one True, got {mask!r}")
        infos: dict[str, Any] = {}
        for k in np.flatnonzero(mask):
            self._reset_row(int(k), seeds[k], opts or None, infos)
        return _obs_copy(self._obs_buf), infos

    def step(self, actions: Any) -> tuple[Any, NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Step every row (NEXT_STEP autoreset of the rows that ended at the previous step)."""
        if not self._has_state.all():
            raise ValueError(f"rows {np.flatnonzero(~self._has_state).tolist()} were never reset; call reset() "
                             "before step()")
        a, nclip, nonfinite = check_actions(actions, self.num_envs, self._n_act, self._neutral)
        E = self.num_envs
        reward = np.zeros(E, dtype=np.float64)
        terminated = np.zeros(E, dtype=bool)
        truncated = np.zeros(E, dtype=bool)
        infos: dict[str, Any] = {}
        resets = self._autoreset.copy()
        for k in np.flatnonzero(resets):  # rare path: one reset per episode
            self._reset_row(int(k), None, None, infos)
        rows = ~resets
        if rows.any():
            self.n_action_clipped[rows] += nclip[rows]
            self.n_action_nonfinite[rows] += nonfinite[rows]
            self.steps[rows] += 1
            obs, r, te, tr, step_info = self._step_rows(a, rows)
            _obs_copy_rows(self._obs_buf, obs, rows)
            reward[rows] = np.asarray(r, dtype=np.float64)[rows]
            terminated[rows] = np.asarray(te, dtype=bool)[rows]
            truncated[rows] = np.asarray(tr, dtype=bool)[rows]
            step_info = dict(step_info)
            step_info.update({
                "action_clipped": nclip, "n_action_clipped": self.n_action_clipped.copy(),
                "n_obs_clipped": self.n_obs_clipped.copy(), "step": self.steps.copy(),
                "action_nonfinite": nonfinite, "n_action_nonfinite": self.n_action_nonfinite.copy(),
            })
            _merge_rows(infos, step_info, rows)
            self._autoreset[rows] = terminated[rows] | truncated[rows]
        return _obs_copy(self._obs_buf), reward, terminated, truncated, infos

    def render(self) -> None:
        """Not supported: render a single env (``gym.make(id, render_mode="rgb_array")``)."""
        raise ValueError(f"{type(self).__name__} does not render; render a single env instead: "
                         "gym.make(id, render_mode='rgb_array')")

    def close_extras(self, **kwargs: Any) -> None:
        """Close the single envs."""
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ the single envs
    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``getattr(env, name)`` of every single env (as ``SyncVectorEnv.get_attr``)."""
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        """Set ``name`` on every single env: one value for all, or a list/tuple of ``E`` values."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr needs one value or {self.num_envs} values, got {len(values)}")
        for env, v in zip(self.envs, values, strict=True):
            setattr(env, name, v)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call method ``name`` (or read attribute ``name``) of every single env."""
        out = []
        for env in self.envs:
            f = getattr(env, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)


def _merge_rows(infos: dict[str, Any], batch: dict[str, Any], rows: NDArray[np.bool_]) -> None:
    """Merge the batched ``batch`` info (values of all ``E`` rows) into the vector-format
    ``infos`` for ``rows`` only: zeros elsewhere unless another row already set the key
    (an autoreset row's reset info), masks OR-ed -- what ``VectorEnv._add_info`` row by row gives."""
    for key, value in batch.items():
        if isinstance(value, dict):
            sub = infos.get(key, {})
            _merge_rows(sub, value, rows)
            infos[key] = sub
        else:
            v = np.asarray(value)
            if key in infos:
                arr = infos[key]
                arr[rows] = v[rows]
            else:
                arr = np.zeros_like(v)
                arr[rows] = v[rows]
                infos[key] = arr
        mask = infos.get(f"_{key}", np.zeros(rows.shape[0], dtype=np.bool_))
        infos[f"_{key}"] = mask | rows
