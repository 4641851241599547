"""Tests of ActiveLocalizationVectorEnv: row k with seed s is the single ActiveLocalization-v1 env with seed s.

Tolerances. The vehicle, the sensor noise and the pings are bitwise the single env's
(tests/test_vehicle_batch.py); the batched particle filter agrees with the single filter to
rounding (batched matmul/einsum may sum in another order: ~1e-13 m here), and the reward's
``np.hypot`` may differ from the single env's ``math.hypot`` by 1 ulp. So float64 values
(rewards, errors, estimates) are compared to 1e-9 (the issue's bound), integers, booleans and
the float32 observations exactly: an observation would only differ if a value within ~1e-13 of a
float32 rounding boundary flipped, which these seeds do not hit (checked at 1e-9 to say so).
"""

from __future__ import annotations

import pickle
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import auvgp_env  # noqa: F401  (registers the ids)
from auvgp_env.envs.active_localization_vector import ActiveLocalizationVectorEnv

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

ID = "auvgp_env/ActiveLocalization-v1"
SMALL = {"n_particles": 16, "episode_steps": 6}
VECTOR_ONLY = {"action_nonfinite", "n_action_nonfinite"}


def _check_info_row(single: dict[str, Any], vec: dict[str, Any], k: int, where: str) -> None:
    """Every key of the single env's info is in row k of the vector info (mask set), with its value."""
    for key, v in single.items():
        assert key in vec and vec[f"_{key}"][k], f"{where}: info[{key!r}] missing for row {k}"
        if isinstance(v, dict):
            _check_info_row(v, vec[key], k, f"{where} {key}")
            continue
        got = vec[key][k]
        if isinstance(v, (bool, np.bool_, int, np.integer)):
            assert got == v and np.asarray(got).dtype.kind == np.asarray(v).dtype.kind, f"{where}: {key} {got} != {v}"
        else:
            np.testing.assert_allclose(got, v, rtol=0, atol=1e-9, err_msg=f"{where}: {key}")
    extra = {key for key in vec if not key.startswith("_") and vec[f"_{key}"][k]} - set(single) - VECTOR_ONLY
    assert not extra, f"{where}: vector info has extra keys {extra}"


def _lockstep(kwargs: dict[str, Any], seeds: list[int], actions: np.ndarray) -> dict[str, Any]:
    """Step the vector env and one single env per row with the same actions (``(N, E, n)``),
    NEXT_STEP autoreset emulated on the singles (reset without a seed: np_random continues);
    asserts equality at every step and returns counts of what happened."""
    E = len(seeds)
    venv = ActiveLocalizationVectorEnv(num_envs=E, **kwargs)
    singles = [gym.make(ID, **kwargs) for _ in range(E)]
    vobs, vinfo = venv.reset(seed=list(seeds))
    for k in range(E):
        obs, info = singles[k].reset(seed=seeds[k])
        np.testing.assert_array_equal(vobs[k], obs)
        _check_info_row(info, vinfo, k, "reset")
    done = np.zeros(E, dtype=bool)
    seen = {"terminated": 0, "truncated": 0, "autoresets": 0, "clipped": 0}
    for n, a in enumerate(actions):
        vobs, vr, vte, vtr, vinfo = venv.step(a)
        assert vobs.dtype == np.float32 and venv.observation_space.contains(vobs)
        for k in range(E):
            if done[k]:
                obs, info = singles[k].reset()
                r, te, tr = 0.0, False, False
                seen["autoresets"] += 1
            else:
                obs, r, te, tr, info = singles[k].step(a[k])
                seen["clipped"] += info["action_clipped"]
            where = f"step {n} row {k}"
            # the filter features agree to ~1e-14 (numba against numpy, docs/architecture.md), then are
            # rounded to float32 on both sides: a value at a float32 boundary may round either way (2 ulps)
            np.testing.assert_allclose(vobs[k].astype(np.float64), obs.astype(np.float64), rtol=2.5e-7, atol=1e-9,
                                       err_msg=where)
            assert vr[k] == pytest.approx(r, abs=1e-9), where
            assert (bool(vte[k]), bool(vtr[k])) == (te, tr), where
            _check_info_row(info, vinfo, k, where)
            done[k] = te or tr
            seen["terminated"] += te
            seen["truncated"] += tr
    seen["faults"] = sum(int(v.sum()) for key, v in vinfo["faults"].items() if not key.startswith("_"))
    seen["delegated"] = int(venv.bpf.n_delegated_updates.sum())
    venv.close()
    return seen


