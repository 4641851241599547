"""Held-out splits: disjoint, deterministic, refusing unknown names."""

from __future__ import annotations

import pytest

from auvgp_env.experiments.splits import (
    EPISODE_SEED_SPAN,
    FAMILIES,
    SPLITS,
    split_episode,
    split_episodes,
    split_terrains,
)
from auvgp_env.sim.terrain_gen import terrain_names


def test_terrains_and_seeds_are_disjoint_across_splits():
    terrains = {s: set(split_terrains(s)) for s in SPLITS}
    seeds = {s: {e.seed for e in split_episodes(s, 500)} for s in SPLITS}
    for i, a in enumerate(SPLITS):
        for b in SPLITS[i + 1:]:
            assert not terrains[a] & terrains[b], (a, b)
            assert not seeds[a] & seeds[b], (a, b)
    # every family in every split, and the bundled maps' seabed (default = hills_and_ridges seed 0) in none
    for s in SPLITS:
        assert {f for f, _ in terrains[s]} == set(FAMILIES)
        assert ("hills_and_ridges", 0) not in terrains[s]
    assert set(FAMILIES) <= set(terrain_names())


def test_episodes_are_deterministic_and_cycle_terrains():
    a = split_episodes("validation", 9)
    assert a == split_episodes("validation", 9)
    assert split_episode("validation", 5) == a[5]
    n_t = len(split_terrains("validation"))
    assert a[0].env_kwargs() == split_episode("validation", n_t).env_kwargs()
    assert a[0].seed + n_t == split_episode("validation", n_t).seed
    assert a[0].env_kwargs()["map_path"] == "oracle"
    b = split_episodes("test", 3, maps="ui")
    assert all(e.env_kwargs() == {"terrain": "default", "terrain_seed": 0, "map_path": None, "map_kind": "ui"} for e in b)
    assert [e.seed for e in b] == [2 * EPISODE_SEED_SPAN + i for i in range(3)]


def test_unknown_split_or_map_or_index_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown split 'tst'.*train, validation, test"):
        split_episodes("tst", 3)
    with pytest.raises(ValueError, match="unknown map setting 'UI'"):
        split_terrains("train", maps="UI")
    with pytest.raises(ValueError, match="episode index"):
        split_episode("train", -1)
    with pytest.raises(ValueError, match="positive integer"):
        split_episodes("train", 0)
