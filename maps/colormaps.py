"""The colour maps every figure and rendered frame uses, in a module with no side effects.

``maps.figures`` switches matplotlib to the headless Agg backend when it is imported; the
environments' renderer must not (it would stop ``render_mode="human"`` windows), so the names
live here and both import them.
"""

from __future__ import annotations

__all__ = ["DEPTH_CMAP", "ERROR_CMAP"]

# matplotlib's YlGnBu_r: sequential, near-monotone lightness from deep navy to pale yellow, so
# deeper seabed (more negative z) reads darker.
DEPTH_CMAP = "YlGnBu_r"
# Errors and variances: a perceptually uniform map distinct from the depth one.
ERROR_CMAP = "magma"
