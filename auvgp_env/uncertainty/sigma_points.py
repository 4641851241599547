"""Sigma-point (unscented) propagation of pose and sonar noise to every beam (paper Sec. III-C).

For every ping ``t`` with DR pose ``r_t`` (covariance ``W_t`` of the left SE(3) perturbation
``xi = [rho; phi]``, from :func:`auvgp_env.uncertainty.ekf.ekf_dr_covariance`) and every beam ``i`` with
seabed patch ``e_i`` (the beam end point in the vehicle/base frame, homogeneous, covariance
``Omega_i`` from :func:`beam_noise_covariance`), the unscented (sigma-point) transform of the
paper is applied exactly as stated there::

    Xi_t = blockdiag(W_t, Omega_i)  (9x9),  L = 9,  C C^T = chol(Xi_t)
    lambda_0 = 0,  lambda_{l} = +sqrt(L + kappa) col_l C,  lambda_{l+L} = -sqrt(L + kappa) col_l C
    [xi_l; zeta_l] = lambda_l,  r_l = exp(xi_l^) r_t,  e_l = e_i + D zeta_l,  D = [I_3; 0^T]
    p_l = h(r_l, e_l) = T(r_l) e_l
    p_mean = (kappa p_0 + 1/2 sum_{l=1}^{2L} p_l) / (L + kappa)
    Sigma  = (kappa (p_0 - p_mean)(.)^T + 1/2 sum_{l=1}^{2L} (p_l - p_mean)(.)^T) / (L + kappa)

With the paper's ``kappa = 0`` the central weight is zero, so ``p_0`` drops out of both sums and
each of the ``2L = 18`` other points has weight ``1/18``; no sigma point ``p_0`` is evaluated then
(the georeferenced beam ``T(r_t) e_i`` is still computed once, as the DR point of the DI dataset
and as the origin the sigma points are measured from).

Numerics: every sigma point is evaluated as its offset from ``p_0``,
``p_l - p_0 = (exp(xi_l^) - I) T(r_t)(e_i + D zeta_l) + R_t zeta_l``, with ``exp(xi^) - I``
from :func:`auvgp_env.sim.se3.se3_exp_parts`, so kilometre-scale map coordinates never cancel and a
zero ``Xi`` gives exactly zero covariance and exactly ``p_mean = p_0``.

Two implementations of the same formulas:

* ``method="fast"`` (default): the Cholesky factor of ``blockdiag(W, Omega)`` is
  ``blockdiag(chol W, chol Omega)``, so the 12 pose sigma points are the same 12 transforms for
  all beams of a ping (applied to all ``B`` beams at once) and the 6 patch sigma points use the
  mean pose.
* ``method="generic"``: the full ``9x9`` ``Xi`` per beam (any user-supplied cross-covariance
  between pose and patch), 18 sigma points per beam; used when ``Xi`` is given.

Both are batched over all beams of a chunk of pings (memory bounded by ``chunk_beams``); the only
Python loop is over chunks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.geometry import georeference, rotation_matrix
from auvgp_env.sim.se3 import se3_exp_parts
from auvgp_env.uncertainty.cholesky import cholesky3_cf, robust_cholesky
from auvgp_env.uncertainty.inputs import UncertainInputs, sigma_xy

__all__ = [
    "L_SIGMA",
    "DEFAULT_ANGULAR_STD_DEG",
    "DEFAULT_CHUNK_BEAMS",
    "sigma_weights",
    "beam_noise_covariance",
    "propagate_beams",
    "monte_carlo_moments",
]

L_SIGMA = 9  # dimension of [xi (6); zeta (3)]
DEFAULT_ANGULAR_STD_DEG = 0.1  # across-beam pointing error (deg): beam steering / beam width
DEFAULT_CHUNK_BEAMS = 4096  # beams per chunk: temporaries (~1 kB/beam) stay in the CPU caches


# ---------------------------------------------------------------------------------------------- pieces
def sigma_weights(kappa: float = 0.0, L: int = L_SIGMA) -> tuple[float, float]:
    """Weights ``(w_0, w_l)`` of the central and of each of the ``2L`` other sigma points.

    ``w_0 = kappa / (L + kappa)`` and ``w_l = 1 / (2 (L + kappa))``; they sum to one. ``kappa`` must
    be ``>= 0`` (a negative central weight can make ``Sigma`` indefinite).
    """
    kappa = float(kappa)
    if not np.isfinite(kappa) or kappa < 0:
        raise ValueError(f"kappa must be a finite number >= 0 (the paper uses 0), got {kappa}")
    return kappa / (L + kappa), 0.5 / (L + kappa)


def beam_noise_covariance(
    beams_sensor: ArrayLike,
    mount_rpy: ArrayLike = (0.0, 0.0, 0.0),
    range_std: float = 0.05,
    angular_std: float = float(np.deg2rad(DEFAULT_ANGULAR_STD_DEG)),
) -> NDArray[np.float64]:
    """Beam end-point noise ``Omega`` ``(..., 3, 3)`` (m^2) in the base (body) frame.

    ``Omega = range_std^2 u u^T + (angular_std * range)^2 (I - u u^T)`` with ``u`` the unit beam
    direction in the base frame (sensor direction rotated by the mounting) and ``range`` the
    distance from the sensor (m): the range noise along the beam plus an isotropic pointing error
    ``angular_std`` (rad) across it, so ``Omega`` is full rank whenever both stds are positive.
    NaN beams give NaN ``Omega``.
    """
    b = np.asarray(beams_sensor, dtype=np.float64)
    if b.shape[-1] != 3:
        raise ValueError(f"beams_sensor must have last dimension 3 (x, y, z in m), got shape {b.shape}")
    range_std, angular_std = float(range_std), float(angular_std)
    if not (np.isfinite(range_std) and range_std >= 0 and np.isfinite(angular_std) and angular_std >= 0):
        raise ValueError(f"range_std (m) and angular_std (rad) must be finite and >= 0, got {range_std}, {angular_std}")
    return np.moveaxis(_beam_noise_cf(b, mount_rpy, range_std, angular_std), (0, 1), (-2, -1))


def _beam_noise_cf(b: NDArray[np.float64], mount_rpy: ArrayLike, range_std: float, angular_std: float) -> NDArray[np.float64]:
    """:func:`beam_noise_covariance` in components-first layout ``(3, 3, ...)`` (contiguous per entry)."""
    R_m = rotation_matrix(*np.asarray(mount_rpy, dtype=np.float64))
    u = [R_m[i, 0] * b[..., 0] + R_m[i, 1] * b[..., 1] + R_m[i, 2] * b[..., 2] for i in range(3)]
    rng2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    inv = 1.0 / np.where(rng2 > 0, rng2, 1.0)
    across = angular_std**2 * rng2  # (angular_std * range)^2
    # Omega = range_std^2 u u^T + across (I - u u^T) with unit u: (range_std^2 - across) u u^T / |u|^2 + across I
    coef = (range_std**2 - across) * inv
    Om = np.empty((3, 3) + b.shape[:-1])
    for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
        Om[i, j] = coef * u[i] * u[j] + (across if i == j else 0.0)
        Om[j, i] = Om[i, j]
    return Om


# ---------------------------------------------------------------------------------------------- core
def _check_arrays(poses, W, beams_sensor, valid, Xi, gt_poses):
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 6:
        raise ValueError(f"poses must have shape (T, 6) [x, y, z, roll, pitch, yaw], got {poses.shape}")
    T = poses.shape[0]
    beams = np.asarray(beams_sensor, dtype=np.float64)
    if beams.ndim != 3 or beams.shape[0] != T or beams.shape[2] != 3:
        raise ValueError(f"beams_sensor must have shape (T, B, 3) with T={T} like poses, got {beams.shape}")
    B = beams.shape[1]
    if valid is None:
        valid = np.ones((T, B), dtype=bool)
    valid = np.asarray(valid)
    if valid.shape != (T, B):
        raise ValueError(f"valid must have shape (T, B) = ({T}, {B}) like beams_sensor, got {valid.shape}")
    if W is not None:
        W = np.asarray(W, dtype=np.float64)
        if W.shape != (T, 6, 6):
            raise ValueError(f"W must have shape (T, 6, 6) = ({T}, 6, 6), one pose covariance per ping, got {W.shape}")
    if Xi is not None:
        Xi = np.asarray(Xi, dtype=np.float64)
        if Xi.shape not in ((T, 9, 9), (T, B, 9, 9)):
            raise ValueError(f"Xi must have shape (T, 9, 9) or (T, B, 9, 9) with T={T}, B={B}, got {Xi.shape}")
    if W is None and Xi is None:
        raise ValueError("give the pose covariance W (T, 6, 6) or the full sigma-point covariance Xi")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain NaN or inf")
    if gt_poses is not None:
        gt_poses = np.asarray(gt_poses, dtype=np.float64)
        if gt_poses.shape != poses.shape:
            raise ValueError(f"gt_poses must have shape {poses.shape} like poses, got {gt_poses.shape}")
    return poses, W, beams, valid.astype(bool), Xi, gt_poses


def _omega_array(Omega, beams):
    """User-supplied ``Omega`` as ``(T, B, 3, 3)`` (a broadcast view when constant)."""
    T, B = beams.shape[:2]
    Om = np.asarray(Omega, dtype=np.float64)
    if Om.shape not in ((3, 3), (T, B, 3, 3)):
        raise ValueError(f"Omega must have shape (3, 3) or (T, B, 3, 3) = ({T}, {B}, 3, 3), got {Om.shape}")
    return np.broadcast_to(Om, (T, B, 3, 3))


# The 6 unique entries of a symmetric 3x3 matrix, in the order of the packed "c6" arrays.
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _weighted_moments(D: NDArray[np.float64], w: float, axis_l: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean offset ``mu = w sum_l D_l`` and ``Sigma = w sum_l D_l D_l^T - mu mu^T`` (exact for ``w_0 >= 0``).

    ``D`` holds the offsets ``p_l - p_0`` of the ``2L`` non-central points (``p_0`` has offset 0,
    so its weight drops out of ``mu``; ``sum_l w_l (D_l - mu)(.)^T + w_0 mu mu^T`` reduces to the
    expression above because the weights sum to one). Coordinate axis is ``axis_l + 1``.
    """
    mu = w * D.sum(axis=axis_l)
    comps = []
    for i, j in _PAIRS:
        Di = np.take(D, i, axis=axis_l + 1)
        Dj = np.take(D, j, axis=axis_l + 1)
        mi = np.take(mu, i, axis=axis_l)
        mj = np.take(mu, j, axis=axis_l)
        comps.append(w * (Di * Dj).sum(axis=axis_l) - mi * mj)
    return mu, np.stack(comps, axis=-1)


