"""Baseline policies for the RL experiments, with SB3's ``predict`` interface (issue 13).

Every policy has ``predict(obs, state=None, episode_start=None, deterministic=True) ->
(action, state)`` like an SB3 model, so ``stable_baselines3.common.evaluation.evaluate_policy``
and ``auvgp evaluate-agents`` run them as they run a trained model. ``obs`` is one observation
or a batch (leading axis = envs; a ``Dict`` observation is a dict of such arrays); the action
has the same batching. Stateful policies (lawnmower, random) keep their per-env step counters
in ``state`` and restart an env's schedule where ``episode_start`` is true.

| env | baselines |
|---|---|
| TerrainLocalization-v1 | ``dr``: the zero action (the dead-reckoned pose); ``pf`` (in ``auvgp evaluate-agents``): the SVGP-PF on the same mission, initial estimate and agent seed, run as FilterTuning-v1's zero action |
| FilterTuning-v1 | ``paper_pf``: the zero action (the env's filter as built); ``best_knobs``: the best constant action of a grid search on *training* episodes (``auvgp_env.experiments.rl_knob_search``); ``dr``: TerrainLocalization-v1's zero action on the same mission (same seed, same initial estimate) |
| ActiveLocalization-v1 | ``straight`` (zero turn), ``circling`` (constant full turn to port: a 14 m radius at 1.5 m/s and 6 deg/s), ``lawnmower`` (legs and 180° turns), ``random`` (uniform turn rate, seeded), ``greedy``: steer toward the side of the map patch with the larger squared slope per unit map variance, and back toward the map centre near the edge |

The ActiveLocalization policies read the observation layout of ``ActiveLocalization-v1``
(``DIAG_NAMES`` diagnostics, the P×P patch of relative map depths and log10 variances in the
estimate's body frame — rows forward, columns to port — then x, y in [-1, 1], sin and cos of
the yaw). A positive turn command turns to port (counter-clockwise, yaw increasing).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.envs.features import DIAG_NAMES

__all__ = [
    "ConstantPolicy",
    "RandomPolicy",
    "LawnmowerPolicy",
    "GreedyGradientPolicy",
    "batch_size",
]

_N_DIAG = len(DIAG_NAMES)


def batch_size(obs: Any) -> tuple[int, bool]:
    """``(n_envs, batched)`` of an observation: a 2-D Box batch or a dict of them is batched."""
    a = np.asarray(next(iter(obs.values())) if isinstance(obs, dict) else obs)
    return (a.shape[0], True) if a.ndim >= 2 else (1, False)


def _unbatch(actions: NDArray[np.float32], batched: bool) -> NDArray[np.float32]:
    return actions if batched else actions[0]


def _starts(episode_start: ArrayLike | None, n: int) -> NDArray[np.bool_]:
    if episode_start is None:
        return np.zeros(n, dtype=bool)
    return np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,)).copy()


class ConstantPolicy:
    """The same action every step (DR, the paper's filter, straight, circling, the best knobs)."""

    def __init__(self, action: ArrayLike, name: str = "constant") -> None:
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.size == 0 or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1):
            raise ValueError(f"a constant action must be finite values in [-1, 1], got {a.tolist()}")
        self.action, self.name = a, name

    def predict(self, obs: Any, state: Any = None, episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """The constant action for every env of the batch."""
        n, batched = batch_size(obs)
        return _unbatch(np.tile(self.action, (n, 1)), batched), state


class RandomPolicy:
    """Uniform actions in [-1, 1]^d; env ``i``'s episode ``k`` draws from ``default_rng([seed, k])``.

    The stream restarts per episode from the policy's own episode counter, so two evaluations
    of the same episode list draw the same actions.
    """

    def __init__(self, action_dim: int, seed: int = 0, name: str = "random") -> None:
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        self.action_dim, self.seed, self.name = int(action_dim), int(seed), name
        self._episodes = 0
        self._rngs: list[np.random.Generator] = []

    def predict(self, obs: Any, state: Any = None, episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """One uniform draw per env; ``state`` is unused (the streams live in the policy)."""
        n, batched = batch_size(obs)
        starts = _starts(episode_start, n)
        while len(self._rngs) < n:
            self._rngs.append(self._new_rng())
        for i in np.flatnonzero(starts):
            self._rngs[i] = self._new_rng()
        a = np.stack([r.uniform(-1.0, 1.0, self.action_dim) for r in self._rngs[:n]]).astype(np.float32)
        return _unbatch(a, batched), state

    def _new_rng(self) -> np.random.Generator:
        self._episodes += 1
        return np.random.default_rng([self.seed, self._episodes])


class LawnmowerPolicy:
    """Straight legs of ``leg_steps`` joined by 180° turns of ``turn_steps`` at full rate, alternating sides.

    With the defaults (60 steps of 1.5 m/s, 30 steps at 6 deg/s with a 1 s ping period) the legs
    are 90 m long and 29 m apart. ``state`` is the per-env step count since the episode start.
    """

    def __init__(self, leg_steps: int = 60, turn_steps: int = 30, name: str = "lawnmower") -> None:
        if leg_steps < 1 or turn_steps < 1:
            raise ValueError(f"leg_steps and turn_steps must be >= 1, got {leg_steps}, {turn_steps}")
        self.leg, self.turn, self.name = int(leg_steps), int(turn_steps), name

    def predict(self, obs: Any, state: Any = None, episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """The schedule's turn command at each env's step; returns the advanced step counts."""
        n, batched = batch_size(obs)
        k = np.zeros(n, dtype=np.int64) if state is None else np.asarray(state, dtype=np.int64).reshape(-1).copy()
        if k.size != n:
            k = np.zeros(n, dtype=np.int64)
        k[_starts(episode_start, n)] = 0
        period = self.leg + self.turn
        phase = k % period
        side = np.where((k // period) % 2 == 0, 1.0, -1.0)  # port, then starboard: a lawnmower, not a circle
        a = np.where(phase >= self.leg, side, 0.0).astype(np.float32)[:, None]
        return _unbatch(a, batched), k + 1


class GreedyGradientPolicy:
    """Steer toward informative terrain: high map slope, low map variance (ActiveLocalization-v1).

    For the P×P patch of relative map depths ``dz`` (m) and variances ``v`` (m²) the score of a
    cell is ``|∇dz|² / (v + noise_var)`` (slope per cell spacing; ``noise_var`` the sonar's depth
    noise variance, 0.25 m²) — the Fisher information of a depth reading about the position,
    per unit slope. The command is ``gain · (S_port − S_stbd) / (S_port + S_stbd)`` over the
    forward half of the patch, clipped to [-1, 1]. When the estimate is beyond ``edge`` of the
    normalised map extent (0.7: 150 m from the edge of a 1 km map) the policy instead turns
    toward the map centre (leaving the map ends the episode with a large penalty).
    """

    def __init__(self, gain: float = 2.0, noise_var: float = 0.25, edge: float = 0.7, name: str = "greedy") -> None:
        if not (gain > 0 and noise_var > 0 and 0 < edge < 1):
            raise ValueError(f"need gain > 0, noise_var > 0 and 0 < edge < 1; got {gain}, {noise_var}, {edge}")
        self.gain, self.noise_var, self.edge, self.name = float(gain), float(noise_var), float(edge), name

    def predict(self, obs: Any, state: Any = None, episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """The turn command of every env's observation."""
        n, batched = batch_size(obs)
        x = np.asarray(obs, dtype=np.float64).reshape(n, -1)
        P = int(round(math.sqrt(max(x.shape[1] - _N_DIAG - 4, 0) / 2)))
        if P < 1 or 2 * P * P + _N_DIAG + 4 != x.shape[1]:
            raise ValueError(f"observation of length {x.shape[1]} is not ActiveLocalization's "
                             f"{_N_DIAG} + 2 P² + 4 layout")
        dz = x[:, _N_DIAG:_N_DIAG + P * P].reshape(n, P, P)
        var = 10.0 ** x[:, _N_DIAG + P * P:_N_DIAG + 2 * P * P].reshape(n, P, P)
        g_fwd, g_port = np.gradient(dz, axis=(1, 2))  # type: ignore[misc]  # two axes: two arrays
        score = (g_fwd ** 2 + g_port ** 2) / (var + self.noise_var)
        c = (P - 1) // 2
        ahead = score[:, c:, :]  # rows forward of the vehicle (row c is abeam)
        s_port = ahead[:, :, P - c:].sum(axis=(1, 2)) if P > 1 else np.zeros(n)
        s_stbd = ahead[:, :, :c].sum(axis=(1, 2)) if P > 1 else np.zeros(n)
        turn = np.clip(self.gain * (s_port - s_stbd) / (s_port + s_stbd + 1e-12), -1.0, 1.0)
        xn, yn, s, co = x[:, -4], x[:, -3], x[:, -2], x[:, -1]
        home = np.arctan2(-yn, -xn)  # bearing to the centre (the map is scaled to [-1, 1] per axis)
        err = np.angle(np.exp(1j * (home - np.arctan2(s, co))))
        near_edge = np.maximum(np.abs(xn), np.abs(yn)) > self.edge
        turn = np.where(near_edge, np.clip(err / 0.5, -1.0, 1.0), turn)
        return _unbatch(turn.astype(np.float32)[:, None], batched), state
