"""Cholesky factors of (nearly) PSD covariances with counted eigenvalue repair, batched.

:func:`robust_cholesky` factors any ``(..., n, n)`` stack; :func:`cholesky3_cf` is its closed form
for many ``3x3`` matrices stored components-first (``A[i, j, ...]``), the layout of the
sigma-point propagation's beam noise. Exactly-zero matrices give exactly-zero factors (a valid
covariance, not a repair).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["robust_cholesky", "cholesky3_cf"]

# Eigenvalues below _REPAIR_TOL * (largest eigenvalue) make a covariance numerically singular
# (its Cholesky factor does not exist or is meaningless); they are clipped up to that level.
_REPAIR_TOL = 1e-13
# A negative eigenvalue larger than this (relative) is not round-off: the input is not a covariance.
_REJECT_TOL = 1e-6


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
    M = np.asarray(A, dtype=np.float64)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise ValueError(f"{name} must be square matrices (..., n, n), got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} contains NaN or inf")
    Mt = np.swapaxes(M, -1, -2)
    scale = np.abs(M).max(axis=(-2, -1))
    if np.any(np.abs(M - Mt).max(axis=(-2, -1)) > 1e-9 * np.maximum(scale, 1e-300)):
        raise ValueError(f"{name} must be symmetric (found an asymmetry above 1e-9 relative)")
    M = 0.5 * (M + Mt)
    zero = scale == 0
    n = M.shape[-1]
    # Exactly-zero rows/columns (a zero-noise block, e.g. W = 0 inside blockdiag(W, Omega)) are valid
    # PSD structure, not round-off: factor the rest with a placeholder diagonal, then zero that column
    # of C again, so C C^T reproduces A exactly and nothing is counted as repaired.
    zero_rows = np.all(M == 0, axis=-1)
    placeholder = np.where(zero, 1.0, scale)[..., None] * zero_rows
    work = M + placeholder[..., None, :] * np.eye(n)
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


def cholesky3_cf(A: NDArray[np.float64], name: str) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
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
