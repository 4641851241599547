"""Tests of agents.resampling: unbiased copy counts, index range, pinned cumulative sums, ESS."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.resampling import (
    RESAMPLERS,
    effective_sample_size,
    get_resampler,
    resample_rows,
    resampler_names,
    residual_resample,
    systematic_resample,
)

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

NAMES = sorted(RESAMPLERS)


@pytest.mark.parametrize("name", NAMES)
def test_expected_copy_counts_equal_n_times_w(name):
    rng = np.random.default_rng(1)
    n, reps = 20, 4000
    w = rng.dirichlet(np.full(n, 0.7))
    fn = get_resampler(name)
    counts = np.zeros(n)
    for _ in range(reps):
        counts += np.bincount(fn(w, rng), minlength=n)
    mean = counts / reps
    # Bound: a copy count's variance is at most the multinomial N w (1 - w) for multinomial,
    # stratified and residual resampling (Douc & Cappe 2005), and at most 1/4 for systematic
    # (its counts are floor or ceil of N w). So the mean over `reps` runs has std
    # <= sqrt(max(N w (1-w), 1/4) / reps); 5 std is a two-sided CLT tail of ~6e-7 per particle.
    sigma = np.sqrt(np.maximum(n * w * (1 - w), 0.25) / reps)
    assert np.all(np.abs(mean - n * w) < 5 * sigma), (mean - n * w) / sigma


def test_systematic_counts_are_floor_or_ceil():
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(37))
    for _ in range(200):
        c = np.bincount(systematic_resample(w, rng), minlength=37)
        assert np.all((c >= np.floor(37 * w) - 1e-9) & (c <= np.ceil(37 * w) + 1e-9))


def test_residual_keeps_the_deterministic_copies():
    rng = np.random.default_rng(3)
    w = rng.dirichlet(np.ones(25) * 0.3)
    for _ in range(200):
        c = np.bincount(residual_resample(w, rng), minlength=25)
        assert np.all(c >= np.floor(25 * w))
        assert c.sum() == 25


class _TopRng:
    """A generator whose uniforms are the largest double below 1 (worst case for cumsum round-off)."""

    def random(self, size=None):
        u = np.nextafter(1.0, 0.0)
        return u if size is None else np.full(size, u)


@pytest.mark.parametrize("name", NAMES)
def test_pinned_cumsum_never_indexes_past_the_end(name):
    # 0.1 * 10 sums to 0.9999999999999999 in float64; without pinning u ~ 1 would search past N-1.
    w = np.full(10, 0.1)
    w[-1] = 0.0  # the last particle has zero weight, so the last non-zero one must be picked
    idx = get_resampler(name)(w, _TopRng())
    assert idx.max() <= 8 and idx.min() >= 0


@pytest.mark.parametrize("name", NAMES)
def test_one_hot_weights_copy_the_single_particle(name):
    w = np.zeros(15)
    w[6] = 1.0
    assert np.all(get_resampler(name)(w, np.random.default_rng(0)) == 6)


@given(st.lists(st.floats(0.0, 1e6, allow_nan=False), min_size=1, max_size=60).filter(lambda v: sum(v) > 0),
       st.sampled_from(NAMES), st.integers(0, 2**31))
def test_indices_are_valid_for_any_weights(ws, name, seed):
    w = np.asarray(ws)
    idx = get_resampler(name)(w, np.random.default_rng(seed))
    assert idx.shape == (w.size,)
    assert idx.min() >= 0 and idx.max() < w.size
    assert np.all(w[idx] > 0)  # a zero-weight particle is never an ancestor


@pytest.mark.parametrize("bad", [np.array([0.5, np.nan]), np.array([0.5, -0.1]), np.zeros(3), np.zeros(0)])
def test_bad_weights_raise_a_clear_error(bad):
    with pytest.raises(ValueError, match="weights"):
        residual_resample(bad, np.random.default_rng(0))


def test_effective_sample_size():
    assert effective_sample_size(np.ones(50)) == pytest.approx(50.0, rel=1e-12)
    assert effective_sample_size(np.eye(1, 50)[0]) == pytest.approx(1.0, rel=1e-12)
    w = np.array([0.5, 0.25, 0.25])
    assert effective_sample_size(w) == pytest.approx(1.0 / (0.25 + 0.0625 + 0.0625), rel=1e-12)
    assert effective_sample_size(4 * w) == pytest.approx(effective_sample_size(w), rel=1e-12)  # scale-free


def test_unknown_resampler_names_the_choices():
    with pytest.raises(ValueError, match="residual"):
        get_resampler("bogus")
    assert get_resampler(systematic_resample) is systematic_resample


def test_resampler_names_is_the_registry_with_the_paper_default_first():
    names = resampler_names()
    assert names[0] == "residual"
    assert set(names) == set(RESAMPLERS)
    for name in names:
        assert get_resampler(name) is RESAMPLERS[name]


@pytest.mark.parametrize("name", list(RESAMPLERS))
def test_resample_rows_equals_the_single_resampler_row_by_row(name):
    # Exact equality: the row-wise form makes the same draws from each row's generator and
    # counts the same cumulative-sum comparisons (no tolerance needed, none given).
    rng = np.random.default_rng(11)
    for _ in range(20):
        W = rng.random((5, 64)) ** rng.uniform(0.5, 20.0)
        W[rng.random((5, 64)) < 0.3] = 0.0
        W[:, 0] += 1e-6
        seeds = rng.integers(0, 2**32, 5)
        rows = resample_rows(RESAMPLERS[name], W, [np.random.default_rng(s) for s in seeds])
        single = np.stack([RESAMPLERS[name](W[k], np.random.default_rng(s)) for k, s in enumerate(seeds)])
        assert np.array_equal(rows, single)


def test_resample_rows_applies_a_custom_resampler_per_row_and_checks_weights():
    def first(w, rng):
        return np.zeros(w.size, dtype=np.intp)

    out = resample_rows(first, np.ones((3, 4)), [np.random.default_rng(0)] * 3)
    assert out.shape == (3, 4) and not out.any()
    with pytest.raises(ValueError, match="one generator per row"):
        resample_rows(RESAMPLERS["systematic"], np.ones((3, 4)), [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="sum to 0"):
        resample_rows(RESAMPLERS["systematic"], np.zeros((2, 4)), [np.random.default_rng(0)] * 2)
