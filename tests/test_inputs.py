"""Tests of auvgp_env.uncertainty.inputs: the UncertainInputs dataset's validation (issue 16)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from auvgp_env.uncertainty.inputs import UncertainInputs


def _arrays(n=5):
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, 3, 3))
    return dict(mean=rng.uniform(0, 10, (n, 3)), cov=a @ a.transpose(0, 2, 1), dr_points=rng.uniform(0, 10, (n, 3)),
                gt_points=None, ping_index=np.arange(n), beam_index=np.zeros(n, int))


def test_valid_dataset_is_float64_and_int64():
    ui = UncertainInputs(**_arrays())
    assert ui.mean.dtype == np.float64 and ui.ping_index.dtype == np.int64 and len(ui) == 5


@pytest.mark.parametrize(("name", "value", "match"), [
    ("mean", np.inf, r"UncertainInputs.mean must be finite, but row 2"),
    ("cov", np.nan, r"UncertainInputs.cov must be finite, but row 2"),
    ("dr_points", -np.inf, r"UncertainInputs.dr_points must be finite, but row 2"),
])
def test_non_finite_arrays_are_refused_with_the_row(name, value, match):
    """issue 16 defect 8: arrays are finite (the row is named) at the UI dataset boundary."""
    kw = _arrays()
    kw[name] = kw[name].copy()
    kw[name][2] = value
    with pytest.raises(ValueError, match=match):
        UncertainInputs(**kw)


def test_complex_and_negative_indices_are_refused():
    """issue 16 defect 8: complex arrays were truncated with only a ComplexWarning."""
    kw = _arrays()
    kw["cov"] = kw["cov"] + 0j
    with pytest.raises(ValueError, match="UncertainInputs.cov must be real numbers"):
        UncertainInputs(**kw)
    kw = _arrays()
    kw["ping_index"] = kw["ping_index"] - 3
    with pytest.raises(ValueError, match="ping_index must be >= 0"):
        UncertainInputs(**kw)


@settings(max_examples=80, deadline=None)
@given(hnp.arrays(st.sampled_from([np.float64, np.complex128, np.int16]), hnp.array_shapes(max_dims=3, max_side=4)))
def test_any_mean_array_gives_a_dataset_or_a_valueerror(mean):
    """Property: random arrays (NaN, inf, complex, wrong shapes) -> ValueError, never another exception."""
    kw = _arrays(4)
    kw["mean"] = mean
    try:
        ui = UncertainInputs(**kw)
    except ValueError:
        return
    assert ui.mean.shape == (4, 3) and np.all(np.isfinite(ui.mean))
