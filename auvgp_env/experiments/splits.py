"""Held-out splits for RL experiments: terrains and episode seeds into train / validation / test.

A split is a fixed, documented list of seabeds and a fixed block of episode seeds (issue 13).
``test`` is for the final tables only: training draws from ``train``, model selection (SB3's
``EvalCallback``, the constant-knob grid search) from ``train`` / ``validation``; nothing in
``auvgp train-agent`` reads ``test``.

Two map settings (``maps=``):

* ``"oracle"`` — terrain variety: every terrain family of ``auvgp_env.sim.terrain_gen``
  (``FAMILIES``) with split-specific generator seeds (``TERRAIN_SEEDS``; seed 0, the bundled
  maps' seabed, is in no split), and the true terrain as the map (``map_path="oracle"``).
* ``"terrain-ui"`` / ``"terrain-di"`` — the same seabeds as ``"oracle"``, each on its own
  *learned* map of that kind, trained by the bundled maps' recipe on a survey of that seabed
  (``auvgp_env.experiments.split_maps``, cached on disk, built on first use or ahead of time by
  ``auvgp split-maps``): terrain variety and map error together.
* ``"vessel-ui"`` / ``"vessel-di"`` and ``"usbl-ui"`` / ``"usbl-di"`` — the same seabeds on
  *registered* prior maps by the same recipe, from a survey whose soundings are positioned by a
  surface vessel's GNSS or by an AUV tied to USBL fixes (``auvgp_env.sim.navigation``), as the
  prior maps of terrain-relative navigation are in practice; the AUV's own survey (``terrain-*``)
  drifts, so its maps are misregistered by tens of metres.
* ``"ui"`` / ``"di"`` — the bundled default map of that kind (``map_path=None``). Those maps
  cover one seabed (``terrain="default"``, seed 0), so only the episode seeds are held out.

Episode ``i`` of a split uses terrain ``i mod n_terrains`` of the split and episode seed
``EPISODE_SEED_BASE[split] + i``; the seed blocks are ``EPISODE_SEED_SPAN`` wide and disjoint.
In the replay environments the episode seed draws the transect (heading), the initial offset
and the noise, so held-out seeds are held-out transects too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from auvgp_env.experiments.split_maps import SPLIT_MAP_SETTINGS, split_map_path

__all__ = [
    "SPLITS",
    "MAP_SETTINGS",
    "FAMILIES",
    "TERRAIN_SEEDS",
    "EPISODE_SEED_BASE",
    "EPISODE_SEED_SPAN",
    "Episode",
    "check_split",
    "split_terrains",
    "split_episode",
    "split_episodes",
]

SPLITS = ("train", "validation", "test")
MAP_SETTINGS = ("oracle", "ui", "di", *SPLIT_MAP_SETTINGS)
FAMILIES = ("hills_and_ridges", "rolling_hills", "sand_waves", "trench_ridges")
# Generator seeds per split (disjoint; 0 is the bundled maps' seabed and stays out of every split).
TERRAIN_SEEDS: dict[str, tuple[int, ...]] = {"train": (1, 2, 3), "validation": (101,), "test": (201, 202)}
EPISODE_SEED_SPAN = 1_000_000
EPISODE_SEED_BASE: dict[str, int] = {"train": 0, "validation": EPISODE_SEED_SPAN, "test": 2 * EPISODE_SEED_SPAN}


@dataclass(frozen=True)
class Episode:
    """One episode of a split: the env keyword arguments of its terrain/map and its reset seed."""

    split: str
    index: int
    seed: int
    terrain: str
    terrain_seed: int
    map_path: str | None
    map_kind: str

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` keyword arguments that select this episode's terrain and map."""
        return {"terrain": self.terrain, "terrain_seed": self.terrain_seed, "map_path": self.map_path,
                "map_kind": self.map_kind}


def check_split(split: str, maps: str = "oracle") -> None:
    """ValueError naming the valid values for an unknown ``split`` or ``maps``."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    if maps not in MAP_SETTINGS:
        raise ValueError(f"unknown map setting {maps!r}; valid: {', '.join(MAP_SETTINGS)} "
                         "('oracle': several terrains, the true seabed as map; 'terrain-ui'/'terrain-di': the same "
                         "terrains, each on its own learned map from the AUV's own survey; 'vessel-*'/'usbl-*': "
                         "registered maps from a GNSS vessel or USBL-aided survey; 'ui'/'di': the bundled map's seabed)")


def split_terrains(split: str, maps: str = "oracle") -> list[tuple[str, int]]:
    """The ``(terrain family, generator seed)`` pairs of ``split``, in episode order."""
    check_split(split, maps)
    if maps in ("ui", "di"):
        return [("default", 0)]
    return [(fam, s) for s in TERRAIN_SEEDS[split] for fam in FAMILIES]


def split_episode(split: str, index: int, maps: str = "oracle") -> Episode:
    """Episode ``index`` (>= 0, < ``EPISODE_SEED_SPAN``) of ``split``; the same arguments give the same episode."""
    check_split(split, maps)
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < EPISODE_SEED_SPAN:
        raise ValueError(f"episode index must be an integer in [0, {EPISODE_SEED_SPAN}), got {index!r}")
    terrains = split_terrains(split, maps)
    terrain, tseed = terrains[index % len(terrains)]
    if maps in SPLIT_MAP_SETTINGS:
        kind, platform = SPLIT_MAP_SETTINGS[maps]
        map_path: str | None = str(split_map_path(terrain, tseed, kind, platform=platform))
    else:
        kind, map_path = ("ui", "oracle") if maps == "oracle" else (maps, None)
    return Episode(split=split, index=index, seed=EPISODE_SEED_BASE[split] + index, terrain=terrain,
                   terrain_seed=tseed, map_path=map_path, map_kind=kind)


def split_episodes(split: str, n: int, maps: str = "oracle", start: int = 0) -> list[Episode]:
    """Episodes ``start .. start + n - 1`` of ``split`` (every terrain of the split once per ``n_terrains``)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of episodes must be a positive integer, got {n!r}")
    return [split_episode(split, start + i, maps) for i in range(n)]