# c6 holds (xx, xy, xz, yy, yz, zz); this gathers it into full symmetric 3x3 matrices in one pass.
_SYM_INDEX = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def _unpack_sym(c6: NDArray[np.float64]) -> NDArray[np.float64]:
    return c6[..., _SYM_INDEX].reshape(c6.shape[:-1] + (3, 3))


def _fast_chunk(CW_c, p0_c, R_c, COm_c, s, w):
    """Sigma-point moments for a chunk of pings with block-diagonal ``Xi``.

    Shapes: ``CW_c (Tc, 6, 6)``, ``p0_c (Tc, B, 3)``, ``R_c (Tc, 3, 3)``, ``COm_c (3, 3, Tc, B)``
    (components first, so every product below runs over contiguous beams).
    Returns the mean offset ``(Tc, B, 3)`` and the 6 unique covariance entries ``(Tc, B, 6)``.
    """
    Tc, B = p0_c.shape[:2]
    # 12 pose sigma points per ping, shared by all its beams: xi = +-s col_l(chol W), zeta = 0.
    cols = s * np.swapaxes(CW_c, -1, -2)  # (Tc, 6, 6): row l = s col_l
    xi = np.concatenate([cols, -cols], axis=1)  # (Tc, 12, 6)
    CmI, Jrho = se3_exp_parts(xi)  # (Tc, 12, 3, 3), (Tc, 12, 3)
    # p_l - p_0 = (exp(xi_l^) - I) T_bar e = (C_l - I) p_0 + J_l rho_l: one (36 x 4) @ (4 x B) per ping.
    M = np.concatenate([CmI, Jrho[..., None]], axis=-1).reshape(Tc, 36, 4)
    q = np.empty((Tc, 4, B))
    q[:, :3] = np.swapaxes(p0_c, 1, 2)
    q[:, 3] = 1.0
    D = (M @ q).reshape(Tc, 12, 3, B)
    # 6 patch sigma points with the mean pose: p_l - p_0 = R_bar D zeta_l = +-a_j, a = s R_bar chol(Omega).
    # Each +- pair sums to exactly 0 (no mean shift) and contributes exactly 2 a_j a_j^T.
    sR = s * R_c
    a = np.zeros((3, 3, Tc, B))  # a[:, k] = a_k; chol(Omega) is lower triangular, so only j >= k
    for i in range(3):
        for k in range(3):
            for j in range(k, 3):
                a[i, k] += sR[:, i, j, None] * COm_c[j, k]
    P = np.empty((3, 3, Tc, B))  # sum_k a_k a_k^T
    for i, j in _PAIRS:
        P[i, j] = (a[i] * a[j]).sum(axis=0)
    mu = w * D.sum(axis=1)  # (Tc, 3, B)
    c6 = np.empty((Tc, B, 6))
    for k, (i, j) in enumerate(_PAIRS):
        S = np.einsum("tlb,tlb->tb", D[:, :, i], D[:, :, j])
        c6[..., k] = w * (S + 2.0 * P[i, j]) - mu[:, i] * mu[:, j]
    return np.swapaxes(mu, 1, 2), c6


