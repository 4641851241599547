"""Localization agents: the SVGP particle filter (paper Sec. IV), dead reckoning, and their scoring over missions."""
