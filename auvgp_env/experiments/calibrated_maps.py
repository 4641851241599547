"""DI/UI map pairs trained with held-out survey lines and calibrated on them (issue 12).

A user has no ground truth, so a map's variance can only be checked against soundings it was not
trained on. :func:`train_calibrated_pair` holds out every ``every``-th straight line of the
survey's training section (``maps.survey_lines``), trains the DI and the UI map on the rest
(``auvgp_env.experiments.table1.train_pair``'s settings), and fits each map's calibration on the
held-out lines' dead-reckoned soundings (``maps.calibrate.calibrate_map``: variance scale, and
a correlated model-error term when the AIC prefers it). The raw maps are returned too: the
paper's filter is run on them, the correlated filter on the calibrated ones.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.experiments.survey import SurveyData
from maps.calibrate import calibrate_map, calibrated_copy
from maps.survey_lines import heldout_pings
from maps.svgp_map import SVGPMap
from maps.train import TrainConfig, train_map

__all__ = ["DEFAULT_HOLDOUT_EVERY", "heldout_beams", "train_calibrated_pair"]

DEFAULT_HOLDOUT_EVERY = 4  # every 4th survey line held out: 5 of the default survey's 20


def heldout_beams(data: SurveyData, every: int = DEFAULT_HOLDOUT_EVERY) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """``(held (N,), line id (N,))`` of the survey's beams: those on every ``every``-th training line.

    ``N`` is the number of uncertain-input beams (``data.ui``); held beams are a subset of
    ``data.train``. ValueError (naming the fix) when the survey has too few lines.
    """
    lines, _, held_ping = heldout_pings(data.mission, every)
    ping = data.ui.ping_index
    held = held_ping[ping] & data.train
    return held, lines[ping]


def train_calibrated_pair(data: SurveyData, config: TrainConfig, every: int = DEFAULT_HOLDOUT_EVERY,
                          progress: bool = False) -> tuple[tuple[SVGPMap, SVGPMap], tuple[SVGPMap, SVGPMap],
                                                           dict[str, Any]]:
    """``((di, ui), (di calibrated, ui calibrated), reports)`` of one survey (module docstring).

    ``reports``: per map kind, ``maps.calibrate.calibrate_map``'s report (before/after coverage
    of the held-out soundings, the fitted scale, model error and correlation length).
    """
    held, line_id = heldout_beams(data, every)
    keep = data.train & ~held
    di_pts = data.ui.dr_points[keep]
    ui_pts = data.ui.mean[keep]
    di = train_map(di_pts[:, :2], di_pts[:, 2], None, replace(config, mode="di"), progress=progress)
    ui = train_map(ui_pts[:, :2], ui_pts[:, 2], data.ui.cov_xy[keep], replace(config, mode="ui"), progress=progress)
    # What a user has of the held-out lines: their dead-reckoned soundings.
    hx = data.ui.dr_points[held]
    out: list[SVGPMap] = []
    reports: dict[str, Any] = {}
    for kind, m in (("di", di), ("ui", ui)):
        cal, rep = calibrate_map(m, hx[:, :2], hx[:, 2], line_id[held])
        rep["holdout_every"] = int(every)
        rep["n_heldout_beams"] = int(held.sum())
        reports[kind] = rep
        out.append(calibrated_copy(m, cal, rep))
    return (di, ui), (out[0], out[1]), reports
