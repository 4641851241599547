"""``auvgp calibrate-map``: score a map's variance on held-out soundings and fit its calibration.

A map trained with ``auvgp train-map --holdout-lines K`` records which straight survey lines it
never saw (``metadata["holdout"]``, ``maps.survey_lines``). Given the same mission (or UI dataset
and ``--mission``) this command takes the soundings of those lines, predicts them with the map's
*latent* variance, and reports the z-scores ``(z_obs − μ) / sqrt(v + noise)``: their RMS and the
fractions within 1σ and 2σ (``maps.calibration.coverage_report``). A points file (x y z) of any
soundings the map was not trained on can stand in for the lines (one "line" in file order).

Unless ``--no-fit``, it then fits the variance calibration (``maps.calibration.fit_calibration``:
a variance scale, and a model-error variance with its correlation length when that helps) and
writes a NEW map file (``--out``; never the input) whose ``metadata["calibration"]`` holds it with
the before/after report. Every predictor built from that map applies it.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from auvgp_env.fileio import add_force_argument, check_output
from maps.calibration import IDENTITY, MODEL_ERRORS, MapCalibration, coverage_report, fit_calibration, zscores
from maps.points_io import PointSet, load_points
from maps.survey_lines import point_ping_index
from maps.svgp_map import SVGPMap

__all__ = ["heldout_soundings", "calibrate_map", "calibrated_copy", "add_cli_arguments", "cli_main"]


def heldout_soundings(smap: SVGPMap, points: PointSet) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                                  NDArray[np.int64], str]:
    """The held-out soundings ``(xy (n, 2) m, z (n,) m, line_id (n,), source)`` of ``points`` for ``smap``.

    ``points`` from a mission (or a UI dataset with ``mission=``): the soundings on the lines
    recorded in ``smap.metadata["holdout"]`` (their ping ranges); the mission must have the
    recorded number of pings. Any other point set: all its points, one line. A map without a
    holdout record given a mission is a ``ValueError`` (its soundings were trained on).
    """
    kind = points.metadata.get("kind")
    if kind == "mission" or (kind == "ui" and points.metadata.get("mission")):
        rec = smap.metadata.get("holdout")
        if not rec:
            raise ValueError("the map records no held-out survey lines (metadata['holdout']): train it with "
                             "`auvgp train-map --holdout-lines K`, or pass soundings it was not trained on as a points file")
        ping, mission = point_ping_index(points.metadata, len(points))
        if int(rec.get("mission_n_pings", -1)) != mission.n_pings:
            raise ValueError(f"the mission has {mission.n_pings} pings but the map's held-out lines were taken from "
                             f"one with {rec.get('mission_n_pings')} ({rec.get('mission')}): pass that mission")
        line_of_ping = np.full(mission.n_pings, -1, dtype=np.int64)
        for lid, (first, last) in zip(rec["line_ids"], rec["ping_ranges"]):  # a handful of lines
            line_of_ping[int(first):int(last) + 1] = int(lid)
        lid_pt = line_of_ping[ping]
        sel = lid_pt >= 0
        if not sel.any():
            raise ValueError("no soundings of the points lie on the map's held-out lines (empty overlap)")
        return points.xy[sel], points.z[sel], lid_pt[sel], "held-out survey lines"
    return points.xy, points.z, np.zeros(len(points), dtype=np.int64), "points file"


def _inside(smap: SVGPMap, xy: NDArray[np.float64]) -> NDArray[np.bool_]:
    x0, x1, y0, y1 = smap.extent
    return np.isfinite(xy).all(1) & (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)


def calibrate_map(
    smap: SVGPMap, xy: NDArray[np.float64], z: NDArray[np.float64], line_id: NDArray[np.int64] | None = None, *,
    model_error: Literal["auto", "none", "white", "correlated"] = "auto", fit: bool = True,
    noise_var_m2: float | None = None,
) -> tuple[MapCalibration, dict[str, Any]]:
    """Score (and fit) ``smap``'s variance on held-out soundings ``xy`` (m), ``z`` (m) → ``(calibration, report)``.

    Only soundings inside the map extent with finite values are used (the others are counted).
    The latent variance is used, whatever calibration the map has now. ``fit=False`` returns the
    identity and the report ``{"before": ...}``; otherwise ``maps.calibration.fit_calibration``.
    ``noise_var_m2`` replaces the map's learned noise in the z-scores (m²), e.g. the sonar's
    specified noise: a UI map's learned noise also holds map error (docs/maps-training.md), which
    the fit can then move into the map's variance.
    """
    p = np.asarray(xy, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64).reshape(-1)
    if p.ndim != 2 or p.shape[1] != 2 or zz.shape != (p.shape[0],):
        raise ValueError(f"held-out soundings need xy (n, 2) and z (n,), got {p.shape} and {zz.shape}")
    lid = np.zeros(zz.size, dtype=np.int64) if line_id is None else np.asarray(line_id).reshape(-1)
    ok = _inside(smap, p) & np.isfinite(zz)
    if not ok.any():
        raise ValueError(f"none of the {zz.size} held-out soundings is finite and inside the map extent "
                         f"{smap.extent} (empty overlap)")
    noise = float(smap.noise) if noise_var_m2 is None else float(noise_var_m2)
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"--noise-var must be a finite variance >= 0 (m²), got {noise_var_m2}")
    pred = smap.compiled()
    mu, v = pred.predict_latent(p[ok])
    report: dict[str, Any] = {"n_soundings": int(zz.size), "n_outside_or_nonfinite": int(zz.size - ok.sum()),
                              "noise_var_m2": noise, "noise_source": "map" if noise_var_m2 is None else "given"}
    if not fit:
        report["before"] = coverage_report(zscores(zz[ok], mu, v, noise))
        return IDENTITY, report
    cal, info = fit_calibration(zz[ok], mu, v, noise, xy=p[ok], line_id=lid[ok], model_error=model_error)
    report.update(info)
    cv = _cross_validated(zz[ok], mu, v, noise, p[ok], lid[ok], model_error)
    if cv is not None:
        report["cross_validated"] = cv
    return cal, report


def _cross_validated(z: NDArray[np.float64], mu: NDArray[np.float64], v: NDArray[np.float64], noise: float,
                     xy: NDArray[np.float64], lid: NDArray[np.int64], model_error: Any) -> dict[str, Any] | None:
    """Two-fold cross-validation by line: fit on every other held-out line, score the rest, and back.

    The in-sample "after" coverage is the fit's own target; this one is out of sample. None with
    fewer than two lines.
    """
    lines = np.unique(lid)
    if lines.size < 2:
        return None
    zs = []
    for fold in (lines[::2], lines[1::2]):
        fit_on = np.isin(lid, fold)
        cal, _ = fit_calibration(z[fit_on], mu[fit_on], v[fit_on], noise, xy=xy[fit_on], line_id=lid[fit_on],
                                 model_error=model_error)
        zs.append(zscores(z[~fit_on], mu[~fit_on], v[~fit_on], noise, cal))
    return {"folds": "every other held-out line", **coverage_report(np.concatenate(zs))}


def calibrated_copy(smap: SVGPMap, calibration: MapCalibration, report: dict[str, Any]) -> SVGPMap:
    """A new map sharing ``smap``'s model with ``metadata["calibration"]`` = calibration + report."""
    md = dict(smap.metadata)
    md["calibration"] = {**calibration.to_json(), "report": report}
    return SVGPMap(smap.model, smap.likelihood, md)


