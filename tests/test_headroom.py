"""Tests of auvgp_env.experiments.headroom: DR, the SVGP-PF and the oracle PF on the same episodes."""

import numpy as np
import pytest

from auvgp_env.experiments.headroom import AGENTS, headroom_rows, normalised_score, run_headroom


def test_normalised_score_is_zero_for_dr_and_one_for_the_oracle():
    rng = np.random.default_rng(0)
    dr = rng.uniform(15.0, 25.0, 40)
    oracle = rng.uniform(0.0, 1.0, 40)
    half = 0.5 * (dr + oracle)
    assert normalised_score(dr, dr, oracle)[0] == 0.0
    assert normalised_score(dr, oracle, oracle)[0] == 1.0
    s, lo, hi = normalised_score(dr, half, oracle)
    assert s == pytest.approx(0.5, abs=1e-12) and lo <= s <= hi  # halfway on every episode: the bootstrap too
    assert hi - lo < 1e-9
    worse = dr + 5.0
    assert normalised_score(dr, worse, oracle)[0] < 0.0  # a loss to DR is negative, not clipped
    with pytest.raises(ValueError, match="same episodes"):
        normalised_score(dr, dr[:3], oracle)


def test_no_gap_between_dr_and_the_oracle_gives_nan_not_a_division_by_zero():
    x = np.ones(5)
    s, lo, hi = normalised_score(x, x, x)
    assert np.isnan(s) and np.isnan(lo) and np.isnan(hi)


def test_three_agents_play_the_same_episodes_and_the_table_is_paired():
    rec = run_headroom("ui", "test", n_episodes=2, first_episode=3,
                       env_kwargs={"episode_steps": 20, "max_episode_steps": 20, "n_particles": 30}, progress=False)
    assert set(rec) == set(AGENTS)
    seeds = {a: [r["episode_seed"] for r in rec[a]] for a in AGENTS}
    assert seeds["dr"] == seeds["svgp_pf"] == seeds["oracle_pf"] and len(seeds["dr"]) == 2
    assert all(r["steps"] == 20 for a in AGENTS for r in rec[a])
    rows = {r[0]: r for r in headroom_rows(rec)}
    assert rows["dr"][3] == 0.0 and rows["dr"][5] == 0.0 and rows["oracle_pf"][5] == 1.0
    # the true seabed as the map: the filter resolves the 20 m offset within a few pings
    assert rows["oracle_pf"][1] < 0.5 * rows["dr"][1]


def test_the_oracle_is_not_a_map_setting_here():
    with pytest.raises(ValueError, match="learned-map setting.*the oracle is the third agent"):
        run_headroom("oracle", n_episodes=1)


def test_set_items_are_json_values_or_strings():
    from auvgp_env.experiments.headroom import parse_set

    assert parse_set(["init_heading_std_deg=3", "likelihood=paper", "faults={\"drop_ping_rate\": 0.1}"]) == {
        "init_heading_std_deg": 3, "likelihood": "paper", "faults": {"drop_ping_rate": 0.1}}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_set(["oops"])
