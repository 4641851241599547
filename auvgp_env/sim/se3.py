"""Batched SE(3) / SO(3) Lie-group maps in closed form (numpy, float64).

Conventions follow Barfoot & Furgale (2014), which the paper's uncertainty propagation uses:
a twist ``xi = [rho; phi]`` ``(..., 6)`` has the translation part first (m) and the rotation
vector second (rad); ``hat(xi)`` is the ``4x4`` matrix ``[[phi^, rho], [0, 0]]`` and
``exp(hat(xi)) = [[C, J rho], [0, 1]]`` with ``C`` the Rodrigues rotation and ``J`` the left
Jacobian of SO(3). Perturbations are applied on the left, in the map frame:
``T = exp(hat(xi)) @ T_bar``.

Why hand-written and not pypose: measured in ``benchmarks/bench_propagate.py --se3`` and
documented in ``docs/uncertainty.md`` (numpy closed form is both faster on CPU at our batch
sizes and returns numpy directly, without a torch round trip; accuracy is equal at float64).

Every function broadcasts over leading dimensions and never loops in Python. Small angles use
Taylor series so that nothing divides by ~0 and ``exp(0)`` is exactly the identity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "skew",
    "hat",
    "vee",
    "so3_exp",
    "so3_exp_minus_identity",
    "so3_log",
    "so3_left_jacobian",
    "so3_left_jacobian_inv",
    "se3_exp",
    "se3_exp_parts",
    "se3_log",
    "se3_adjoint",
]

# Below this angle (rad) the Taylor series (to theta^6) are used; their truncation error at 1e-2 rad is
# below 1e-17 relative for every coefficient, while the closed forms above it lose at most
# ~6 eps / theta^2 ~ 1e-11 relative (only in (theta - sin theta) / theta^3, which multiplies theta^2).
_SMALL = 1e-2
_SMALL_LOG = 1e-4  # theta / sin(theta) has no cancellation; only s -> 0 needs the series


def skew(w: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric matrices ``w^`` ``(..., 3, 3)`` of vectors ``(..., 3)``: ``w^ v = w x v``."""
    w = np.asarray(w, dtype=np.float64)
    if w.shape[-1] != 3:
        raise ValueError(f"skew needs vectors with last dimension 3, got shape {w.shape}")
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1] = -w[..., 2]
    K[..., 0, 2] = w[..., 1]
    K[..., 1, 0] = w[..., 2]
    K[..., 1, 2] = -w[..., 0]
    K[..., 2, 0] = -w[..., 1]
    K[..., 2, 1] = w[..., 0]
    return K


def hat(xi: ArrayLike) -> NDArray[np.float64]:
    """``4x4`` matrices ``xi^`` ``(..., 4, 4)`` of twists ``xi = [rho, phi]`` ``(..., 6)``."""
    xi = _check_twist(xi)
    X = np.zeros(xi.shape[:-1] + (4, 4))
    X[..., :3, :3] = skew(xi[..., 3:])
    X[..., :3, 3] = xi[..., :3]
    return X


