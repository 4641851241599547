"""DI/UI map pairs trained with held-out survey lines and calibrated on them (issue 12).

A user has no ground truth, so a map's variance can only be checked against soundings it was not
trained on. :func:`train_calibrated_pair` holds out every ``every``-th straight line of the
survey's training section (``maps.survey_lines``), trains the DI and the UI map on the rest
(``auvgp_env.experiments.table1.train_pair``'s settings), and fits each map's calibration on the
held-out lines' dead-reckoned soundings (``maps.calibrate.calibrate_map``: variance scale, and
a correlated model-error term when the AIC prefers it); ``calibrate_on_centre`` adds the
survey's centre lines, which no map is trained on, so the calibration also sees the error where
the filter will fly. The raw maps are returned too: the paper's filter is run on them, the
correlated filter on the calibrated ones.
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


def heldout_beams(data: SurveyData, every: int = DEFAULT_HOLDOUT_EVERY,
                  centre: bool = False) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """``(held (N,), line id (N,))`` of the survey's beams: those on every ``every``-th training line,
    and with ``centre`` also every beam of the survey's centre section.

    ``N`` is the number of uncertain-input beams (``data.ui``). The training-line beams are a subset
    of ``data.train``; the centre's are never trained on, so adding them changes what the maps are
    calibrated on, not what they learn. ValueError (naming the fix) when the survey has too few lines.
    """
    lines, _, held_ping = heldout_pings(data.mission, every)
    ping = data.ui.ping_index
    held = held_ping[ping] & data.train
    if centre:
        held = held | ~data.train
    return held, lines[ping]


def train_calibrated_pair(data: SurveyData, config: TrainConfig, every: int = DEFAULT_HOLDOUT_EVERY,
                          progress: bool = False, calibrate_on_centre: bool = False,
                          ) -> tuple[tuple[SVGPMap, SVGPMap], tuple[SVGPMap, SVGPMap], dict[str, Any]]:
    """``((di, ui), (di calibrated, ui calibrated), reports)`` of one survey (module docstring).

    ``calibrate_on_centre``: calibrate on the survey's centre lines too (never trained on), i.e. on
    soundings across the area a filter will fly, not only on the ring's held-out lines.
    ``reports``: per map kind, ``maps.calibrate.calibrate_map``'s report (before/after coverage
    of the held-out soundings, the fitted scale, model error and correlation length).
    """
    held, line_id = heldout_beams(data, every, centre=calibrate_on_centre)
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
        rep["n_centre_beams"] = int((held & ~data.train).sum())
        reports[kind] = rep
        out.append(calibrated_copy(m, cal, rep))
    return (di, ui), (out[0], out[1]), reports
