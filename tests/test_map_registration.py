"""Tests of auvgp_env.experiments.map_registration: a map's shift against the true seabed."""

import numpy as np
import pytest

from auvgp_env.experiments.map_registration import Registration, footprint_mask, map_registration, summary_rows
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import make_terrain
from maps.ground_truth import GroundTruthPredictor

EXTENT = (150.0, 850.0, 150.0, 850.0)


@pytest.mark.parametrize("shift", [(7.0, -4.0), (-22.0, 5.0), (0.0, 0.0)])
def test_finds_a_known_shift_of_a_synthetic_map_within_one_grid_cell(shift):
    truth = make_terrain("default", seed=0)  # 2 m cells
    moved = Terrain(truth.z, truth.x + shift[0], truth.y + shift[1], name="moved")  # map(p) = truth(p - shift)
    r = map_registration(GroundTruthPredictor(moved), truth, EXTENT, search_m=30.0)
    cell = float(truth.x[1] - truth.x[0])
    assert abs(r["shift_x"] - shift[0]) <= cell and abs(r["shift_y"] - shift[1]) <= cell
    assert r["rms_after"] < 0.05 and (r["rms_before"] > 0.3 or shift == (0.0, 0.0))  # the shift mattered
    assert r["n_points"] > 3000


def test_the_footprint_mask_keeps_the_grid_points_near_soundings():
    # soundings along x = 503 m only: of the 20 m cells' centres (10, 30, ...), x = 510 is 7 m away, 490 is 13 m
    pts = np.column_stack([np.full(1001, 503.0), np.linspace(0.0, 1000.0, 1001)])
    mask = footprint_mask(pts, (0.0, 1000.0, 0.0, 1000.0), (50, 50))
    assert mask.shape == (50, 50) and mask.sum() == 50 and mask.all(axis=0).sum() == 1
    assert not footprint_mask(np.zeros((0, 2)), (0.0, 1000.0, 0.0, 1000.0), (5, 5)).any()
    truth = make_terrain("default", seed=0)
    pred = GroundTruthPredictor(truth)
    with pytest.raises(ValueError, match="selects no grid point"):
        map_registration(pred, truth, (0.0, 1000.0, 0.0, 1000.0), mask=np.zeros((80, 80), bool))


def test_summary_per_platform_and_kind():
    def row(p, k, s, rms):
        return Registration("t", 1, p, k, s, 0.0, s, 2.0, rms, 100, 0.68, 0.95)

    bound = Registration("t", 2, "auv", "ui", -54.0, 60.0, 80.7, 4.9, 3.8, 100, 0.6, 0.99, at_search_bound=True)
    rows = [row("auv", "ui", 20.0, 2.0), row("auv", "ui", 30.0, 3.0), bound, row("vessel", "ui", 1.0, 0.5)]
    s = summary_rows(rows)
    # the map at the search bound counts, but not in the shift statistics
    assert s[0][:8] == ["auv", "ui", 3, 25.0, 30.0, "0 of 3", 1, 3.0] and s[1][:7] == ["vessel", "ui", 1, 1.0, 1.0,
                                                                                        "1 of 1", 0]


def test_a_shift_beyond_the_search_box_is_flagged():
    truth = make_terrain("default", seed=0)
    moved = Terrain(truth.z, truth.x + 25.0, truth.y, name="moved")
    r = map_registration(GroundTruthPredictor(moved), truth, EXTENT, search_m=12.0)
    assert r["at_search_bound"] and r["shift_x"] >= 11.0
