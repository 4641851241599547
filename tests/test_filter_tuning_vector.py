"""FilterTuningVectorEnv (``gym.make_vec("auvgp_env/FilterTuning-v1", vectorization_mode="vector_entry_point")``)
is the single ``FilterTuning-v1`` env row by row: observations, rewards, ends and every info key,
across autoresets, with faults, custom missions (another sonar mount, fewer beams) and NaN rows.

Tolerance: 1e-9 absolute-or-relative. The batched filter's ``matmul``/``einsum`` sum in another
order than the single filter's ``dot``, and ``np.log``/``np.exp`` stand for ``math``'s, so values
agree to a few ulps (measured ~1e-14), not bitwise; 1e-9 leaves room for that rounding to pass
through a resampling but would catch any real difference (a wrong knob or ping moves them by >1e-3).
Float32 observations add one rounding of such a value to float32, which may fall on either side
of a float32 boundary on another CPU: 2 float32 ulps relative (``TOL32``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import auvgp_env  # noqa: F401  (registers the ids)
from auvgp_env.envs.features import filter_features, filter_features_batch, filter_info, filter_info_batch
from auvgp_env.envs.filter_tuning import FilterTuningV1Env, knobs_from_action_v1
from auvgp_env.envs.filter_tuning_vector import FilterTuningVectorEnv, knobs_from_action_v1_batch
from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.sonar import SonarConfig

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

ID = "auvgp_env/FilterTuning-v1"
KW: dict[str, Any] = {"episode_steps": 8, "n_particles": 32}
TOL = 1e-9  # see the module docstring
TOL32 = 2.5e-7  # 2 float32 ulps: a float64 value within TOL, rounded to float32 on both sides
VECTOR_ONLY = {"action_nonfinite", "n_action_nonfinite"}


def _close(a: Any, b: Any, where: str) -> None:
    if isinstance(b, dict):
        assert set(a) == set(b), where
        for key in b:
            _close(a[key], b[key], f"{where}/{key}")
        return
    a64, b64 = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a64.shape == b64.shape, where
    rtol = TOL32 if np.float32 in (np.asarray(a).dtype, np.asarray(b).dtype) else TOL
    assert np.allclose(a64, b64, rtol=rtol, atol=TOL, equal_nan=True), f"{where}: {a64} != {b64}"


def _row(info: dict[str, Any], k: int) -> dict[str, Any]:
    """Row ``k`` of a vector-format info: the keys whose mask is set, values of that row."""
    out: dict[str, Any] = {}
    for key, v in info.items():
        if key.startswith("_") or not info[f"_{key}"][k]:
            continue
        out[key] = _row(v, k) if isinstance(v, dict) else v[k]
    return out


def _make_vec(E: int, **kw: Any) -> FilterTuningVectorEnv:
    env = gym.make_vec(ID, num_envs=E, vectorization_mode="vector_entry_point", **{**KW, **kw})
    assert isinstance(env, FilterTuningVectorEnv)
    return env


def _run_against_singles(venv: FilterTuningVectorEnv, singles: list[gym.Env[Any, Any]], actions: np.ndarray) -> None:
    """Step ``venv`` and ``singles`` (both reset alike) with ``actions`` (T, E, 4) and compare
    everything row by row, autoresetting the singles as NEXT_STEP does."""
    E = venv.num_envs
    done = np.zeros(E, dtype=bool)
    for t in range(actions.shape[0]):
        obs, rew, term, trunc, info = venv.step(actions[t])
        for k in range(E):
            if done[k]:  # NEXT_STEP: this step resets env k (no seed: its generator continues)
                o, i = singles[k].reset()
                r: Any = 0.0
                te, tr = False, False
            else:
                o, r, te, tr, i = singles[k].step(actions[t, k])
            where = f"step {t} row {k}"
            _close(obs[k], o, f"{where} obs")
            assert obs.dtype == np.float32
            _close(rew[k], r, f"{where} reward")
            assert bool(term[k]) == te and bool(trunc[k]) == tr, where
            got = _row(info, k)
            extra = set(got) - set(i)
            assert extra == (VECTOR_ONLY if not done[k] else set()), (where, extra)
            _close({key: got[key] for key in i}, i, f"{where} info")
            done[k] = te or tr


def test_knobs_batch_equals_scalar_row_by_row() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.0, 1.0, (64, 4))
    a[::3, 2] = 0.0  # the a2 == 0 special case: the baseline threshold kept exactly
    a[1::7] = 0.0
    a[2, :] = [1.0, -1.0, 1.0, -1.0]
    base = np.tile([1.0, 1.0, 0.5, 0.0], (64, 1))
    base[5:10] = [2.0, 0.3, 1.0, 0.1]  # a baseline threshold of 1: kept off the logit's pole
    base[10:15] = [0.5, 3.0, 0.2, 0.0]
    got = knobs_from_action_v1_batch(a, base)
    names = ("process_noise_scale", "measurement_noise_inflation", "ess_threshold", "roughening_scale")
    for k in range(64):
        want = knobs_from_action_v1(a[k], dict(zip(names, base[k], strict=True)))
        for name in names:
            # math.exp/log vs np.exp/log, and float(10 ** a) vs np.power: a few ulps at most
            assert got[name][k] == pytest.approx(want[name], rel=1e-13, abs=1e-15), (k, name)
        if a[k, 2] == 0.0:
            assert got["ess_threshold"][k] == want["ess_threshold"] == base[k, 2]  # exact
    with pytest.raises(ValueError, match="shape"):
        knobs_from_action_v1_batch(np.zeros(4), base[0])


@pytest.mark.parametrize("faults", [None, {"nan_beam_rate": 0.05, "drop_ping_rate": 0.15, "outlier_beam_rate": 0.05}])
def test_rows_equal_single_envs_across_autoresets(faults: dict[str, float] | None) -> None:
    E, seed = 3, 11
    kw: dict[str, Any] = {} if faults is None else {"faults": faults}
    venv = _make_vec(E, **kw)
    singles = [gym.make(ID, **KW, **kw) for _ in range(E)]
    obs, info = venv.reset(seed=seed)
    for k in range(E):
        o, i = singles[k].reset(seed=seed + k)
        _close(obs[k], o, f"reset obs {k}")
        got = _row(info, k)
        assert set(got) == set(i)
        _close(got, i, f"reset info {k}")
    # 20 steps of 8-step episodes: two autoresets per row; actions beyond [-1, 1] test the clip counts
    actions = np.random.default_rng(3).uniform(-1.3, 1.3, (20, E, 4)).astype(np.float32)
    _run_against_singles(venv, singles, actions)
    assert venv.bpf is not None
    if faults is not None:  # NaN and dropped pings took the delegated path of the batched filter
        assert int(venv.bpf.n_delegated_updates.sum()) > 0
        assert sum(int(venv.envs[k]._fault_counts["nan_beams"]) for k in range(E)) > 0
    venv.close()


def test_custom_missions_other_mount_and_fewer_beams() -> None:
    """A row whose mission has another sonar mount (the env rebuilds its agent, so the batch is
    rebuilt) and one with fewer beams than beams_per_ping are stepped by their own filters; all
    rows still equal the single envs, the running ones included."""
    E, seed = 3, 21
    venv = _make_vec(E)
    venv.reset(seed=seed)
    singles = [gym.make(ID, **KW) for _ in range(E)]
    for k in range(E):
        singles[k].reset(seed=seed + k)
    a0 = np.random.default_rng(5).uniform(-1, 1, (3, E, 4)).astype(np.float32)
    _run_against_singles_no_reset(venv, singles, a0)
    terrain = venv.envs[0].terrain
    x0, x1, y0, y1 = terrain.extent
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    mount = simulate_transect(terrain, c - [10.0, 0.0], 0.3, 20.0, seed=1,
                              sonar=SonarConfig(n_beams=32, mount_xyz=(0.5, 0.0, -0.2), mount_rpy=(0.0, 0.05, 0.0)))
    few = simulate_transect(terrain, c - [0.0, 10.0], 1.2, 20.0, seed=2, sonar=SonarConfig(n_beams=16))
    old = venv.bpf
    for k, m in ((1, mount), (2, few)):
        mask = np.arange(E) == k
        obs, info = venv.reset(seed=100, options={"mission": m, "reset_mask": mask})
        o, i = singles[k].reset(seed=100 + k, options={"mission": m})
        _close(obs[k], o, f"reset obs {k}")
        _close(_row(info, k), i, f"reset info {k}")
    assert venv.bpf is not old  # row 1's env built a new agent for the new mount
    assert venv._own.tolist() == [False, True, False] and venv._nb.tolist() == [32, 32, 16]
    a1 = np.random.default_rng(6).uniform(-1, 1, (12, E, 4)).astype(np.float32)
    _run_against_singles(venv, singles, a1)
    venv.close()


def _run_against_singles_no_reset(venv: FilterTuningVectorEnv, singles: list[gym.Env[Any, Any]],
                                  actions: np.ndarray) -> None:
    for t in range(actions.shape[0]):
        obs, rew, _, _, info = venv.step(actions[t])
        for k in range(venv.num_envs):
            o, r, _, _, i = singles[k].step(actions[t, k])
            _close(obs[k], o, f"step {t} row {k} obs")
            _close(rew[k], r, f"step {t} row {k} reward")
            _close({key: _row(info, k)[key] for key in i}, i, f"step {t} row {k} info")


def test_nan_row_does_not_affect_other_rows() -> None:
    E, seed = 3, 4
    actions = np.random.default_rng(9).uniform(-1, 1, (8, E, 4)).astype(np.float32)  # one episode
    bad = actions.copy()
    bad[2, 1] = [np.nan, 0.0, 0.0, 0.0]
    bad[5, 1, 3] = np.inf
    neutral = actions.copy()
    neutral[2, 1] = 0.0
    neutral[5, 1] = 0.0
    runs: list[list[tuple[Any, ...]]] = []
    for acts in (bad, neutral):
        venv = _make_vec(E)
        out: list[tuple[Any, ...]] = [venv.reset(seed=seed)]
        out += [venv.step(a) for a in acts]
        runs.append(out)
        venv.close()
    for t, (x, y) in enumerate(zip(*runs, strict=True)):
        if t == 0:
            np.testing.assert_array_equal(x[0], y[0])
            continue
        for part in range(4):  # obs, reward, terminated, truncated: bit-identical (the same computation)
            np.testing.assert_array_equal(x[part], y[part])
        ix, iy = x[4], y[4]
        for key in set(iy) - {"action_nonfinite", "n_action_nonfinite"}:
            if isinstance(iy[key], dict):
                for sub in iy[key]:
                    np.testing.assert_array_equal(ix[key][sub], iy[key][sub])
            else:
                np.testing.assert_array_equal(ix[key], iy[key])
        flagged = t - 1 in (2, 5)
        assert ix["action_nonfinite"].tolist() == [False, flagged, False]
        assert not iy["action_nonfinite"].any()
    last = runs[0][-1][4]
    assert last["n_action_nonfinite"].tolist() == [0, 2, 0]  # per env, episode total (8 steps: no reset yet)


def test_make_vec_two_envs() -> None:
    env = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", n_particles=16)
    assert isinstance(env, FilterTuningVectorEnv)
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert env.single_observation_space == FilterTuningV1Env(n_particles=16).observation_space
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, rew, term, trunc, info = env.step(np.zeros((2, 4), dtype=np.float32))
    assert env.observation_space.contains(obs)
    assert rew.shape == (2,) and rew.dtype == np.float64 and np.all(rew <= 0.0)
    assert term.dtype == trunc.dtype == np.bool_ and not term.any() and not trunc.any()
    assert info["step"].tolist() == [1, 1]
    # zero action = each env's baseline knobs (the paper's 1, 1, 0.5, 0)
    assert info["knobs"]["ess_threshold"].tolist() == [0.5, 0.5]
    env.close()


def test_infos_have_sync_vector_env_dtypes() -> None:
    """Keys, masks and dtypes as Gymnasium's SyncVectorEnv builds them from the single envs' infos."""
    E = 2
    venv = _make_vec(E)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(ID, **KW) for _ in range(E)])

    def spec(d: dict[str, Any]) -> dict[str, Any]:
        return {k: spec(v) if isinstance(v, dict) else (np.asarray(v).dtype, np.asarray(v).shape) for k, v in d.items()}

    for env in (venv, sync):
        env.reset(seed=1)
    a = np.zeros((E, 4), dtype=np.float32)
    iv, isy = venv.step(a)[4], sync.step(a)[4]
    sv, ss = spec(iv), spec(isy)
    for key in VECTOR_ONLY | {f"_{k}" for k in VECTOR_ONLY}:
        sv.pop(key)
    assert sv == ss
    venv.close()
    sync.close()


def test_filter_features_batch_equals_per_agent() -> None:
    E = 3
    venv = _make_vec(E)
    venv.reset(seed=7)
    rng = np.random.default_rng(2)
    for _ in range(4):
        venv.step(rng.uniform(-1, 1, (E, 4)).astype(np.float32))
    bpf = venv.bpf
    assert bpf is not None
    odo = rng.normal(size=(E, 6))
    dt = rng.uniform(0.5, 2.0, E)
    x = filter_features_batch(bpf, odo, dt, 32)
    info = filter_info_batch(bpf)
    assert x.shape == (E, 19) and x.dtype == np.float64
    venv.sync_filters()
    for k in range(E):
        agent = venv.envs[k].agent
        assert agent.filter is bpf.filters[k]
        # the same numbers up to the batched covariance's summation order and np.log10 vs math.log10
        np.testing.assert_allclose(x[k], filter_features(agent, odo[k], dt[k], 32), rtol=1e-12, atol=1e-12)
        want = filter_info(agent)
        assert {key: v[k].item() for key, v in info.items()} == want
        assert {key: v.dtype for key, v in info.items()} == {
            "lost": np.bool_, "filter_failures": np.int64, "offmap_updates": np.int64, "n_lost": np.int64}
    venv.close()