# ---------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp calibrate-map``."""
    parser.add_argument("map", help="map file (auvgp train-map, ideally with --holdout-lines K)")
    parser.add_argument("data", help="held-out soundings: the mission .npz (or UI dataset with --mission) the map was "
                        "trained from (its held-out lines are used), or a points file x y z the map never saw")
    parser.add_argument("--mission", default=None, help="with a UI dataset: the mission it was propagated from")
    parser.add_argument("--kind", choices=("auto", "mission", "ui", "points"), default="auto", help="data file kind")
    parser.add_argument("--columns", default=None, help="points files: column names or indices for x,y,z")
    parser.add_argument("--out", "-o", default=None,
                        help="calibrated map file to write (a new file; never the input map); needed unless --no-fit")
    add_force_argument(parser)
    parser.add_argument("--model-error", choices=MODEL_ERRORS, default="auto",
                        help="none: variance scale only; white/correlated: also a model-error variance (correlated: "
                        "with a correlation length from the residuals' autocorrelation); auto: the model error when "
                        "it lowers the AIC, correlated")
    parser.add_argument("--noise-var", type=float, default=None, metavar="M2",
                        help="sounding noise variance (m²) for the z-scores instead of the map's learned noise, e.g. "
                        "the sonar's specification: a UI map's learned noise also holds map error")
    parser.add_argument("--no-fit", action="store_true", help="only report the coverage; write nothing")


def _line(name: str, r: dict[str, Any]) -> str:
    return (f"{name}: n={r['n']}  z-RMS {r['z_rms']:.3f}  within 1σ {r['within_1sigma']:.3f}  "
            f"within 2σ {r['within_2sigma']:.3f}  (calibrated Gaussian: 1, 0.683, 0.954)")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp calibrate-map``: report the coverage, fit and write the calibrated map."""
    if not args.no_fit:
        if args.out is None:
            raise ValueError("--out is required to write the calibrated map (or pass --no-fit to only report)")
        check_output(args.out, inputs=[args.map, args.data, args.mission], force=args.force, what="map file")
    smap = SVGPMap.load(args.map)
    prefer: Literal["mean", "dr"] = "mean" if smap.metadata.get("input_mode") == "ui" else "dr"
    points = load_points(args.data, kind=args.kind, prefer=prefer, columns=args.columns, mission=args.mission)
    xy, z, lid, source = heldout_soundings(smap, points)
    cal, report = calibrate_map(smap, xy, z, lid, model_error=args.model_error, fit=not args.no_fit,
                                noise_var_m2=args.noise_var)
    report["source"] = source
    print(_line(f"before ({source})", report["before"]))
    if args.no_fit:
        return 0
    print(_line("after ", report["after"]))
    if "cross_validated" in report:
        print(_line("after, 2-fold by line (out of sample)", report["cross_validated"]))
    print(f"calibration: variance_scale {cal.variance_scale:.4g}, model_error_var_m2 {cal.model_error_var_m2:.4g}, "
          f"error_correlation_m {cal.error_correlation_m if cal.error_correlation_m is None else round(cal.error_correlation_m, 1)}")
    calibrated_copy(smap, cal, report).save(args.out, force=args.force, inputs=[args.map, args.data, args.mission])
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
