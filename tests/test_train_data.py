"""Tests for maps.train_data: input validation and covariance repair, the minibatch stream."""

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st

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