def _generic_chunk(Xi_n, Tbar_R, p0_n, s, w, name):
    """Sigma-point moments for ``n`` beams with full ``9x9`` covariances ``Xi_n (n, 9, 9)``."""
    C, repaired, zero = robust_cholesky(Xi_n, name)
    cols = s * np.swapaxes(C, -1, -2)  # (n, 9, 9): row l = s col_l
    lam = np.concatenate([cols, -cols], axis=1)  # (n, 18, 9)
    xi, zeta = lam[..., :6], lam[..., 6:]
    CmI, Jrho = se3_exp_parts(xi)  # (n, 18, 3, 3), (n, 18, 3)
    # T_bar e_l = p_0 + R_bar zeta_l  (e_l = e + D zeta_l, D = [I; 0]); then the pose perturbation.
    Rz = np.einsum("nij,nlj->nli", Tbar_R, zeta)  # (n, 18, 3)
    q = p0_n[:, None, :] + Rz
    Dl = Rz + np.einsum("nlij,nlj->nli", CmI, q) + Jrho  # p_l - p_0, (n, 18, 3)
    mu, c6 = _weighted_moments(Dl, w, axis_l=1)
    return mu, c6, repaired, zero


@dataclass
class _Acc:
    """Per-beam outputs of the valid beams in ping-major order, filled chunk by chunk, and the counts."""

    mean: NDArray[np.float64]
    cov6: NDArray[np.float64]
    dr_points: NDArray[np.float64]
    pos: int = 0
    n_repaired: int = 0
    n_zero: int = 0
    n_repaired_pings: int = 0

    @classmethod
    def empty(cls, n: int) -> _Acc:
        return cls(np.empty((n, 3)), np.empty((n, 6)), np.empty((n, 3)))

    def add(self, p0: NDArray[np.float64], mu: NDArray[np.float64], c6: NDArray[np.float64]) -> None:
        k = p0.shape[0]
        self.dr_points[self.pos : self.pos + k] = p0
        self.mean[self.pos : self.pos + k] = p0 + mu
        self.cov6[self.pos : self.pos + k] = c6
        self.pos += k


