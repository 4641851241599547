"""Compiled kernels of :mod:`agents.batched_particle_filter` (numba, the optional ``fast`` extra).

At E = 64 environments × 100 particles × 32 beams one filter step touches 204,800 beam points.
In numpy every elementwise operation is one pass over them (about 0.1–0.2 ms each), and the
georeferencing, the bilinear raster look-up and the likelihood take some eighty passes: ~20 ms,
as slow as the E single filters. These kernels do the same arithmetic in one pass per
particle, in the order the numpy code does it, so the rows still agree with the single filter to
rounding (the tests compare them).

* :func:`propagate` — ``auvgp_env.sim.dead_reckoning.propagate_poses`` of ``(R, J, 6)`` poses,
  one odometry step per row (before the process noise);
* :func:`raster_ping` — per particle, the georeferenced beams looked up on a
  :class:`maps.raster.RasterPredictor`'s grids (its ``predict`` formula, calibration and prior
  outside the grid included), and the ping's sums: the joint-Gaussian quadratic form of the
  correlated likelihood (or the paper's independent-beam log-density), the gate statistic and
  the moments the filter's innovation statistics need.

``HAVE_NUMBA`` is False without numba; the batched filter then runs its numpy path (the same results to rounding, ~1e-14: numba's libm exp/log
and reassociated sums are not numpy's, see docs/architecture.md "What is bit-identical").
"""

from __future__ import annotations

import importlib
import math
import weakref
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["HAVE_NUMBA", "propagate", "raster_ping", "weighted_moments"]

numba: Any
try:  # an optional extra: pip install "auvgp-env[fast]"
    numba = importlib.import_module("numba")
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - the numpy path is tested by forcing it
    numba = None
    HAVE_NUMBA = False

_LOG_2PI = float(np.log(2.0 * np.pi))


def _jit(fn: Any) -> Any:
    # cache=True keeps the compiled code next to the module, so a new process does not recompile.
    return numba.njit(cache=True, nogil=True)(fn) if HAVE_NUMBA else fn


def _jit_reassoc(fn: Any) -> Any:
    # Reassociation and contraction only (no NaN/inf assumptions): lets the compiler vectorise a
    # dot product's sum; for finite inputs the result moves by a few ulps.
    return numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})(fn) if HAVE_NUMBA else fn


@_jit_reassoc
def _whitened_norm2(rr: NDArray[np.float64], invT: NDArray[np.float64], xv: NDArray[np.float64]) -> float:
    """``|rr (L⁻¹)ᵀ|²`` for one particle: ``invT`` ``(n, n)`` upper triangular (pragma: compiled)."""
    n = rr.shape[0]
    for a in range(n):
        xv[a] = 0.0
    for b in range(n):
        ub = rr[b]
        for a in range(b, n):
            xv[a] += ub * invT[b, a]
    xx = 0.0
    for a in range(n):
        xx += xv[a] * xv[a]
    return xx


