"""The map error scale K from pings with known poses: the composite-likelihood sandwich.

The correlated likelihood (:mod:`agents.correlated_measurement_model`) models the error between
the beams of one ping and tempers consecutive pings by how much new map the swath has seen. What
it still misses (docs/results.md, "What the map error scale compensates") is evidence counted
again between pings: the filter's log-likelihood of a track is a *composite* likelihood, a sum
of ping terms that are not independent. For such a sum the curvature ``H = E[−∇²ℓ]`` (what the
filter believes it learns) and the variance of the score ``J = E[∇ℓ ∇ℓᵀ]`` (what it learns) differ,
and the asymptotic covariance of its estimate is the sandwich ``H⁻¹ J H⁻¹`` (Godambe), not
``H⁻¹``. Dividing the log-likelihood by ``K = tr J / tr H`` makes the filter's covariance match the
sandwich in the mean over directions (the magnitude adjustment of composite likelihoods).

:func:`sandwich_error_scale` measures that ratio on tracks whose poses are known: the track's
score ``G`` and curvature ``H`` are summed over its pings at the recorded poses (central finite
differences in the map-frame x and y, at ``step_m``), and ``J`` is the second moment of ``G`` over
tracks (the raw one: at a biased map the score's mean is part of the error the filter must not
trust). No filter is run. It is a *local* diagnostic: the Gaussian picture around the true pose,
not the particle cloud's global behaviour over look-alike seabed. docs/results.md ("The sandwich
ratio") measures it on simulated transects at their true poses (4 of 6 tuned K within 2.5×) and on
a survey's own held-out lines at their dead-reckoned poses, where 3–8 lines per map and a
curvature often of either sign make it too noisy to set K from.

The filter applies ``K`` as the *map error scale* (``maps.calibration.with_error_scale``: the
map's calibrated error ×K, the sonar's white noise unchanged), not as a divisor of the
log-likelihood: a larger map error also raises the correlated share of the residual, and with it
the along-track tempering, so ``K × K̂`` measured at scale ``K`` is not constant (the default
seabed's DI maps: 4.6 at K = 1, 9.5 at K = 16). Measure at the scale the filter flies with:
``K̂ ≈ 1`` there means the filter counts its evidence once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.measurement_model import MeasurementModel
from auvgp_env.sim.npz_archive import jsonable

__all__ = ["SandwichScale", "pool_sandwich", "sandwich_error_scale"]

DEFAULT_STEP_M = 2.0  # finite-difference step (m): below the map's correlation length, above its raster cell


@dataclass(frozen=True)
class SandwichScale:
    """The composite-likelihood sandwich of a set of tracks (module docstring).

    Attributes:
        scale: ``K̂ = tr J / tr H``, the map error scale that matches the filter's covariance to the
            sandwich in the mean over x and y (1: the likelihood counts its evidence once); NaN when
            ``tr H <= 0`` (the poses are not at a peak of the log-likelihood: a seabed with many
            look-alike places, or a map biased against the poses).
        between_ping_scale: ``tr J / tr P`` with ``P`` the mean over tracks of ``Σ_t g_t g_tᵀ``, the
            ping scores' own outer products: 1 + twice the summed correlations of the (tempered)
            ping scores along a track, the evidence that consecutive pings share. Always defined,
            and not disturbed by the curvature's sign.
        within_ping_scale: ``tr P / tr H``, each ping's score variance against its curvature. It
            holds the along-track tempering α too (a ping tempered by α has score variance ∝ α²
            and curvature ∝ α), so neither factor alone is the correction, only their product:
            ``scale = between × within``. NaN with ``scale``.
        direction_scales: the eigenvalues of ``H⁻¹ J``, ascending: the ratio along the least and the
            most informed directions (the spread says how far one scalar K is from the whole
            correction).
        variability: ``J`` ``(2, 2)``, the mean over tracks of ``G Gᵀ`` (nats²/m²).
        sensitivity: ``H`` ``(2, 2)``, the mean over tracks of the summed curvature (nats/m²).
        ping_variability: ``P`` ``(2, 2)``, the mean over tracks of ``Σ_t g_t g_tᵀ`` (nats²/m²).
        mean_score: ``(2,)`` the mean track score (nats/m): far from 0 relative to ``sqrt(diag J)``,
            the map is biased against these poses.
        n_tracks: tracks with at least one scored ping.
        n_pings: pings scored.
        n_skipped_pings: pings left out: no valid beam, or a non-finite log-likelihood at a
            stencil pose (off the map).
        step_m: the finite-difference step (m).
    """

    scale: float
    between_ping_scale: float
    within_ping_scale: float
    direction_scales: tuple[float, float]
    variability: NDArray[np.float64]
    sensitivity: NDArray[np.float64]
    ping_variability: NDArray[np.float64]
    mean_score: NDArray[np.float64]
    n_tracks: int
    n_pings: int
    n_skipped_pings: int
    step_m: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready copy (lists for the arrays and the direction pair)."""
        out: dict[str, Any] = jsonable(asdict(self))
        return out