@dataclass(frozen=True)
class _Inputs:
    """Checked inputs of :func:`propagate_beams` (see its arguments)."""

    poses: NDArray[np.float64]
    W: NDArray[np.float64] | None
    beams: NDArray[np.float64]
    ok: NDArray[np.bool_]  # valid and finite beams
    Xi: NDArray[np.float64] | None
    Omega: ArrayLike | None
    range_std: float
    angular_std: float
    mount_xyz: NDArray[np.float64]
    mount_rpy: NDArray[np.float64]
    s: float  # sigma-point scale sqrt(L + kappa)
    w: float  # weight of each non-central sigma point
    chunk_beams: int


def _propagate_fast(x: _Inputs, R_all: NDArray[np.float64], acc: _Acc) -> None:
    """Block-diagonal ``Xi``: 12 pose sigma points per ping shared by its beams, 6 patch points per beam."""
    assert x.W is not None
    T, B = x.beams.shape[:2]
    CW, repW, zeroW = robust_cholesky(x.W, "W (pose covariance)")
    acc.n_repaired_pings = int(np.count_nonzero(repW))
    Om_user = None if x.Omega is None else _omega_array(x.Omega, x.beams)
    pings_per_chunk = max(1, x.chunk_beams // max(B, 1))
    for a in range(0, T, pings_per_chunk):
        b = min(T, a + pings_per_chunk)
        okc = x.ok[a:b]
        if not np.any(okc):
            continue
        beams_c = np.where(okc[..., None], x.beams[a:b], 0.0)
        p0 = georeference(x.poses[a:b], beams_c, x.mount_xyz, x.mount_rpy)
        if Om_user is None:
            Om_c = _beam_noise_cf(beams_c, x.mount_rpy, x.range_std, x.angular_std)
        else:
            Om_c = np.ascontiguousarray(np.moveaxis(np.where(okc[..., None, None], Om_user[a:b], 0.0), (-2, -1), (0, 1)))
        COm, repO, zeroO = cholesky3_cf(Om_c, "Omega (beam noise covariance)")
        mu, c6 = _fast_chunk(CW[a:b], p0, R_all[a:b], COm, x.s, x.w)
        acc.add(p0[okc], mu[okc], c6[okc])
        acc.n_repaired += int(np.count_nonzero((repO | repW[a:b, None]) & okc))
        acc.n_zero += int(np.count_nonzero(zeroO & zeroW[a:b, None] & okc))


def _generic_xi(x: _Inputs, Om_user: NDArray[np.float64] | None, t_n: NDArray[np.intp], b_n: NDArray[np.intp]) -> NDArray[np.float64]:
    """The ``9x9`` covariances ``(n, 9, 9)`` of beams ``(t_n, b_n)``: the user's ``Xi`` or ``blockdiag(W, Omega)``."""
    if x.Xi is not None:
        return x.Xi[t_n] if x.Xi.ndim == 3 else x.Xi[t_n, b_n]
    assert x.W is not None
    Xi_n = np.zeros((t_n.size, 9, 9))
    Xi_n[:, :6, :6] = x.W[t_n]
    if Om_user is None:
        Xi_n[:, 6:, 6:] = beam_noise_covariance(x.beams[t_n, b_n], x.mount_rpy, x.range_std, x.angular_std)
    else:
        Xi_n[:, 6:, 6:] = Om_user[t_n, b_n]
    return Xi_n


def _propagate_generic(x: _Inputs, R_all: NDArray[np.float64], acc: _Acc) -> None:
    """Full ``9x9`` ``Xi`` per beam, 18 sigma points per beam."""
    Om_user = _omega_array(x.Omega, x.beams) if x.Xi is None and x.Omega is not None else None
    ti, bi = np.nonzero(x.ok)
    for a in range(0, ti.size, x.chunk_beams):
        t_n, b_n = ti[a : a + x.chunk_beams], bi[a : a + x.chunk_beams]
        Xi_n = _generic_xi(x, Om_user, t_n, b_n)
        p0 = georeference(x.poses[t_n], x.beams[t_n, b_n][:, None, :], x.mount_xyz, x.mount_rpy)[:, 0]
        mu, c6, rep, zero = _generic_chunk(Xi_n, R_all[t_n], p0, x.s, x.w, "Xi (sigma-point covariance)")
        acc.add(p0, mu, c6)
        acc.n_repaired += int(np.count_nonzero(rep))
        acc.n_zero += int(np.count_nonzero(zero))
    # W rows that would need repair, reported for parity with the fast path.
    if x.W is not None and x.Xi is None:
        acc.n_repaired_pings = int(np.count_nonzero(robust_cholesky(x.W, "W (pose covariance)")[1]))


def _method(method: str, Xi: NDArray[np.float64] | None) -> str:
    if method == "auto":
        method = "generic" if Xi is not None else "fast"
    if method not in ("fast", "generic"):
        raise ValueError(f"method must be 'fast', 'generic' or 'auto', got {method!r}")
    if method == "fast" and Xi is not None:
        raise ValueError("method='fast' needs block-diagonal W and Omega; a full Xi needs method='generic'")
    return method


def propagate_beams(
    poses: ArrayLike,
    W: ArrayLike | None,
    beams_sensor: ArrayLike,
    valid: ArrayLike | None = None,
    *,
    Omega: ArrayLike | None = None,
    range_std: float = 0.05,
    angular_std: float = float(np.deg2rad(DEFAULT_ANGULAR_STD_DEG)),
    mount_xyz: ArrayLike = (0.0, 0.0, 0.0),
    mount_rpy: ArrayLike = (0.0, 0.0, 0.0),
    kappa: float = 0.0,
    Xi: ArrayLike | None = None,
    method: str = "auto",
    chunk_beams: int = DEFAULT_CHUNK_BEAMS,
    gt_poses: ArrayLike | None = None,
    metadata: dict[str, Any] | None = None,
) -> UncertainInputs:
    """Unscented propagation of pose and sonar noise to every valid beam (paper Eq. sigmapoint).

    Args:
        poses: DR poses ``(T, 6)`` (map frame), the mean poses ``r_t``.
        W: pose covariances ``(T, 6, 6)`` of the left perturbation ``xi = [rho (m); phi (rad)]``
            (:func:`auvgp_env.uncertainty.ekf.ekf_dr_covariance`). May be ``None`` if ``Xi`` is given.
        beams_sensor: beam end points ``(T, B, 3)`` in the sensor frame (m); NaN for no return.
        valid: ``(T, B)`` bool returns mask; beams that are invalid or non-finite are skipped and
            counted (``stats["n_skipped_nan"]``).
        Omega: patch covariance in the base frame (m^2), ``(3, 3)`` or ``(T, B, 3, 3)``; default
            :func:`beam_noise_covariance` with ``range_std`` (m) and ``angular_std`` (rad).
        mount_xyz, mount_rpy: sonar mounting (m, rad), as in :func:`auvgp_env.sim.geometry.georeference`.
        kappa: sigma-point spread parameter (paper: 0), ``>= 0``.
        Xi: optional full ``9x9`` covariance of ``[xi; zeta]``, ``(T, 9, 9)`` or ``(T, B, 9, 9)``, for
            pose-patch cross-covariances; forces the generic path (``W``/``Omega`` are then ignored).
        method: ``"fast"`` (block-diagonal ``Xi``, pose sigma points shared per ping), ``"generic"``
            (full ``9x9`` per beam) or ``"auto"`` (``"generic"`` iff ``Xi`` is given).
        chunk_beams: beams processed per batch; bounds memory (about 1 kB per beam fast, 4 kB generic).
        gt_poses: ground-truth poses ``(T, 6)`` to also georeference the beams for evaluation.
        metadata: stored in the result.

    Returns:
        :class:`UncertainInputs` in ping-major, beam-minor order. ``stats``: ``n_beams``,
        ``n_skipped_nan``, ``n_repaired`` (beams whose ``Xi`` needed eigenvalue repair),
        ``n_repaired_pings`` (pings whose ``W`` did), ``n_zero_noise`` (beams with ``Xi = 0``
        exactly: zero covariance, no repair), ``mean_sigma_xy``/``max_sigma_xy`` (m, horizontal
        1-sigma semi-major axis), ``method``, ``kappa``.
    """
    P, Wa, beams, ok_mask, Xa, gt = _check_arrays(poses, W, beams_sensor, valid, Xi, gt_poses)
    method = _method(method, Xa)
    chunk_beams = int(chunk_beams)
    if chunk_beams < 1:
        raise ValueError(f"chunk_beams must be a positive integer, got {chunk_beams}")
    _, w = sigma_weights(kappa)
    ok = ok_mask & np.all(np.isfinite(beams), axis=-1)
    x = _Inputs(
        poses=P, W=Wa, beams=beams, ok=ok, Xi=Xa, Omega=Omega, range_std=range_std, angular_std=angular_std,
        mount_xyz=np.asarray(mount_xyz, dtype=np.float64), mount_rpy=np.asarray(mount_rpy, dtype=np.float64),
        s=float(np.sqrt(L_SIGMA + float(kappa))), w=w, chunk_beams=chunk_beams,
    )
    # The georeferenced beam T(r_t) e_i: origin of all sigma-point offsets, and the DI point.
    R_all = rotation_matrix(P[:, 3], P[:, 4], P[:, 5])
    acc = _Acc.empty(int(np.count_nonzero(ok)))
    (_propagate_fast if method == "fast" else _propagate_generic)(x, R_all, acc)
    return _result(x, acc, gt, method, kappa, metadata)


def _result(x: _Inputs, acc: _Acc, gt_poses: NDArray[np.float64] | None, method: str, kappa: float,
            metadata: dict[str, Any] | None) -> UncertainInputs:
    """The :class:`UncertainInputs` of the filled accumulator, with the stats of :func:`propagate_beams`."""
    ti, bi = np.nonzero(x.ok)
    N = ti.size
    cov = _unpack_sym(acc.cov6)
    gt_points = None
    if gt_poses is not None:
        gt_points = georeference(gt_poses, np.where(x.ok[..., None], x.beams, 0.0), x.mount_xyz, x.mount_rpy)[x.ok]
    sig = sigma_xy(cov) if N else np.zeros(0)
    stats = {
        "n_beams": int(N),
        "n_skipped_nan": int(x.ok.size - np.count_nonzero(x.ok)),
        "n_repaired": int(acc.n_repaired),
        "n_repaired_pings": int(acc.n_repaired_pings),
        "n_zero_noise": int(acc.n_zero),
        "mean_sigma_xy": float(sig.mean()) if N else 0.0,
        "max_sigma_xy": float(sig.max()) if N else 0.0,
        "method": method,
        "kappa": float(kappa),
    }
    return UncertainInputs(
        mean=acc.mean, cov=cov, dr_points=acc.dr_points, gt_points=gt_points, ping_index=ti, beam_index=bi,
        stats=stats, metadata=dict(metadata or {}),
    )


def monte_carlo_moments(
    poses: ArrayLike,
    Xi: ArrayLike,
    beams_base: ArrayLike,
    n_samples: int,
    rng: np.random.Generator | int | None = 0,
    antithetic: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Brute-force Monte Carlo mean ``(n, 3)`` and covariance ``(n, 3, 3)`` of ``p = exp(xi^) T(r) (e + D zeta)``.

    The reference the sigma-point transform is validated against: ``[xi; zeta] ~ N(0, Xi)`` is
    sampled ``n_samples`` times per beam and pushed through the same exact model (SE(3)
    exponential, then the MBES model), for poses ``(n, 6)``, ``Xi`` ``(n, 9, 9)`` and patches
    ``beams_base`` ``(n, 3)`` in the base frame (m). ``antithetic=True`` draws ``n_samples/2``
    pairs ``(lambda, -lambda)`` (same distribution, unbiased; it cancels the odd-order sampling
    noise of the mean so that 1 mm agreement is testable at realistic spreads).
    """
    poses = np.asarray(poses, dtype=np.float64)
    Xi = np.asarray(Xi, dtype=np.float64)
    e = np.asarray(beams_base, dtype=np.float64)
    n = poses.shape[0]
    if poses.shape != (n, 6) or Xi.shape != (n, 9, 9) or e.shape != (n, 3):
        raise ValueError(f"need poses (n, 6), Xi (n, 9, 9), beams_base (n, 3); got {poses.shape}, {Xi.shape}, {e.shape}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    C, _, _ = robust_cholesky(Xi, "Xi")
    m = int(n_samples) // 2 if antithetic else int(n_samples)
    z = rng.standard_normal((n, m, 9))
    lam = np.einsum("nij,nmj->nmi", C, z)
    if antithetic:
        lam = np.concatenate([lam, -lam], axis=1)
    R = rotation_matrix(poses[:, 3], poses[:, 4], poses[:, 5])
    p0 = np.einsum("nij,nj->ni", R, e) + poses[:, :3]
    Rz = np.einsum("nij,nmj->nmi", R, lam[..., 6:])
    CmI, Jrho = se3_exp_parts(lam[..., :6])
    d = Rz + np.einsum("nmij,nmj->nmi", CmI, p0[:, None] + Rz) + Jrho  # p - p0
    mu = d.mean(axis=1)
    dc = d - mu[:, None]
    cov = np.einsum("nmi,nmj->nij", dc, dc) / d.shape[1]
    return p0 + mu, cov


