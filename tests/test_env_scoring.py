"""Tests of auvgp_env.envs.scoring: action checks, observation clipping, the reward formula."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from auvgp_env.envs.scoring import check_action, clip_into, pose_error

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability


def test_check_action_rejects_nan_inf_and_shape_and_counts_clipping():
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(ValueError, match="NaN or inf"):
            check_action(bad, 3)
    with pytest.raises(ValueError, match="shape"):
        check_action([0, 0], 3)
    with pytest.raises(ValueError, match="numbers"):
        check_action("abc", 3)
    a, n = check_action([2.0, -0.5, -3.0], 3)
    assert n == 2 and a.tolist() == [1.0, -0.5, -1.0]


def test_clip_into_counts_nan_and_out_of_bounds_and_stays_in_float32_bounds():
    lo, hi = np.array([0.0, -1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0, 1.0 + 1e-9])
    out, n = clip_into(np.array([0.5, np.nan, 7.0, 1.0 + 1e-9]), lo, hi)
    assert out.dtype == np.float32 and n == 2
    assert out.tolist()[:3] == [0.5, 0.0, 1.0]
    assert np.all(out >= lo.astype(np.float32)) and np.all(out <= hi.astype(np.float32))


def test_pose_error_is_the_documented_formula():
    gt = np.array([10.0, 20.0, -30.0, 0.1, 0.2, np.pi - 0.1])
    est = np.array([13.0, 24.0, -np.pi + 0.1])  # 5 m off; yaw 0.2 rad off across the ±π seam
    ep, eh, r = pose_error(est, gt, 10.0)
    assert ep == pytest.approx(5.0, abs=1e-12)
    assert eh == pytest.approx(0.2, abs=1e-12)
    assert r == pytest.approx(-(5.0 + 10.0 * 0.2), abs=1e-12)


@pytest.mark.parametrize("bad", [None, "abc", b"\x00", [1 + 1j, 0, 0], np.array([0, 0, 0], dtype=object),
                                 {"a": 1}, [[0, 1], [2]]])
def test_non_numeric_actions_say_what_an_action_must_be(bad):
    """issue 16 defect 10: a None action gave "contains NaN or inf"; complex was truncated."""
    with pytest.raises(ValueError, match=r"action must be 3 real numbers in \[-1, 1\]") as info:
        check_action(bad, 3)
    assert "NaN or inf" not in str(info.value)


@settings(max_examples=150, deadline=None)
@given(hnp.arrays(st.sampled_from([np.float64, np.float32, np.int8, np.complex64, np.bool_]),
                  hnp.array_shapes(min_dims=0, max_dims=2, max_side=4)))
def test_check_action_property(arr):
    """Property: any array -> a finite, clipped (3,) float64 action or a ValueError, nothing else."""
    try:
        a, n = check_action(arr, 3)
    except ValueError:
        return
    assert a.shape == (3,) and a.dtype == np.float64 and np.all(np.abs(a) <= 1.0) and 0 <= n <= 3


def test_pose_error_rows_equals_pose_error_row_by_row():
    from auvgp_env.envs.scoring import pose_error, pose_error_rows

    rng = np.random.default_rng(4)
    est = rng.normal(size=(50, 3)) * [80.0, 80.0, 4.0]
    gt = rng.normal(size=(50, 6)) * [80.0, 80.0, 10.0, 0.1, 0.1, 4.0]
    ep, eh, r = pose_error_rows(est, gt, 100.0, 10.0)
    for k in range(50):
        e1, h1, _ = pose_error(est[k], gt[k], 10.0)
        # bitwise: both score with np.hypot and the same wrap (a vector env's rewards are the single env's)
        assert ep[k] == e1 and eh[k] == h1
        assert r[k] == -(min(e1, 100.0) + 10.0 * h1)
    assert (ep > 100.0).any()  # the cap was exercised
