"""The constant-knob grid search: product grid, training episodes only, the argmax wins."""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.experiments.rl_evaluate import _grid
from auvgp_env.experiments.rl_knob_search import KNOB_SEARCH_START, grid_actions, search_constant_knobs
from auvgp_env.experiments.splits import EPISODE_SEED_BASE, EPISODE_SEED_SPAN


def test_grid_is_the_product_in_order():
    acts = grid_actions(((-1.0, 0.0), (0.5,), (0.0,), (0.0, 0.4)))
    assert [a.tolist() for a in acts] == [[-1, 0.5, 0, 0], [-1, 0.5, 0, pytest.approx(0.4)],
                                          [0, 0.5, 0, 0], [0, 0.5, 0, pytest.approx(0.4)]]
    with pytest.raises(ValueError, match="at least one value"):
        grid_actions(((0.0,), ()))
    assert _grid("[[-1, 0], [0], [0], [0]]") == ((-1.0, 0.0), (0.0,), (0.0,), (0.0,))
    with pytest.raises(ValueError, match="JSON list"):
        _grid("[1, 2]")


def test_search_picks_the_best_mean_training_return():
    kw = {"n_particles": 10, "beams_per_ping": 8, "episode_steps": 15}
    best, table = search_constant_knobs("auvgp_env/FilterTuning-v1", "oracle", kw, n_episodes=2,
                                        grid=((-1.0, 0.0), (0.0, 1.0), (0.0,), (0.0,)))
    assert len(table) == 4
    i = int(np.argmax([r["mean_return_m"] for r in table]))
    np.testing.assert_array_equal(best, np.array(table[i]["action"], dtype=np.float32))
    # distinct knobs give distinct returns on the same episodes (the search can tell them apart)
    assert len({round(r["mean_return_m"], 6) for r in table}) == 4
    # it scores training episodes (below the validation block), never validation or test
    assert KNOB_SEARCH_START + 2 < EPISODE_SEED_SPAN and EPISODE_SEED_BASE["train"] == 0
    with pytest.raises(ValueError, match="3 components"):
        search_constant_knobs("auvgp_env/FilterTuning-v1", "oracle", kw, 1, grid=((0.0,), (0.0,), (0.0,)))
