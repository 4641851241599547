"""Simulation layer: terrain, plans, vehicle, dead reckoning, sonar, missions (data flow step 1)."""