@_jit
def _rotation(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:  # pragma: no cover - compiled
    """``geometry.rotation_matrix`` of one pose, row-major, the same products in the same order."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr)


@_jit
def _propagate(P: NDArray[np.float64], Ek: NDArray[np.float64], vdt: NDArray[np.float64],
               out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    R_, J = P.shape[0], P.shape[1]
    for r in range(R_):
        for j in range(J):
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = _rotation(P[r, j, 3], P[r, j, 4], P[r, j, 5])
            v0, v1, v2 = vdt[r, 0], vdt[r, 1], vdt[r, 2]
            out[r, j, 0] = P[r, j, 0] + (m00 * v0 + m01 * v1 + m02 * v2)
            out[r, j, 1] = P[r, j, 1] + (m10 * v0 + m11 * v1 + m12 * v2)
            out[r, j, 2] = P[r, j, 2] + (m20 * v0 + m21 * v1 + m22 * v2)
            e = Ek[r]
            n00 = m00 * e[0, 0] + m01 * e[1, 0] + m02 * e[2, 0]
            n01 = m00 * e[0, 1] + m01 * e[1, 1] + m02 * e[2, 1]
            n10 = m10 * e[0, 0] + m11 * e[1, 0] + m12 * e[2, 0]
            n11 = m10 * e[0, 1] + m11 * e[1, 1] + m12 * e[2, 1]
            n20 = m20 * e[0, 0] + m21 * e[1, 0] + m22 * e[2, 0]
            n21 = m20 * e[0, 1] + m21 * e[1, 1] + m22 * e[2, 1]
            n22 = m20 * e[0, 2] + m21 * e[1, 2] + m22 * e[2, 2]
            c = min(max(-n20, -1.0), 1.0)
            p_new = math.asin(c)
            r_new = math.atan2(n21, n22)
            y_new = math.atan2(n10, n00)
            if abs(n20) > 1.0 - 1e-12:  # gimbal lock: all of it in yaw (geometry.rpy_from_matrix)
                y_new = math.atan2(-n01, n11)
                r_new = 0.0
            out[r, j, 3] = r_new
            out[r, j, 4] = p_new
            out[r, j, 5] = (y_new + math.pi) % (2.0 * math.pi) - math.pi


def propagate(P: NDArray[np.float64], Ek: NDArray[np.float64], vdt: NDArray[np.float64]) -> NDArray[np.float64]:
    """``propagate_poses`` of ``P`` ``(R, J, 6)`` by the per-row rotation increment ``Ek = so3_exp(ω dt)``
    ``(R, 3, 3)`` and translation ``vdt = v dt`` ``(R, 3)`` (m, body frame); yaw wrapped."""
    out = np.empty_like(P)
    _propagate(np.ascontiguousarray(P), np.ascontiguousarray(Ek), np.ascontiguousarray(vdt), out)
    return out


@_jit
def _raster_ping(P: NDArray[np.float64], body: NDArray[np.float64], grid: NDArray[np.float64],
                 cells: NDArray[np.float64], ext: NDArray[np.float64],
                 sd: NDArray[np.float64], invT: NDArray[np.float64], s2_add: NDArray[np.float64],
                 correlated: bool, out: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    x0g, y0g, inv_res, nxf, nyf = grid[0], grid[1], grid[2], grid[3], grid[4]
    prior_mean, prior_var, vscale, vadd, cal_on = grid[5], grid[6], grid[7], grid[8], grid[9]
    noise_add = grid[10]
    nx, ny = int(nxf), int(nyf)
    hx, hy = nxf - 1.0, nyf - 1.0
    e0, e1, e2, e3 = ext[0], ext[1], ext[2], ext[3]
    R_, J, n = P.shape[0], P.shape[1], body.shape[1]
    rr = np.empty(n)
    xv = np.empty(n)
    for r in range(R_):
        add = s2_add[r]
        for j in range(J):
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = _rotation(P[r, j, 3], P[r, j, 4], P[r, j, 5])
            px, py, pz = P[r, j, 0], P[r, j, 1], P[r, j, 2]
            off = 0.0
            s_r = 0.0
            s_rr = 0.0
            s_var = 0.0
            s_q = 0.0
            s_log = 0.0
            s_s2 = 0.0
            for b in range(n):
                bx, by, bz = body[r, b, 0], body[r, b, 1], body[r, b, 2]
                x = bx * m00 + by * m01 + bz * m02 + px
                y = bx * m10 + by * m11 + bz * m12 + py
                z = bx * m20 + by * m21 + bz * m22 + pz
                fx = (x - x0g) * inv_res
                fy = (y - y0g) * inv_res
                if fx >= 0 and fx <= hx and fy >= 0 and fy <= hy:  # the common case first (NaN is False)
                    i = min(int(fx), nx - 2)
                    jj = min(int(fy), ny - 2)
                    tx = fx - i
                    ty = fy - jj
                    k = jj * (nx - 1) + i  # the cell's 4 means and 4 variances: one cache line
                    w00 = (1 - tx) * (1 - ty)
                    w10 = tx * (1 - ty)
                    w01 = (1 - tx) * ty
                    w11 = tx * ty
                    mu = w00 * cells[k, 0] + w10 * cells[k, 1] + w01 * cells[k, 2] + w11 * cells[k, 3]
                    var = w00 * cells[k, 4] + w10 * cells[k, 5] + w01 * cells[k, 6] + w11 * cells[k, 7]
                    if x < e0 or x > e1 or y < e2 or y > e3:
                        off += 1.0
                else:  # outside the grid: its prior, or NaN for a non-finite point (counted off the map)
                    if math.isfinite(x) and math.isfinite(y):
                        mu, var = prior_mean, prior_var
                    else:
                        mu, var = math.nan, math.nan
                    if not math.isfinite(mu) or x < e0 or x > e1 or y < e2 or y > e3:
                        off += 1.0
                if cal_on != 0.0:
                    var = vscale * var + vadd
                var = var + noise_add
                var = max(var, 0.0)
                res_b = z - mu
                s2 = var + add
                rr[b] = res_b / sd[r, b] if correlated else res_b
                s_r += res_b
                s_rr += res_b * res_b
                s_var += var
                s_s2 += s2
                s_q += res_b * (res_b / s2) if correlated else res_b * res_b / s2
                if not correlated:
                    s_log += math.log(s2)
            # Σ r and Σ s² are finite exactly when every term is: an inf or NaN term propagates (a
            # test per beam would cost a third of the loop). Only an overflow of finite terms would
            # also flag, and the row then goes to its own filter, which decides.
            nonfinite = 0.0 if (math.isfinite(s_r) and math.isfinite(s_s2)) else 1.0
            if correlated:
                # x = u (L⁻¹)ᵀ; (L⁻¹)ᵀ is upper triangular, so row b adds to x[b:] only (the skipped
                # terms are exact zeros). A non-finite row is delegated, so its value is never used.
                xx = _whitened_norm2(rr, invT[r], xv) if nonfinite == 0.0 else math.nan
                out[r, j, 0] = xx
            else:
                out[r, j, 0] = s_q + s_log
            out[r, j, 1] = s_q
            out[r, j, 2] = s_r
            out[r, j, 3] = s_rr
            out[r, j, 4] = s_var
            out[r, j, 5] = off / n  # exact: a count over n, as numpy's mean
            out[r, j, 6] = nonfinite


_CELLS: weakref.WeakKeyDictionary[Any, tuple[int, NDArray[np.float64]]] = weakref.WeakKeyDictionary()


def _cell_table(predictor: Any) -> NDArray[np.float64]:
    """``(ny-1)·(nx-1) × 8`` table of each raster cell's corner means and variances, ``[m00, m10, m01,
    m11, v00, v10, v01, v11]`` (x then y neighbours): one 64-byte row per look-up instead of four
    scattered reads in two grids. Built once per predictor (kept while it lives)."""
    key = id(predictor._m)
    hit = _CELLS.get(predictor)
    if hit is not None and hit[0] == key:
        return hit[1]
    ny, nx = predictor.y.size, predictor.x.size
    m = predictor._m.reshape(ny, nx)
    v = predictor._v.reshape(ny, nx)
    t = np.stack([m[:-1, :-1], m[:-1, 1:], m[1:, :-1], m[1:, 1:], v[:-1, :-1], v[:-1, 1:], v[1:, :-1], v[1:, 1:]],
                 axis=-1).reshape(-1, 8)
    t = np.ascontiguousarray(t)
    _CELLS[predictor] = (key, t)
    return t


def raster_ping(P: NDArray[np.float64], body: NDArray[np.float64], predictor: Any, extent: NDArray[np.float64],
                sd: NDArray[np.float64], inv_T: NDArray[np.float64], s2_add: NDArray[np.float64],
                correlated: bool, include_noise: bool = False) -> NDArray[np.float64]:
    """Per-particle sums of one ping on a raster map: ``(R, J, 7)`` with, over the n beams,
    ``[quadratic form (correlated: |L⁻¹ D⁻¹ r|²; paper: Σ r²/s² + Σ log s²), Σ r²/s², Σ r, Σ r², Σ var,
    off-map fraction, any non-finite]``.

    ``P`` ``(R, J, 6)`` particles; ``body`` ``(R, n, 3)`` beams in the body frame (m); ``extent`` the
    measurement model's ``(xmin, xmax, ymin, ymax)``; ``sd`` ``(R, n)`` and ``inv_T`` ``(R, n, n)`` the
    correlated likelihood's reference whitening (unused for the paper's); ``s2_add`` ``(R,)`` what is
    added to the map variance to give the beam's total variance s² (m²); ``include_noise`` adds the
    map's noise to its variance (``predict(include_noise=True)``).
    """
    cal = predictor.calibration
    grid = np.array([predictor.x[0], predictor.y[0], 1.0 / predictor.resolution_m, predictor.x.size, predictor.y.size,
                     predictor.prior_mean, predictor.prior_variance, cal.variance_scale, cal.model_error_var_m2,
                     0.0 if cal.is_identity else 1.0, predictor.noise if include_noise else 0.0], dtype=np.float64)
    R_, J = P.shape[:2]
    out = np.empty((R_, J, 7))
    _raster_ping(np.ascontiguousarray(P), np.ascontiguousarray(body), grid, _cell_table(predictor),
                 np.asarray(extent, dtype=np.float64), np.ascontiguousarray(sd), np.ascontiguousarray(inv_T),
                 np.ascontiguousarray(s2_add, dtype=np.float64), bool(correlated), out)
    return out


@_jit
def _moments(P: NDArray[np.float64], LW: NDArray[np.float64], mean: NDArray[np.float64],
             cov: NDArray[np.float64]) -> None:  # pragma: no cover - compiled
    R_, J = P.shape[0], P.shape[1]
    w = np.empty(J)
    d = np.empty(6)
    for r in range(R_):
        tot = 0.0
        for j in range(J):
            w[j] = math.exp(LW[r, j])
            tot += w[j]
        for j in range(J):
            w[j] = w[j] / tot
        m = np.zeros(6)
        s = np.zeros(3)
        c = np.zeros(3)
        for j in range(J):
            for a in range(3):
                m[a] += w[j] * P[r, j, a]
            for a in range(3):
                s[a] += w[j] * math.sin(P[r, j, 3 + a])
                c[a] += w[j] * math.cos(P[r, j, 3 + a])
        for a in range(3):
            m[3 + a] = math.atan2(s[a], c[a])
        for a in range(6):
            mean[r, a] = m[a]
        for a in range(6):
            for b in range(6):
                cov[r, a, b] = 0.0
        for j in range(J):
            for a in range(6):
                d[a] = P[r, j, a] - m[a]
            for a in range(3, 6):
                d[a] = (d[a] + math.pi) % (2.0 * math.pi) - math.pi
            for a in range(6):
                for b in range(6):
                    cov[r, a, b] += w[j] * d[a] * d[b]


def weighted_moments(P: NDArray[np.float64], LW: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted mean ``(R, 6)`` (circular for the angles) and covariance ``(R, 6, 6)`` (angle
    deviations wrapped) of ``(R, J, 6)`` poses with log-weights ``(R, J)``, in one pass per row."""
    R_ = P.shape[0]
    mean, cov = np.empty((R_, 6)), np.empty((R_, 6, 6))
    _moments(np.ascontiguousarray(P), np.ascontiguousarray(LW), mean, cov)
    return mean, cov
