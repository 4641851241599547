"""Tests of auvgp_env.experiments.survey: the simulated survey of Tables I and II, its options and CLI arguments."""

import argparse

import numpy as np
import pytest

from auvgp_env.experiments.survey import (
    SurveyOptions,
    add_survey_arguments,
    build_terrain,
    simulate_survey_data,
    survey_from_args,
    survey_sonar,
)
from auvgp_env.sim.sonar import SonarConfig

# A 300 m x 300 m seabed at 4 m with 8 beams per ping: ~3 k pings, ~25 k beams; seconds to run.
TINY = SurveyOptions(terrain_size_m=(300.0, 300.0), terrain_resolution_m=4.0, n_beams=8)


def test_survey_data_split_and_zero_noise_dr_equals_gt():
    ter = build_terrain(TINY)
    d = simulate_survey_data(ter, 0.0, 3, TINY)
    assert d.train.any() and (~d.train).any()
    np.testing.assert_allclose(d.ui.dr_points, d.ui.gt_points, atol=1e-9)
    cx0, cx1, cy0, cy1 = d.centre_extent
    x0, x1, y0, y1 = d.extent
    assert x0 < cx0 < cx1 < x1 and y0 < cy0 < cy1 < y1  # the unseen centre lies inside the survey
    d2 = simulate_survey_data(ter, 2e-3, 3, TINY)
    assert np.max(np.linalg.norm(d2.ui.dr_points - d2.ui.gt_points, axis=1)) > 0.5  # drifted DR


def test_survey_sonar_follows_the_options():
    s = survey_sonar(SurveyOptions(n_beams=12, swath_deg=90.0, ping_rate_hz=2.0))
    assert isinstance(s, SonarConfig)
    assert (s.n_beams, s.swath_deg, s.ping_rate_hz) == (12, 90.0, 2.0)


def test_options_round_trip_and_cli_arguments():
    assert SurveyOptions.from_dict(TINY.to_dict()) == TINY
    parser = argparse.ArgumentParser()
    add_survey_arguments(parser)
    assert survey_from_args(parser.parse_args([])) == SurveyOptions()  # CLI defaults = the dataclass defaults
    got = survey_from_args(parser.parse_args(["--terrain-size", "300", "300", "--terrain-resolution", "4",
                                              "--beams", "8"]))
    assert got == TINY


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="yaw noise"):
        simulate_survey_data(build_terrain(TINY), -1e-3, 0, TINY)
    with pytest.raises(ValueError, match="unknown survey option"):
        SurveyOptions.from_dict({"beams": 3})
    with pytest.raises(ValueError, match="procedural terrains only"):
        build_terrain(SurveyOptions(terrain=str(tmp_path / "grid.npz"), terrain_size_m=(100.0, 100.0)))
