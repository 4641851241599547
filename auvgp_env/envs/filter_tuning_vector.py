"""``FilterTuningVectorEnv``: ``auvgp_env/FilterTuning-v1`` with the E filters stepped as one batch.

``gym.make_vec("auvgp_env/FilterTuning-v1", num_envs=E, vectorization_mode="vector_entry_point")``.
At each row's reset the single env (``FilterTuningV1Env``) draws its mission, its faults, its
start offset and its filter seed, and resets its filter, as it always does; this env then copies
the mission's arrays into padded ``(E, T, ...)`` buffers and that filter into row ``k`` of one
:class:`agents.batched_particle_filter.BatchedParticleFilter`. A step is the knobs of every row
(:func:`knobs_from_action_v1_batch`), one batched predict and update, and the batched scoring and
features of ``FilterTuningV1Env.step``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.batched_particle_filter import BatchedParticleFilter
from auvgp_env.envs.features import filter_features_batch, filter_info_batch
from auvgp_env.envs.filter_tuning import _LOGIT_SPAN, _ROUGHENING_SPAN, KNOB_NAMES, FilterTuningV1Env
from auvgp_env.envs.scoring import pose_error_rows
from auvgp_env.envs.vector_env import AUVVectorEnv, clip_obs_rows
from auvgp_env.sim.faults import FaultCounts

__all__ = ["FilterTuningVectorEnv", "knobs_from_action_v1_batch"]


def knobs_from_action_v1_batch(actions: ArrayLike, baseline: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """Row-wise :func:`auvgp_env.envs.filter_tuning.knobs_from_action_v1`: ``actions`` ``(E, 4)`` in
    [-1, 1], ``baseline`` ``(E, 4)`` (or ``(4,)``) knobs in ``KNOB_NAMES`` order; ``{name: (E,)}``.

    The same formulas (``np.exp``/``np.log`` for ``math.exp``/``math.log``: equal to an ulp), and
    the same special case: ``a2 == 0`` keeps the baseline ESS threshold exactly.
    """
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"actions must have shape (E, 4), got {a.shape}")
    b = np.broadcast_to(np.asarray(baseline, dtype=np.float64), a.shape)
    # ESS threshold: a baseline of exactly 1 is kept off the logit's pole, as the single function does.
    b2 = np.minimum(np.maximum(b[:, 2], 1e-6), 1.0 - 1e-6)
    with np.errstate(over="ignore"):
        ess = 1.0 / (1.0 + np.exp(-(np.log(b2 / (1.0 - b2)) + _LOGIT_SPAN * a[:, 2])))
    return {
        "process_noise_scale": b[:, 0] * np.power(10.0, a[:, 0]),
        "measurement_noise_inflation": b[:, 1] * np.power(10.0, a[:, 1]),
        "ess_threshold": np.where(a[:, 2] == 0.0, b[:, 2], ess),
        "roughening_scale": b[:, 3] + _ROUGHENING_SPAN * np.abs(a[:, 3]),
    }


def _mount(filt: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    mm = filt.measurement_model
    return np.asarray(mm._R_mount_T), np.asarray(mm.mount_xyz)


class FilterTuningVectorEnv(AUVVectorEnv):
    """``E`` ``FilterTuning-v1`` episodes whose filters run as one batch (see :class:`AUVVectorEnv` for the vector API).

    | | |
    |---|---|
    | Observation | ``Box((E, 19), float32)``: each row's filter diagnostics and odometry (``DIAG_NAMES``), clipped as the single env clips them |
    | Action | ``Box(-1, 1, (E, 4), float32)``: row ``k`` sets env ``k``'s knobs around its baseline (:func:`knobs_from_action_v1_batch`) |
    | Reward | ``(E,)``: the single env's ``-(min(position error, D) + 10 m/rad * |heading error|) * reward_scale`` of each row's estimate |
    | Termination | never; truncation per row after ``min(episode_steps, pings)`` steps (``max_episode_steps`` is that knob) |
    | Autoreset | NEXT_STEP |
    | Seeding | env ``k`` gets ``seed + k``; each row's episode (mission, faults, start, filter seed) is the single env's with that seed |
    | Info | the single env's keys (``pose_gt``, ``estimate``, ``position_error``, ``heading_error``, ``reward_m``, ``knobs``, ``lost``, ``filter_failures``, ``offmap_updates``, ``n_lost``, ``faults``, ``action_clipped``, ``n_action_clipped``, ``n_obs_clipped``, ``step``; reset rows: its reset info) plus ``action_nonfinite``, ``n_action_nonfinite``, in Gymnasium's vector format |

    Row ``k`` reset with seed ``s`` gives the observations, rewards, truncations and infos of
    ``gym.make("auvgp_env/FilterTuning-v1")`` reset with ``s`` under the same actions to rounding
    (≤ 1e-9; tests/test_filter_tuning_vector.py), NaN/inf rows excepted (the single env raises there).
    Rows whose mission (``options["mission"]``) has another sonar mount than row 0's filter, or
    fewer beams than ``beams_per_ping``, are stepped by their own filter (``sync``, the single
    filter's step, ``load``): the batch has one beam geometry and one correlated-likelihood cache
    size. Slower for those rows, and still the single env's.
    """

    single_env_cls = FilterTuningV1Env

    def _setup(self) -> None:
        e0 = self.envs[0]
        E = self.num_envs
        self.bpf: BatchedParticleFilter | None = None
        self._cap = 0  # padded episode length T (pings) of the buffers
        self._nmax = 0  # padded beams per ping of the buffers
        self._pos_cap = float(e0._pos_cap)
        self._reward_bound = float(e0.reward_bound)
        self._w = float(e0.cfg.heading_weight_m_per_rad)
        self._reward_scale = float(e0.cfg.reward_scale)
        self._bpp = int(e0.cfg.beams_per_ping)
        self._k = np.zeros(E, dtype=np.int64)  # index of the next ping to process
        self._n_steps = np.zeros(E, dtype=np.int64)
        self._nb = np.zeros(E, dtype=np.int64)  # beams per ping of each row's mission (len(env._sel) <= bpp)
        self._own = np.zeros(E, dtype=bool)  # rows stepped by their own filter (another sonar mount)
        self._base = np.zeros((E, len(KNOB_NAMES)))  # each row's baseline knobs (KNOB_NAMES order)
        self._fault_names = tuple(FaultCounts().as_dict())
        self._faults = np.zeros((E, len(self._fault_names)), dtype=np.int64)
        self._buf: dict[str, NDArray[Any]] = {}
        self._alloc(2, self._bpp)

    def _alloc(self, T: int, n: int) -> None:
        """(Re)allocate the ``(E, T, ...)`` mission buffers for ``T`` pings of ``n`` beams, keeping rows' data."""
        E = self.num_envs
        T, n = max(T, self._cap), max(n, self._nmax)
        new = {"odometry": np.zeros((E, T, 6)), "dt": np.zeros((E, T)), "depth_attitude": np.zeros((E, T, 3)),
               "gt": np.zeros((E, T, 6)), "beams": np.zeros((E, T, n, 3)), "valid": np.zeros((E, T, n), dtype=bool)}
        c, m = self._cap, self._nmax
        if c:
            for key in ("odometry", "dt", "depth_attitude", "gt"):
                new[key][:, :c] = self._buf[key]
            new["beams"][:, :c, :m] = self._buf["beams"]
            new["valid"][:, :c, :m] = self._buf["valid"]
        self._buf = new
        self._cap, self._nmax = T, n

    def _load_row(self, k: int, obs: Any, info: dict[str, Any]) -> None:
        env = self.envs[k]
        m = env.mission
        T, n = int(m.n_pings), int(env._sel.size)
        if T > self._cap or n > self._nmax:
            self._alloc(T, n)
        buf = self._buf
        b = m.beams[:, env._sel]
        buf["odometry"][k, :T] = m.odometry
        buf["dt"][k, :T] = env._dt
        buf["depth_attitude"][k, :T] = m.depth_attitude
        buf["gt"][k, :T] = m.poses_gt
        buf["beams"][k, :T, :n] = b
        # The single env's valid mask: flagged valid and finite (the filter re-checks finiteness itself).
        buf["valid"][k, :T, :n] = m.valid[:, env._sel] & np.all(np.isfinite(b), axis=-1)
        buf["valid"][k, :T, n:] = False
        self._nb[k] = n
        self._k[k] = 0
        self._n_steps[k] = int(env._n_steps)
        self._base[k] = [env._baseline_knobs[name] for name in KNOB_NAMES]
        self._faults[k] = [int(env._fault_counts[name]) for name in self._fault_names]
        self._load_filter(k)

    def _load_filter(self, k: int) -> None:
        """Row ``k`` of the batched filter <- env ``k``'s freshly reset filter; the batched filter is
        (re)built once every env has its agent, and again when an env rebuilt its agent (a new sonar
        mount: ``FilterTuningEnv.reset``)."""
        agents = [env.agent for env in self.envs]
        if any(a is None for a in agents):
            return  # some envs not reset yet: the batched filter is built when the last one is
        bpf = self.bpf
        if bpf is not None and all(f is a.filter for f, a in zip(bpf.filters, agents, strict=True)):
            bpf.load(k)
            return
        if bpf is not None:  # keep the other rows' running episodes: their state lives in the batch
            for j in np.flatnonzero(self._has_state):
                if j != k and bpf.filters[j] is agents[j].filter:
                    bpf.sync(int(j))
        self.bpf = BatchedParticleFilter([a.filter for a in agents])  # loads every row from its filter
        R0, t0 = _mount(self.bpf.filters[0])
        self._own = np.array([not (np.array_equal(R, R0) and np.array_equal(t, t0))
                              for R, t in map(_mount, self.bpf.filters)])

    def _step_rows(self, actions: NDArray[np.float64], rows: NDArray[np.bool_]) -> tuple[
            Any, NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        bpf = self.bpf
        if bpf is None:  # the base refuses to step before every row was reset
            raise ValueError("call reset() before step()")
        E = self.num_envs
        ar = np.arange(E)
        t = self._k
        buf = self._buf
        knobs = knobs_from_action_v1_batch(actions, self._base)
        bpf.set_knobs(rows, **knobs)
        odo, dt, da = buf["odometry"][ar, t], buf["dt"][ar, t], buf["depth_attitude"][ar, t]
        beams, valid = buf["beams"][ar, t], buf["valid"][ar, t]
        own = self._own | (self._nb != self._bpp)
        batched = rows & ~own
        bpf.predict(odo, dt, da, rows=batched)
        bpf.update(beams[:, :self._bpp], valid[:, :self._bpp], rows=batched)
        for k in np.flatnonzero(rows & own):  # rare: another sonar mount or beam count than the batch's
            f = bpf.sync(int(k))
            n = int(self._nb[k])
            f.predict(odo[k], float(dt[k]), da[k])
            f.update(beams[k, :n], valid[k, :n])
            bpf.load(int(k))
        est = bpf.estimate
        gt = buf["gt"][ar, t]
        e3 = est[:, [0, 1, 5]]
        ep, eh, reward_m = pose_error_rows(e3, gt, self._pos_cap, self._w)
        reward_m = np.where(np.isfinite(reward_m), reward_m, -self._reward_bound)  # the single env's fail-safe
        kn = np.where(rows, t + 1, t)
        self._k = kn
        x = filter_features_batch(bpf, odo, dt, self._bpp)
        obs, nclip = clip_obs_rows(x, self.single_observation_space)  # type: ignore[arg-type]
        self.n_obs_clipped[rows] += nclip[rows]
        infos = {
            "pose_gt": gt, "estimate": e3, "position_error": ep, "heading_error": eh, "reward_m": reward_m,
            "knobs": knobs, **filter_info_batch(bpf),
            "faults": {name: self._faults[:, i] for i, name in enumerate(self._fault_names)},
        }
        return obs, reward_m * self._reward_scale, np.zeros(E, dtype=bool), kn >= self._n_steps, infos

    def sync_filters(self) -> None:
        """Write every row of the batched filter back into its env's filter (``self.envs[k].agent.filter``),
        e.g. before rendering or inspecting a single env."""
        if self.bpf is not None:
            for k in range(self.num_envs):
                self.bpf.sync(k)