def _stencil(step: float) -> NDArray[np.float64]:
    """The 7 x, y offsets (m) of the central differences: 0, ±x, ±y, ±(x + y)."""
    h = step
    return np.array([[0, 0], [h, 0], [-h, 0], [0, h], [0, -h], [h, h], [-h, -h]], dtype=np.float64)


def _checked(poses: ArrayLike, beams: ArrayLike, valid: ArrayLike | None, track: ArrayLike,
             step_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.int64]]:
    """The inputs as arrays; ValueError naming the problem on a bad shape, pose, track or step."""
    p = np.asarray(poses, dtype=np.float64)
    b = np.asarray(beams, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 6 or p.shape[0] == 0:
        raise ValueError(f"poses must be (T, 6) map-frame poses with T >= 1, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("poses hold NaN or inf; drop those pings (the scale needs a pose for every ping)")
    if b.ndim != 3 or b.shape[0] != p.shape[0] or b.shape[2] != 3:
        raise ValueError(f"beams must be (T, B, 3) sensor-frame points for the T = {p.shape[0]} poses, "
                         f"got shape {b.shape}")
    v = np.asarray(np.isfinite(b).all(axis=2) if valid is None else valid, dtype=np.bool_)
    if v.shape != b.shape[:2]:
        raise ValueError(f"valid must be (T, B) = {b.shape[:2]}, got shape {v.shape}")
    t = np.asarray(track)
    if t.shape != (p.shape[0],) or not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"track must be (T,) = ({p.shape[0]},) integer track ids, got shape {t.shape} "
                         f"dtype {t.dtype}")
    if not (math.isfinite(step_m) and step_m > 0):
        raise ValueError(f"step_m must be a positive distance (m), got {step_m}")
    return p, b, v, t.astype(np.int64)


def sandwich_error_scale(model: MeasurementModel, poses: ArrayLike, beams: ArrayLike, valid: ArrayLike | None,
                         track: ArrayLike, step_m: float = DEFAULT_STEP_M) -> SandwichScale:
    """The sandwich ratio ``K̂ = tr J / tr H`` of ``model``'s log-likelihood on tracks at known poses.

    Args:
        model: the filter's measurement model, on the map at the error scale to be checked (K̂ ≈ 1
            there: the evidence is counted once). Its ``reset_track`` is called at every track's
            start and its ``set_reference_pose`` with every ping's pose, as the filter would, so its
            along-track tempering is part of what is measured.
        poses: ``(T, 6)`` map-frame poses of the pings (m, rad): the survey's held-out lines at
            their dead-reckoned poses, or transects at their true poses.
        beams: ``(T, B, 3)`` beam end points in the sensor frame (m), NaN where no return.
        valid: ``(T, B)`` beam mask (None: every finite beam).
        track: ``(T,)`` integer track id of every ping; a track's pings are taken in index order,
            the tracks in the order of their first ping. At least 2 tracks, each longer than the
            map's error correlation length for the second moment to mean what the filter sees.
        step_m: finite-difference step in x and y (m).

    Returns:
        :class:`SandwichScale`. ValueError on bad inputs, fewer than 2 tracks with a scored ping,
        or scores that are all 0 (the pings carry no position information at these poses: a flat
        seabed), each message naming what to change.
    """
    h = float(step_m)
    p, b, v, t = _checked(poses, beams, valid, track, h)
    sten = _stencil(h)
    ids, first = np.unique(t, return_index=True)
    reset = getattr(model, "reset_track", None)
    set_ref = getattr(model, "set_reference_pose", None)
    scores: list[NDArray[np.float64]] = []
    curvs: list[NDArray[np.float64]] = []
    opgs: list[NDArray[np.float64]] = []
    n_pings = n_skipped = 0
    for tid in ids[np.argsort(first)]:
        if callable(reset):
            reset()
        g = np.zeros(2)
        hh = np.zeros((2, 2))
        opg = np.zeros((2, 2))
        used = 0
        # A loop over pings, not particles or beams: the tempering carries state from one ping to the next.
        for i in np.flatnonzero(t == tid):
            if not v[i].any():
                n_skipped += 1
                continue
            if callable(set_ref):
                set_ref(p[i])
            cloud = np.repeat(p[i][None], len(sten), axis=0)
            cloud[:, :2] += sten
            ll = np.asarray(model.log_likelihood(cloud, b[i], v[i]).loglik, dtype=np.float64)
            if ll.shape != (len(sten),) or not np.all(np.isfinite(ll)):
                n_skipped += 1
                continue
            l0, lxp, lxm, lyp, lym, lpp, lmm = ll
            gt = np.array([(lxp - lxm) / (2 * h), (lyp - lym) / (2 * h)])
            g += gt
            opg += np.outer(gt, gt)
            hxx = (lxp - 2 * l0 + lxm) / h ** 2
            hyy = (lyp - 2 * l0 + lym) / h ** 2
            hxy = (lpp - lxp - lyp + 2 * l0 - lxm - lym + lmm) / (2 * h ** 2)
            hh -= np.array([[hxx, hxy], [hxy, hyy]])
            used += 1
        if used:
            scores.append(g)
            curvs.append(hh)
            opgs.append(opg)
            n_pings += used
    if len(scores) < 2:
        raise ValueError(f"the sandwich needs >= 2 tracks with a scored ping, got {len(scores)} "
                         f"({n_skipped} pings skipped: no valid beam or off the map); pass more held-out lines")
    G = np.array(scores)
    return _from_moments(G.T @ G / len(G), np.mean(curvs, axis=0), np.mean(opgs, axis=0), G.mean(axis=0), len(G),
                         n_pings, n_skipped, h)


def _from_moments(J: NDArray[np.float64], H: NDArray[np.float64], P: NDArray[np.float64],
                  mean_score: NDArray[np.float64], n_tracks: int, n_pings: int, n_skipped: int,
                  step_m: float) -> SandwichScale:
    """The ratios of the moments ``J``, ``H``, ``P`` (:class:`SandwichScale`); ValueError when ``tr P = 0``."""
    tr_p, tr_h = float(np.trace(P)), float(np.trace(H))
    if not (math.isfinite(tr_p) and tr_p > 0):
        raise ValueError("every ping's score is 0 at these poses: the pings carry no position information (a flat "
                         "seabed); keep the map error scale at 1")
    between = float(np.trace(J)) / tr_p
    within = tr_p / tr_h if (math.isfinite(tr_h) and tr_h > 0) else math.nan
    try:
        ev = np.sort(np.linalg.eigvals(np.linalg.solve(H, J)).real)
        dirs = (float(ev[0]), float(ev[1]))
    except np.linalg.LinAlgError:  # H singular: the information lies along one direction only
        dirs = (math.nan, math.nan)
    return SandwichScale(between * within, between, within, dirs, J, H, P, mean_score, n_tracks, n_pings, n_skipped,
                         step_m)


def pool_sandwich(parts: Sequence[SandwichScale]) -> SandwichScale:
    """One :class:`SandwichScale` over the tracks of several (e.g. the held-out lines of several maps of
    one kind): the moments averaged with the tracks as weights, then the ratios taken. ValueError
    when ``parts`` is empty or their finite-difference steps differ."""
    if not parts:
        raise ValueError("pool_sandwich needs at least one SandwichScale")
    if len({p.step_m for p in parts}) > 1:
        raise ValueError(f"the parts were measured with different steps {sorted({p.step_m for p in parts})} m; "
                         "pool only like with like")
    w = np.array([p.n_tracks for p in parts], dtype=np.float64)
    w = w / w.sum()

    def avg(name: str) -> NDArray[np.float64]:
        return np.asarray(sum(wi * getattr(p, name) for wi, p in zip(w, parts)), dtype=np.float64)

    return _from_moments(avg("variability"), avg("sensitivity"), avg("ping_variability"), avg("mean_score"),
                         sum(p.n_tracks for p in parts), sum(p.n_pings for p in parts),
                         sum(p.n_skipped_pings for p in parts), parts[0].step_m)
