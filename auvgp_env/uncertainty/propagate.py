"""Uncertainty propagation from dead reckoning and sonar to every beam (paper Sec. III-C).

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

import argparse
import os
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.geometry import georeference, rotation_matrix
from auvgp_env.sim.npz_archive import read_archive, write_archive
from auvgp_env.sim.se3 import se3_exp_parts
from auvgp_env.uncertainty.ekf import (
    DEFAULT_RATE_FLOOR,
    DEFAULT_VELOCITY_FLOOR,
    ekf_dr_covariance,
    odometry_noise_covariance,
)

if TYPE_CHECKING:  # pragma: no cover
    from auvgp_env.sim.mission import Mission

__all__ = [
    "UI_SCHEMA_VERSION",
    "L_SIGMA",
    "DEFAULT_ANGULAR_STD_DEG",
    "DEFAULT_CHUNK_BEAMS",
    "UncertainInputs",
    "PropagationConfig",
    "sigma_weights",
    "beam_noise_covariance",
    "robust_cholesky",
    "propagate_beams",
    "propagate_mission",
    "mission_process_noise",
    "monte_carlo_moments",
    "default_ui_path",
    "add_cli_arguments",
    "cli_main",
]

UI_SCHEMA_VERSION = 1
L_SIGMA = 9  # dimension of [xi (6); zeta (3)]
DEFAULT_ANGULAR_STD_DEG = 0.1  # across-beam pointing error (deg): beam steering / beam width
DEFAULT_CHUNK_BEAMS = 4096  # beams per chunk: temporaries (~1 kB/beam) stay in the CPU caches

# Eigenvalues below _REPAIR_TOL * (largest eigenvalue) make a covariance numerically singular
# (its Cholesky factor does not exist or is meaningless); they are clipped up to that level.
_REPAIR_TOL = 1e-13
# A negative eigenvalue larger than this (relative) is not round-off: the input is not a covariance.
_REJECT_TOL = 1e-6

_HEADER_KEY = "ui_json"
_ARRAY_KEYS = ("mean", "cov", "cov_xy", "dr_points", "ping_index", "beam_index")


# ---------------------------------------------------------------------------------------------- dataset
@dataclass
class UncertainInputs:
    """The uncertain-input (UI) dataset: one Gaussian per beam in the map frame.

    Attributes:
        mean: ``(N, 3)`` sigma-point mean ``p_mean`` of each beam (m, map frame).
        cov: ``(N, 3, 3)`` covariance ``Sigma`` (m^2), symmetric PSD.
        dr_points: ``(N, 3)`` the beam georeferenced with the DR pose, ``T(r_t) e_i`` (m): the
            deterministic-input (DI) dataset on the same beams.
        gt_points: ``(N, 3)`` the beam georeferenced with the ground-truth pose (m), or ``None``.
        ping_index: ``(N,)`` int64 ping of each beam.
        beam_index: ``(N,)`` int64 beam number within its ping.
        stats: counts and summary figures (see :func:`propagate_beams`).
        metadata: free JSON-able provenance (configuration, mission metadata).
    """

    mean: NDArray[np.float64]
    cov: NDArray[np.float64]
    dr_points: NDArray[np.float64]
    gt_points: NDArray[np.float64] | None
    ping_index: NDArray[np.int64]
    beam_index: NDArray[np.int64]
    stats: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float64)
        N = self.mean.shape[0] if self.mean.ndim == 2 else -1
        if self.mean.shape != (N, 3):
            raise ValueError(f"UncertainInputs.mean must have shape (N, 3), got {self.mean.shape}")
        want = {"cov": (N, 3, 3), "dr_points": (N, 3), "ping_index": (N,), "beam_index": (N,)}
        if self.gt_points is not None:
            want["gt_points"] = (N, 3)
        for name, shape in want.items():
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise ValueError(f"UncertainInputs.{name} must have shape {shape} (N={N} beams), got {a.shape}")
            dtype = np.int64 if name.endswith("index") else np.float64
            setattr(self, name, a.astype(dtype, copy=False))

    def __len__(self) -> int:
        return int(self.mean.shape[0])

    @property
    def cov_xy(self) -> NDArray[np.float64]:
        """``(N, 2, 2)`` horizontal covariance ``Sigma^xy`` (m^2): the input noise of the UI SVGP."""
        return self.cov[:, :2, :2]

    @property
    def sigma_xy(self) -> NDArray[np.float64]:
        """``(N,)`` horizontal 1-sigma semi-major axis ``sqrt(lambda_max(Sigma^xy))`` (m)."""
        return _sigma_xy(self.cov)

    def save(self, path: str | os.PathLike) -> None:
        """Write ONE ``.npz`` at ``path`` (schema in ``docs/uncertainty.md``)."""
        header = {
            "schema_version": UI_SCHEMA_VERSION,
            "n_beams": len(self),
            "has_gt_points": self.gt_points is not None,
            "stats": _jsonable(self.stats),
            "metadata": _jsonable(self.metadata),
        }
        arrays = {
            "mean": self.mean,
            "cov": self.cov,
            "cov_xy": np.ascontiguousarray(self.cov_xy),
            "dr_points": self.dr_points,
            "ping_index": self.ping_index,
            "beam_index": self.beam_index,
        }
        if self.gt_points is not None:
            arrays["gt_points"] = self.gt_points
        write_archive(path, header, arrays, _HEADER_KEY)

    @classmethod
    def load(cls, path: str | os.PathLike) -> UncertainInputs:
        """Read a file written by :meth:`save`.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a UI file, another schema version, truncated/corrupted, or arrays whose
                shapes do not match each other.
        """
        header, arrays = read_archive(
            path, what="UI dataset", header_key=_HEADER_KEY, schema_version=UI_SCHEMA_VERSION,
            required=lambda h: list(_ARRAY_KEYS) + (["gt_points"] if h.get("has_gt_points") else []),
            make_hint="create it with `auvgp propagate` or UncertainInputs.save",
            regen_hint="regenerate it with `auvgp propagate`",
        )
        path = os.fspath(path)
        n = header.get("n_beams")
        if arrays["mean"].shape != (n, 3):
            raise ValueError(f"{path!r}: mean has shape {arrays['mean'].shape}, header says {n} beams")
        if arrays["cov_xy"].shape != (n, 2, 2):
            raise ValueError(f"{path!r}: cov_xy has shape {arrays['cov_xy'].shape}, expected ({n}, 2, 2)")
        cov_xy = arrays.pop("cov_xy")
        out = cls(
            mean=arrays["mean"],
            cov=arrays["cov"],
            dr_points=arrays["dr_points"],
            gt_points=arrays.get("gt_points"),
            ping_index=arrays["ping_index"],
            beam_index=arrays["beam_index"],
            stats=header.get("stats", {}),
            metadata=header.get("metadata", {}),
        )
        if not np.array_equal(cov_xy, out.cov_xy):
            raise ValueError(f"{path!r}: cov_xy disagrees with the xy block of cov; the file is corrupted")
        return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _sigma_xy(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Semi-major axis (m) of the horizontal 1-sigma ellipse, closed form for ``2x2``."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    lam = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
    return np.sqrt(np.maximum(lam, 0.0))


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


def robust_cholesky(A: ArrayLike, name: str = "covariance") -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Lower Cholesky factors ``(..., n, n)`` of symmetric PSD matrices, with counted repair.

    Returns ``(C, repaired, zero)``: exactly-zero matrices give ``C = 0`` exactly (``zero`` True;
    a valid PSD covariance, not a repair); matrices whose smallest eigenvalue is below
    ``1e-13 * largest`` (round-off negatives, numerically singular) are rebuilt from their
    eigen-decomposition with the small eigenvalues clipped up to that level (``repaired`` True)
    before factorisation. Nothing is zeroed element-wise.

    Raises:
        ValueError: non-finite entries, a clearly asymmetric matrix, or a clearly negative
            eigenvalue (below ``-1e-6 * largest``): such input is not a covariance.
    """
    A = np.asarray(A, dtype=np.float64)
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise ValueError(f"{name} must be square matrices (..., n, n), got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError(f"{name} contains NaN or inf")
    At = np.swapaxes(A, -1, -2)
    scale = np.abs(A).max(axis=(-2, -1))
    if np.any(np.abs(A - At).max(axis=(-2, -1)) > 1e-9 * np.maximum(scale, 1e-300)):
        raise ValueError(f"{name} must be symmetric (found an asymmetry above 1e-9 relative)")
    A = 0.5 * (A + At)
    zero = scale == 0
    n = A.shape[-1]
    # Exactly-zero rows/columns (a zero-noise block, e.g. W = 0 inside blockdiag(W, Omega)) are valid
    # PSD structure, not round-off: factor the rest with a placeholder diagonal, then zero that column
    # of C again, so C C^T reproduces A exactly and nothing is counted as repaired.
    zero_rows = np.all(A == 0, axis=-1)
    placeholder = np.where(zero, 1.0, scale)[..., None] * zero_rows
    work = A + placeholder[..., None, :] * np.eye(n)
    w = np.linalg.eigvalsh(work)
    wmax = w[..., -1]
    if np.any(w[..., 0] < -_REJECT_TOL * wmax):
        k = np.unravel_index(int(np.argmin(w[..., 0] / wmax)), w.shape[:-1]) if w.ndim > 1 else ()
        raise ValueError(
            f"{name} {tuple(int(i) for i in k)} is not positive semi-definite (eigenvalues {w[k].tolist()}); "
            "it is not a covariance matrix"
        )
    repaired = w[..., 0] <= _REPAIR_TOL * wmax
    if np.any(repaired):
        wr, V = np.linalg.eigh(work[repaired])
        wr = np.maximum(wr, _REPAIR_TOL * 10.0 * wr[..., -1:])
        work = work.copy()
        work[repaired] = (V * wr[..., None, :]) @ np.swapaxes(V, -1, -2)
    try:
        C = np.linalg.cholesky(work)
    except np.linalg.LinAlgError:  # pragma: no cover - guarded by the eigenvalue repair above
        raise ValueError(f"{name}: Cholesky factorisation failed even after eigenvalue repair") from None
    C = np.where(zero_rows[..., None, :], 0.0, C)
    return C, repaired, zero


def _chol3(A: NDArray[np.float64], name: str) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """:func:`robust_cholesky` for many ``3x3`` matrices in components-first layout ``A[i, j, ...]``.

    Closed-form factor (same result as LAPACK up to round-off); LAPACK via
    :func:`robust_cholesky` only for the matrices that need repair. Returns ``(C, repaired, zero)``
    with ``C`` in the same ``(3, 3, ...)`` layout.
    """
    a00, a10, a11 = A[0, 0], A[1, 0], A[1, 1]
    a20, a21, a22 = A[2, 0], A[2, 1], A[2, 2]
    scale = np.abs(A).max(axis=(0, 1))
    zero = scale == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        l00 = np.sqrt(a00)
        l10 = a10 / l00
        l20 = a20 / l00
        d1 = a11 - l10 * l10
        l11 = np.sqrt(d1)
        l21 = (a21 - l20 * l10) / l11
        d2 = a22 - l20 * l20 - l21 * l21
        l22 = np.sqrt(d2)
    tol = _REPAIR_TOL * scale
    ok = (a00 > tol) & (d1 > tol) & (d2 > tol) & np.isfinite(l22)
    C = np.zeros(A.shape)
    C[0, 0] = l00
    C[1, 0] = l10
    C[2, 0] = l20
    C[1, 1] = l11
    C[2, 1] = l21
    C[2, 2] = l22
    repaired = np.zeros(A.shape[2:], dtype=bool)
    bad = ~ok & ~zero
    if np.any(bad):
        Cb, rb, _ = robust_cholesky(np.moveaxis(A[:, :, bad], -1, 0), name)
        C[:, :, bad] = np.moveaxis(Cb, 0, -1)
        repaired[bad] = rb
    C[:, :, zero] = 0.0
    return C, repaired, zero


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
    poses, W, beams, valid, Xi, gt_poses = _check_arrays(poses, W, beams_sensor, valid, Xi, gt_poses)
    if method == "auto":
        method = "generic" if Xi is not None else "fast"
    if method not in ("fast", "generic"):
        raise ValueError(f"method must be 'fast', 'generic' or 'auto', got {method!r}")
    if method == "fast" and Xi is not None:
        raise ValueError("method='fast' needs block-diagonal W and Omega; a full Xi needs method='generic'")
    chunk_beams = int(chunk_beams)
    if chunk_beams < 1:
        raise ValueError(f"chunk_beams must be a positive integer, got {chunk_beams}")
    w0, w = sigma_weights(kappa)
    s = np.sqrt(L_SIGMA + float(kappa))
    T, B = beams.shape[:2]
    ok = valid & np.all(np.isfinite(beams), axis=-1)
    n_skipped = int(ok.size - np.count_nonzero(ok))

    # The georeferenced beam T(r_t) e_i: origin of all sigma-point offsets, and the DI point.
    mount_xyz = np.asarray(mount_xyz, dtype=np.float64)
    mount_rpy = np.asarray(mount_rpy, dtype=np.float64)
    R_all = rotation_matrix(poses[:, 3], poses[:, 4], poses[:, 5])

    N = int(np.count_nonzero(ok))
    mean = np.empty((N, 3))
    cov6 = np.empty((N, 6))
    dr_points = np.empty((N, 3))
    pos = 0
    n_repaired = 0
    n_zero = 0
    n_repaired_pings = 0
    if method == "fast":
        CW, repW, zeroW = robust_cholesky(W, "W (pose covariance)")
        n_repaired_pings = int(np.count_nonzero(repW))
        if Omega is not None:
            Om_user = _omega_array(Omega, beams)
        pings_per_chunk = max(1, chunk_beams // max(B, 1))
        for a in range(0, T, pings_per_chunk):
            b = min(T, a + pings_per_chunk)
            okc = ok[a:b]
            if not np.any(okc):
                continue
            beams_c = np.where(okc[..., None], beams[a:b], 0.0)
            p0 = georeference(poses[a:b], beams_c, mount_xyz, mount_rpy)
            if Omega is None:
                Om_c = _beam_noise_cf(beams_c, mount_rpy, range_std, angular_std)
            else:
                Om_c = np.ascontiguousarray(np.moveaxis(np.where(okc[..., None, None], Om_user[a:b], 0.0), (-2, -1), (0, 1)))
            COm, repO, zeroO = _chol3(Om_c, "Omega (beam noise covariance)")
            mu, c6 = _fast_chunk(CW[a:b], p0, R_all[a:b], COm, s, w)
            k = int(np.count_nonzero(okc))
            dr_points[pos : pos + k] = p0[okc]
            mean[pos : pos + k] = (p0 + mu)[okc]
            cov6[pos : pos + k] = c6[okc]
            pos += k
            n_repaired += int(np.count_nonzero((repO | repW[a:b, None]) & okc))
            n_zero += int(np.count_nonzero(zeroO & zeroW[a:b, None] & okc))
    else:
        if Xi is None and Omega is not None:
            Om_user = _omega_array(Omega, beams)
        ti, bi = np.nonzero(ok)
        for a in range(0, ti.size, chunk_beams):
            t_n, b_n = ti[a : a + chunk_beams], bi[a : a + chunk_beams]
            if Xi is None:
                Xi_n = np.zeros((t_n.size, 9, 9))
                Xi_n[:, :6, :6] = W[t_n]
                if Omega is None:
                    Xi_n[:, 6:, 6:] = beam_noise_covariance(beams[t_n, b_n], mount_rpy, range_std, angular_std)
                else:
                    Xi_n[:, 6:, 6:] = Om_user[t_n, b_n]
            elif Xi.ndim == 3:
                Xi_n = Xi[t_n]
            else:
                Xi_n = Xi[t_n, b_n]
            p0 = georeference(poses[t_n], beams[t_n, b_n][:, None, :], mount_xyz, mount_rpy)[:, 0]
            mu, c6, rep, zero = _generic_chunk(Xi_n, R_all[t_n], p0, s, w, "Xi (sigma-point covariance)")
            k = t_n.size
            dr_points[pos : pos + k] = p0
            mean[pos : pos + k] = p0 + mu
            cov6[pos : pos + k] = c6
            pos += k
            n_repaired += int(np.count_nonzero(rep))
            n_zero += int(np.count_nonzero(zero))
        # W rows that would need repair, reported for parity with the fast path.
        if W is not None and Xi is None:
            n_repaired_pings = int(np.count_nonzero(robust_cholesky(W, "W (pose covariance)")[1]))

    ti, bi = np.nonzero(ok)
    N = ti.size
    cov = _unpack_sym(cov6)
    gt_points = None
    if gt_poses is not None:
        gt_points = georeference(gt_poses, np.where(ok[..., None], beams, 0.0), mount_xyz, mount_rpy)[ok]
    sig = _sigma_xy(cov) if N else np.zeros(0)
    stats = {
        "n_beams": int(N),
        "n_skipped_nan": n_skipped,
        "n_repaired": int(n_repaired),
        "n_repaired_pings": int(n_repaired_pings),
        "n_zero_noise": int(n_zero),
        "mean_sigma_xy": float(sig.mean()) if N else 0.0,
        "max_sigma_xy": float(sig.max()) if N else 0.0,
        "method": method,
        "kappa": float(kappa),
    }
    return UncertainInputs(
        mean=mean, cov=cov, dr_points=dr_points, gt_points=gt_points, ping_index=ti, beam_index=bi,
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


# ---------------------------------------------------------------------------------------------- mission
@dataclass(frozen=True)
class PropagationConfig:
    """Settings of :func:`propagate_mission` (units in the names/docs; defaults follow the paper).

    Attributes:
        kappa: sigma-point parameter (paper: 0).
        yaw_rate_std: yaw-rate noise std (rad/s) for the EKF; ``None`` reads the mission metadata.
        process_noise_factor: multiplier on the yaw-rate std in ``Q_c`` (the paper scales ``W``
            with the yaw noise level).
        velocity_std: floor on the ``u, v, w`` noise std (m/s).
        rate_std: floor on the ``p, q, r`` noise std (rad/s).
        p0_position_std: initial pose position std (m).
        p0_angle_std: initial roll/pitch/yaw std (rad).
        range_std: sonar range noise std (m); ``None`` uses ``mission.sonar.range_noise_std``.
        angular_std_deg: across-beam pointing std (deg) in ``Omega``.
        depth_attitude_update: fuse the mission's depth/roll/pitch sensors in the EKF (the mission's
            DR does not, so off by default).
        chunk_beams: beams per batch.
    """

    kappa: float = 0.0
    yaw_rate_std: float | None = None
    process_noise_factor: float = 1.0
    velocity_std: float = DEFAULT_VELOCITY_FLOOR
    rate_std: float = DEFAULT_RATE_FLOOR
    p0_position_std: float = 0.01
    p0_angle_std: float = 1e-4
    range_std: float | None = None
    angular_std_deg: float = DEFAULT_ANGULAR_STD_DEG
    depth_attitude_update: bool = False
    chunk_beams: int = DEFAULT_CHUNK_BEAMS

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (stored in the UI metadata)."""
        return asdict(self)


def mission_process_noise(mission: Mission, config: PropagationConfig = PropagationConfig()) -> NDArray[np.float64]:
    """``Q_c`` ``(6, 6)`` for a mission: yaw-rate std from the metadata (x factor), floors elsewhere.

    Components the mission's ``dr_noise.other_std`` corrupts use that std when above the floor.
    """
    md = mission.metadata or {}
    yaw = config.yaw_rate_std
    if yaw is None:
        yaw = md.get("yaw_rate_std", (md.get("dr_noise") or {}).get("yaw_rate_std"))
    if yaw is None:
        raise ValueError(
            "the mission metadata has no 'yaw_rate_std'; pass PropagationConfig(yaw_rate_std=...) (rad/s)"
        )
    other = np.asarray((md.get("dr_noise") or {}).get("other_std", [0.0] * 5), dtype=np.float64)
    vel = np.maximum(config.velocity_std, other[:3])
    rates = np.maximum(config.rate_std, other[3:5])
    return odometry_noise_covariance(float(yaw), config.process_noise_factor, vel, rates)


def propagate_mission(mission: Mission, config: PropagationConfig = PropagationConfig()) -> UncertainInputs:
    """The UI dataset of a mission: EKF DR covariance at every ping, then sigma points per beam."""
    Q_c = mission_process_noise(mission, config)
    P0 = np.array([config.p0_position_std] * 3 + [config.p0_angle_std] * 3) ** 2
    da = None
    if config.depth_attitude_update:
        dn = mission.dr_noise
        if dn is None:
            raise ValueError("depth_attitude_update needs dr_noise (depth_std, attitude_std) in the mission metadata")
        da = (max(dn.depth_std, 1e-6), max(dn.attitude_std, 1e-9), max(dn.attitude_std, 1e-9))
    W = ekf_dr_covariance(mission.poses_dr, mission.odometry, mission.t, Q_c, P0, da)
    sonar = mission.sonar
    range_std = sonar.range_noise_std if config.range_std is None else config.range_std
    md = {
        "config": config.to_dict(),
        "Q_c_std": np.sqrt(np.diag(Q_c)).tolist(),
        "mission_metadata": mission.metadata,
        "sonar": sonar.to_dict() if hasattr(sonar, "to_dict") else {},
    }
    return propagate_beams(
        mission.poses_dr,
        W,
        mission.beams,
        mission.valid,
        range_std=range_std,
        angular_std=float(np.deg2rad(config.angular_std_deg)),
        mount_xyz=sonar.mount_xyz,
        mount_rpy=sonar.mount_rpy,
        kappa=config.kappa,
        chunk_beams=config.chunk_beams,
        gt_poses=mission.poses_gt,
        metadata=md,
    )


def default_ui_path(mission_path: str | os.PathLike) -> str:
    """Where the UI dataset of a mission lives by default: beside it, ``<stem>.ui.npz``."""
    root, _ = os.path.splitext(os.fspath(mission_path))
    return root + ".ui.npz"


# ---------------------------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auvgp propagate``."""
    d = PropagationConfig()
    parser.add_argument("mission", metavar="MISSION", help="mission .npz written by `auvgp simulate`")
    parser.add_argument("--out", default=None, help="output UI dataset .npz (default: MISSION with suffix .ui.npz)")
    parser.add_argument("--kappa", type=float, default=d.kappa, help="sigma-point parameter kappa (dimensionless, >= 0)")
    parser.add_argument("--yaw-rate-std", type=float, default=None,
                        help="yaw-rate noise std for the EKF (rad/s); default: the mission's metadata")
    parser.add_argument("--process-noise-factor", type=float, default=d.process_noise_factor,
                        help="multiplier on the yaw-rate std in the EKF process noise (dimensionless)")
    parser.add_argument("--range-std", type=float, default=None,
                        help="sonar range noise std (m); default: the mission's sonar configuration")
    parser.add_argument("--angular-std-deg", type=float, default=d.angular_std_deg,
                        help="across-beam pointing noise std (deg)")
    parser.add_argument("--depth-attitude-update", action="store_true",
                        help="fuse the depth (m) and roll/pitch (rad) sensors in the EKF")
    parser.add_argument("--chunk-beams", type=int, default=d.chunk_beams,
                        help="beams per batch (count); bounds memory at about 1 kB per beam")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp propagate``: load the mission, propagate, save, print a summary."""
    from auvgp_env.sim.mission import Mission

    t0 = time.perf_counter()
    mission = Mission.load(args.mission)
    config = PropagationConfig(
        kappa=args.kappa,
        yaw_rate_std=args.yaw_rate_std,
        process_noise_factor=args.process_noise_factor,
        range_std=args.range_std,
        angular_std_deg=args.angular_std_deg,
        depth_attitude_update=args.depth_attitude_update,
        chunk_beams=args.chunk_beams,
    )
    ui = propagate_mission(mission, config)
    out = args.out or default_ui_path(args.mission)
    ui.save(out)
    st = ui.stats
    print(f"beams: {st['n_beams']} propagated, {st['n_skipped_nan']} skipped (no return / NaN), "
          f"{st['n_repaired']} repaired covariances, {st['n_zero_noise']} zero-noise")
    print(f"sigma_xy: mean {st['mean_sigma_xy']:.3f} m, max {st['max_sigma_xy']:.3f} m")
    print(f"time: {time.perf_counter() - t0:.2f} s -> {out}")
    return 0
