"""Tests for maps.train_data: input validation and covariance repair, the minibatch stream."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from maps.train_data import BatchSampler, Minibatches, prepare_data, setup_data


def test_covariance_roundoff_is_repaired_and_counted():
    cov = np.array([[[1.0, 1.0], [1.0, 1.0 - 1e-9]], [[2.0, 0.0], [0.0, 3.0]], [[0.0, 0.0], [0.0, 0.0]]])
    d = prepare_data(np.zeros((3, 2)), np.zeros(3), cov)
    assert d.n_cov_repaired == 1
    L = d.chol_xy
    # L L^T reproduces the PSD rows exactly and the repaired one to its 1e-9 round-off
    np.testing.assert_allclose(L @ L.transpose(0, 2, 1), cov, atol=2e-9)
    assert np.all(L[2] == 0.0)
    packed = prepare_data(np.zeros((3, 2)), np.zeros(3), np.array([[2.0, 0.0, 3.0]] * 3))
    np.testing.assert_array_equal(packed.cov_xy[0], [[2.0, 0.0], [0.0, 3.0]])


@given(
    seed=st.integers(0, 2**16),
    log_scale=st.floats(-8, 6),
    corr=st.floats(-1.0, 1.0),
    n_bad=st.integers(0, 5),
)
def test_prepare_data_factors_and_counts(seed, log_scale, corr, n_bad):
    # Covariances from 1e-8 to 1e6 m² with any correlation (incl. exactly singular ±1): the closed
    # form 2x2 Cholesky reproduces them to 1e-9 of their scale, and non-finite rows are counted.
    rng = np.random.default_rng(seed)
    n = 30
    sx, sy = 10 ** (log_scale + rng.uniform(-1, 1, n)), 10 ** (log_scale + rng.uniform(-1, 1, n))
    sxy = corr * np.sqrt(sx * sy)
    cov = np.stack([np.stack([sx, sxy], -1), np.stack([sxy, sy], -1)], -2)
    xy, z = rng.normal(0, 100, (n, 2)), rng.normal(-30, 3, n)
    bad = rng.choice(n, n_bad, replace=False)
    z[bad] = np.nan
    d = prepare_data(xy, z, cov)
    assert d.n_dropped_nonfinite == n_bad and d.xy.shape == (n - n_bad, 2)
    L = d.chol_xy
    np.testing.assert_allclose(L @ L.transpose(0, 2, 1), d.cov_xy, rtol=0, atol=1e-9 * float(np.abs(d.cov_xy).max()))
    assert np.all(L[:, 0, 1] == 0.0)


def test_batch_sampler_slices_fresh_permutations():
    s = BatchSampler(10, 4, torch.Generator().manual_seed(0))
    a, b, c = s.next(), s.next(), s.next()
    # Two disjoint slices of one permutation, then a new permutation (2 indices skipped).
    assert len(set(a.tolist()) | set(b.tolist())) == 8
    assert c.shape == (4,) and len(set(c.tolist())) == 4
    full = BatchSampler(5, 9, torch.Generator().manual_seed(0))
    assert sorted(full.next().tolist()) == list(range(5))


def test_setup_data_reduces_sizes_and_scales(caplog):
    rng = np.random.default_rng(0)
    xy = rng.uniform(100.0, 300.0, (50, 2))
    messages: list[str] = []
    td = setup_data(xy, np.zeros(50), None, mode="ui", num_inducing=80, batch_size=64, standardize=True,
                    messages=messages)
    assert (td.num_inducing, td.batch_size, td.n, td.ui) == (50, 50, 50, False)
    assert any("reducing S to 50" in m for m in messages)
    np.testing.assert_allclose(td.xs.mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose(td.mu_xy + td.scale_xy * td.xs, xy, rtol=1e-12)


def test_minibatches_ui_samples_do_not_change_the_minibatch_sequence():
    rng = np.random.default_rng(1)
    xy, z = rng.uniform(0, 10, (30, 2)), rng.normal(size=30)
    cov = np.tile(np.eye(2), (30, 1, 1))
    kw = dict(num_inducing=5, batch_size=8, standardize=False, messages=[])
    di = setup_data(xy, z, cov, mode="di", **kw)
    ui = setup_data(xy, z, cov, mode="ui", **kw)
    t = (torch.as_tensor(xy), torch.as_tensor(z))
    bd, bu = Minibatches(di, *t, seed=3), Minibatches(ui, *t, seed=3)
    for _ in range(5):
        (xd, yd), (xu, yu) = bd.next(), bu.next()
        torch.testing.assert_close(yd, yu)  # same indices
        assert not torch.equal(xd, xu)  # UI inputs are samples around the DI ones


# ---------------------------------------------------------------------- issue 16: degenerate data


def _setup(xy, z, cov=None):
    return setup_data(xy, z, cov, mode="di", num_inducing=8, batch_size=16, standardize=True, messages=[])


@pytest.mark.parametrize(("xy", "match"), [
    (np.array([[1.0, 2.0]]), "at least 3 training points"),
    (np.full((3000, 2), 5.0), "span no area"),
    (np.zeros((3, 2)), "span no area"),
    (np.column_stack([np.arange(50.0), np.zeros(50)]), r"y range 0 m"),
])
def test_degenerate_training_data_is_refused(xy, match):
    """issue 16 defect 7: 1 point, 3,000 points at one xy and a (3,3) array of zeros made zero-area maps."""
    with pytest.raises(ValueError, match=match):
        _setup(xy, np.zeros(xy.shape[0]))


def test_empty_input_is_not_called_non_finite():
    """issue 16 defect 10: an empty training set said "all 0 rows have NaN/inf"."""
    with pytest.raises(ValueError, match=r"no training points: the input is empty \(0 rows\)"):
        prepare_data(np.zeros((0, 2)), np.zeros(0))


@pytest.mark.parametrize(("z", "xy_scale", "match"), [(1e300, 1.0, r"z = 1e\+300 m at row 7"),
                                                     (-2e6, 1.0, "z must be in metres"),
                                                     (0.0, 1e200, "x, y must be metres")])
def test_absurd_magnitudes_are_refused(z, xy_scale, match):
    """issue 16 defect 9: z = 1e300 ended in a GPyTorch Positive() traceback."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, (20, 2)) * xy_scale
    zz = np.zeros(20)
    zz[7] = z
    with pytest.raises(ValueError, match=match):
        prepare_data(xy, zz)


def test_complex_training_arrays_are_refused():
    """issue 16 defect 8: complex clouds were truncated with a ComplexWarning."""
    with pytest.raises(ValueError, match="complex"):
        prepare_data(np.zeros((4, 2)) + 1j, np.zeros(4))
    with pytest.raises(ValueError, match="cov_xy must be real"):
        prepare_data(np.zeros((4, 2)), np.zeros(4), np.zeros((4, 2, 2), complex))


@settings(max_examples=80, deadline=None)
@given(hnp.arrays(st.sampled_from([np.float64, np.complex128, np.int32]),
                  hnp.array_shapes(min_dims=1, max_dims=3, max_side=6)),
       st.integers(0, 6))
def test_prepare_and_setup_raise_only_valueerror(xy, nz):
    """Property: random arrays (NaN, inf, complex, wrong shapes) -> a result or a ValueError, nothing else."""
    try:
        _setup(xy, np.zeros(nz))
    except ValueError:
        pass
