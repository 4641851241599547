"""IQM, its bootstrap CI, paired differences."""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.experiments.rl_stats import iqm, iqm_bootstrap_ci, paired_difference


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)  # keeps 3, 4, 5, 6
    assert iqm([5.0]) == 5.0


def test_bootstrap_ci_covers_and_is_seeded():
    rng = np.random.default_rng(1)
    x = rng.normal(10.0, 2.0, 400)
    m, lo, hi = iqm_bootstrap_ci(x, n_boot=1000, seed=3)
    assert lo < m < hi
    # IQM of N(10, 2) is 10; its standard error at n = 400 is about 0.11 m, the interval ~±0.2
    assert lo < 10.0 < hi and 0.2 < hi - lo < 0.8
    assert iqm_bootstrap_ci(x, n_boot=1000, seed=3) == (m, lo, hi)


def test_paired_difference_mean_ci_and_p():
    rng = np.random.default_rng(0)
    b = rng.normal(0.0, 5.0, 100)
    a = b + 1.0 + rng.normal(0.0, 0.1, 100)  # a shared episode effect cancels in the pairing
    r = paired_difference(a, b)
    assert r["mean"] == pytest.approx(1.0, abs=0.05)  # 5 sigma of a 0.01 standard error
    assert 0.01 < r["half_width"] < 0.05 and r["p"] < 1e-10 and r["n"] == 100
    same = paired_difference(b, b)
    assert same["mean"] == 0.0 and same["p"] == 1.0
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference(a, b[:5])
    with pytest.raises(ValueError, match="finite"):
        iqm([np.nan, 1.0])