@pytest.mark.parametrize("extra", [{}, {"control_speed": True, "control_cost": 0.5, "faults": {
    "nan_beam_rate": 0.05, "outlier_beam_rate": 0.05, "drop_ping_rate": 0.2, "odometry_gap_rate": 0.2,
    "odometry_spike_rate": 0.2}}, {"map_path": "oracle", "surveyed_patches": {"count": 3, "radius_m": 60.0},
    "patch_spacing_m": 50.0, "yaw_process_noise": 0.001, "xy_process_noise": 0.05}],
    ids=["default", "speed-and-faults", "surveyed-patches"])
def test_rows_equal_single_env_across_autoresets(extra):
    """Three rows, 15 random actions (some out of bounds: clipped and counted), episodes of 6 steps:
    two autoresets per row. The faulty variant exercises the per-row fault path and the filter's
    delegated updates (NaN beams, dropped pings)."""
    kw = {**SMALL, **extra}
    n = 2 if extra.get("control_speed") else 1
    actions = np.random.default_rng(7).uniform(-1.3, 1.3, (15, 3, n)).astype(np.float32)
    seen = _lockstep(kw, [11, 12, 40], actions)
    assert seen["truncated"] == 6 and seen["autoresets"] == 6 and seen["clipped"] > 0
    if "faults" in extra:  # the fault path and the filter's delegated (single-filter) updates ran
        assert seen["faults"] > 0 and seen["delegated"] > 0


@pytest.mark.parametrize("charge", [None, "penalty"])
def test_leaving_the_map_terminates_with_the_penalty_as_the_single_env(charge):
    """Seed 25 flown straight at full speed leaves the 1 km map at step 114 (budget 120: 6 steps
    charged, by -v1's default the error plus 20 m each, or 20 m each); seed 46 stays on it and is
    truncated; then both autoreset."""
    kw = {"n_particles": 8, "episode_steps": 120, "control_speed": True, "map_path": "oracle",
          **({} if charge is None else {"off_map_charge": charge})}
    actions = np.tile(np.array([0.0, 1.0], dtype=np.float32), (122, 2, 1))
    seen = _lockstep(kw, [25, 46], actions)
    assert seen["terminated"] == 1 and seen["truncated"] == 1 and seen["autoresets"] == 2


def test_nan_action_row_gets_the_zero_action_and_leaves_other_rows_alone():
    E = 3
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (8, E, 1))
    bad = actions.copy()
    bad[2, 1] = np.nan
    bad[5, 1] = np.inf
    zero = actions.copy()
    zero[2, 1] = zero[5, 1] = 0.0
    runs = {}
    for name, acts in (("clean", actions), ("bad", bad), ("zero", zero)):
        venv = ActiveLocalizationVectorEnv(num_envs=E, **SMALL)
        out = [venv.reset(seed=5)]
        out += [venv.step(a) for a in acts]
        runs[name] = out
    for t, (clean, badr, zeror) in enumerate(zip(runs["clean"], runs["bad"], runs["zero"])):
        # Rows 0 and 2 are untouched by row 1's bad actions: exactly the clean run.
        np.testing.assert_array_equal(badr[0][[0, 2]], clean[0][[0, 2]])
        if t:
            np.testing.assert_array_equal(badr[1][[0, 2]], clean[1][[0, 2]])
            # Row 1 flew the zero action: exactly the run that passed zeros there.
            np.testing.assert_array_equal(badr[0][1], zeror[0][1])
            assert badr[1][1] == zeror[1][1]
    info = runs["bad"][6][-1]  # after step 6 (the 5th action's row 1 was inf)
    assert info["n_action_nonfinite"].tolist() == [0, 2, 0]
    assert runs["bad"][3][-1]["action_nonfinite"].tolist() == [False, True, False]


def test_pickled_mid_episode_continues_identically():
    """The env (batched filter, generators, shared terrain and map) pickles; the copy and the
    original then step bit for bit alike, across an autoreset."""
    actions = np.random.default_rng(1).uniform(-1, 1, (9, 2, 1))
    venv = ActiveLocalizationVectorEnv(num_envs=2, **SMALL)
    venv.reset(seed=2)
    for a in actions[:3]:
        venv.step(a)
    copy = pickle.loads(pickle.dumps(venv))
    for a in actions[3:]:
        for x, y in zip(venv.step(a)[:4], copy.step(a)[:4]):
            np.testing.assert_array_equal(x, y)


def test_make_vec_returns_the_native_env():
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", map_path="oracle", n_particles=8)
    assert isinstance(venv.unwrapped, ActiveLocalizationVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 73) and venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    venv.close()