def vee(X: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`hat`: ``(..., 4, 4)`` → twists ``(..., 6)`` ``[rho, phi]``."""
    X = np.asarray(X, dtype=np.float64)
    if X.shape[-2:] != (4, 4):
        raise ValueError(f"vee needs (..., 4, 4) matrices, got shape {X.shape}")
    phi = np.stack([X[..., 2, 1], X[..., 0, 2], X[..., 1, 0]], axis=-1)
    return np.concatenate([X[..., :3, 3], phi], axis=-1)


def _check_twist(xi: ArrayLike) -> NDArray[np.float64]:
    xi = np.asarray(xi, dtype=np.float64)
    if xi.shape[-1] != 6:
        raise ValueError(f"twists need last dimension 6 [rho_x, rho_y, rho_z, phi_x, phi_y, phi_z], got shape {xi.shape}")
    return xi


def _coefficients(th2: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """``sin t / t``, ``(1 - cos t) / t^2`` and ``(t - sin t) / t^3`` for ``t^2 = th2``, stable at 0."""
    th = np.sqrt(th2)
    small = th < _SMALL
    ts = np.where(small, 1.0, th)
    t2 = np.where(small, 1.0, th2)
    th4 = th2 * th2
    th6 = th4 * th2
    a = np.where(small, 1.0 - th2 / 6.0 + th4 / 120.0 - th6 / 5040.0, np.sin(ts) / ts)
    # 1 - cos t = 2 sin^2(t/2): no cancellation for small t
    b = np.where(small, 0.5 - th2 / 24.0 + th4 / 720.0 - th6 / 40320.0, 2.0 * np.sin(0.5 * ts) ** 2 / t2)
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0 + th4 / 5040.0 - th6 / 362880.0, (ts - np.sin(ts)) / (t2 * ts))
    return a, b, c


def so3_exp_minus_identity(phi: ArrayLike) -> NDArray[np.float64]:
    """``exp(phi^) - I`` ``(..., 3, 3)`` computed without forming ``I`` (no cancellation for small ``phi``)."""
    phi = np.asarray(phi, dtype=np.float64)
    a, b, _ = _coefficients(np.einsum("...i,...i->...", phi, phi))
    K = skew(phi)
    return a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_exp(phi: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``(..., 3, 3)`` from rotation vectors ``(..., 3)`` (rad), Rodrigues' formula."""
    return so3_exp_minus_identity(phi) + np.eye(3)


def so3_left_jacobian(phi: ArrayLike) -> NDArray[np.float64]:
    """Left Jacobian ``J(phi) = I + (1-cos t)/t^2 phi^ + (t - sin t)/t^3 phi^2`` ``(..., 3, 3)``."""
    phi = np.asarray(phi, dtype=np.float64)
    _, b, c = _coefficients(np.einsum("...i,...i->...", phi, phi))
    K = skew(phi)
    return np.eye(3) + b[..., None, None] * K + c[..., None, None] * (K @ K)


def so3_left_jacobian_inv(phi: ArrayLike) -> NDArray[np.float64]:
    """Inverse left Jacobian ``(..., 3, 3)``; valid for angles below ``2 pi``."""
    phi = np.asarray(phi, dtype=np.float64)
    th2 = np.einsum("...i,...i->...", phi, phi)
    th = np.sqrt(th2)
    small = th < _SMALL
    ts = np.where(small, 1.0, th)
    # (1/t^2) (1 - (t/2) cot(t/2)), Taylor 1/12 + t^2/720 + t^4/30240 near 0.
    d = np.where(
        small,
        1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0 + th2**3 / 1209600.0,
        (1.0 - 0.5 * ts / np.tan(0.5 * ts)) / np.where(small, 1.0, th2),
    )
    K = skew(phi)
    return np.eye(3) - 0.5 * K + d[..., None, None] * (K @ K)


def so3_log(C: ArrayLike) -> NDArray[np.float64]:
    """Rotation vectors ``(..., 3)`` (rad, angle in ``[0, pi]``) of rotation matrices ``(..., 3, 3)``.

    Accurate everywhere, including near ``pi`` where the antisymmetric part vanishes: there the
    axis is taken from the symmetric part ``(C + C^T)/2 - cos(t) I = (1 - cos t) a a^T``.
    """
    C = np.asarray(C, dtype=np.float64)
    if C.shape[-2:] != (3, 3):
        raise ValueError(f"so3_log needs (..., 3, 3) rotation matrices, got shape {C.shape}")
    v = 0.5 * np.stack([C[..., 2, 1] - C[..., 1, 2], C[..., 0, 2] - C[..., 2, 0], C[..., 1, 0] - C[..., 0, 1]], axis=-1)
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    c = 0.5 * (np.trace(C, axis1=-2, axis2=-1) - 1.0)
    th = np.arctan2(s, c)
    small = th < _SMALL_LOG
    ss = np.where(s > 0, s, 1.0)
    f = np.where(small, 1.0 + th * th / 6.0 + 7.0 * th**4 / 360.0, th / ss)
    out = f[..., None] * v
    near_pi = c < -0.9
    if np.any(near_pi):
        # Axis from the largest column of the symmetric part, sign from the antisymmetric part.
        S = 0.5 * (C + np.swapaxes(C, -1, -2)) - c[..., None, None] * np.eye(3)
        diag = np.diagonal(S, axis1=-2, axis2=-1)
        k = np.argmax(diag, axis=-1)
        idx = np.broadcast_to(k[..., None, None], S.shape[:-1] + (1,))
        col = np.take_along_axis(S, idx, axis=-1)[..., 0]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        sign = np.where(np.einsum("...i,...i->...", axis, v) < 0, -1.0, 1.0)
        out = np.where(near_pi[..., None], (sign * th)[..., None] * axis, out)
    return out


def se3_exp_parts(xi: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(exp(phi^) - I, J(phi) rho)`` for twists ``(..., 6)``: the two parts of ``exp(xi^) - I``.

    Used by the sigma-point propagation to get the *change* a perturbation makes to a point,
    ``(exp(xi^) - I) p = (C - I) p + J rho``, without the rounding of subtracting two
    large map-frame coordinates.
    """
    xi = _check_twist(xi)
    phi = xi[..., 3:]
    a, b, c = _coefficients(np.einsum("...i,...i->...", phi, phi))
    K = skew(phi)
    K2 = K @ K
    CmI = a[..., None, None] * K + b[..., None, None] * K2
    J = np.eye(3) + b[..., None, None] * K + c[..., None, None] * K2
    return CmI, np.einsum("...ij,...j->...i", J, xi[..., :3])


def se3_exp(xi: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous transforms ``exp(xi^)`` ``(..., 4, 4)`` of twists ``xi = [rho, phi]`` ``(..., 6)``."""
    CmI, Jr = se3_exp_parts(xi)
    T = np.zeros(CmI.shape[:-2] + (4, 4))
    T[..., :3, :3] = CmI + np.eye(3)
    T[..., :3, 3] = Jr
    T[..., 3, 3] = 1.0
    return T


def se3_log(T: ArrayLike) -> NDArray[np.float64]:
    """Twists ``(..., 6)`` ``[rho, phi]`` of homogeneous transforms ``(..., 4, 4)`` (rotation angle < ``2 pi``)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"se3_log needs (..., 4, 4) transforms, got shape {T.shape}")
    phi = so3_log(T[..., :3, :3])
    rho = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(phi), T[..., :3, 3])
    return np.concatenate([rho, phi], axis=-1)


def se3_adjoint(T: ArrayLike) -> NDArray[np.float64]:
    """Adjoint ``(..., 6, 6)`` ``[[C, t^ C], [0, C]]`` of transforms ``(..., 4, 4)``: ``T exp(xi^) T^-1 = exp((Ad xi)^)``."""
    T = np.asarray(T, dtype=np.float64)
    C = T[..., :3, :3]
    A = np.zeros(T.shape[:-2] + (6, 6))
    A[..., :3, :3] = C
    A[..., 3:, 3:] = C
    A[..., :3, 3:] = skew(T[..., :3, 3]) @ C
    return A
