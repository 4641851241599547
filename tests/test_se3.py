"""Tests of auvgp_env.sim.se3: closed-form SE(3)/SO(3) maps against scipy.linalg.expm and their own inverses."""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from auvgp_env.sim import se3


def _random_twists(rng, n, max_angle=3.0, trans=50.0):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, max_angle, n)
    return np.c_[rng.normal(size=(n, 3)) * trans, axis * angle[:, None]]


def test_exp_matches_scipy_expm_over_all_angle_scales():
    rng = np.random.default_rng(0)
    xi = _random_twists(rng, 400)
    # angles around the 1e-2 rad series/closed-form switch, small ones, and tiny ones (identity limit)
    xi[100:200, 3:] *= 1e-2 / 1.5
    xi[200:300, 3:] *= 1e-4
    xi[300:, 3:] *= 1e-9
    ours = se3.se3_exp(xi)
    ref = np.stack([scipy.linalg.expm(se3.hat(x)) for x in xi])
    # expm is accurate to ~1e-15 relative; translations are up to ~150 m here, so 1e-12 m absolute
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_exp_of_zero_is_exactly_identity_and_parts_are_exactly_zero():
    assert np.array_equal(se3.se3_exp(np.zeros(6)), np.eye(4))
    CmI, Jr = se3.se3_exp_parts(np.zeros((5, 6)))
    assert not np.any(CmI) and not np.any(Jr)


def test_exp_parts_equal_exp_minus_identity():
    rng = np.random.default_rng(1)
    xi = _random_twists(rng, 100)
    CmI, Jr = se3.se3_exp_parts(xi)
    T = se3.se3_exp(xi)
    np.testing.assert_allclose(CmI + np.eye(3), T[:, :3, :3], atol=1e-15)
    np.testing.assert_allclose(Jr, T[:, :3, 3], atol=1e-13)


def test_log_inverts_exp_up_to_near_pi():
    rng = np.random.default_rng(2)
    xi = _random_twists(rng, 500, max_angle=np.pi - 1e-6)
    # 1e-9: the log near pi loses ~sqrt(eps) relative accuracy in the axis; elsewhere it is ~1e-14
    np.testing.assert_allclose(se3.se3_log(se3.se3_exp(xi)), xi, atol=1e-9)
    small = _random_twists(rng, 100, max_angle=1e-5)
    np.testing.assert_allclose(se3.se3_log(se3.se3_exp(small)), small, atol=1e-13)


def test_so3_log_at_and_near_pi():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for angle in (np.pi, np.pi - 1e-8, np.pi - 1e-3):
        phi = se3.so3_log(se3.so3_exp(axis * angle))
        R_back = se3.so3_exp(phi)
        np.testing.assert_allclose(R_back, se3.so3_exp(axis * angle), atol=1e-12)
        assert abs(np.linalg.norm(phi) - angle) < 1e-9


def test_left_jacobian_inverse_and_derivative():
    rng = np.random.default_rng(3)
    phi = _random_twists(rng, 50, max_angle=3.0)[:, 3:]
    J = se3.so3_left_jacobian(phi)
    np.testing.assert_allclose(J @ se3.so3_left_jacobian_inv(phi), np.broadcast_to(np.eye(3), J.shape), atol=1e-12)
    # J is the left Jacobian: exp((phi + d)^) ~ exp((J d)^) exp(phi^)
    d = 1e-7 * rng.normal(size=3)
    lhs = se3.so3_exp(phi[0] + d)
    rhs = se3.so3_exp(J[0] @ d) @ se3.so3_exp(phi[0])
    assert np.abs(lhs - rhs).max() < 1e-13  # second-order remainder ~ |d|^2 = 1e-14


def test_adjoint_conjugation():
    rng = np.random.default_rng(4)
    T = se3.se3_exp(_random_twists(rng, 20))
    xi = _random_twists(rng, 20, max_angle=1.0)
    lhs = T @ se3.se3_exp(xi) @ np.linalg.inv(T)
    rhs = se3.se3_exp(np.einsum("nij,nj->ni", se3.se3_adjoint(T), xi))
    np.testing.assert_allclose(lhs, rhs, atol=1e-10)


@given(arrays(np.float64, (6,), elements=st.floats(-3.0, 3.0)))
def test_exp_is_a_rigid_transform(xi):
    T = se3.se3_exp(xi * np.array([10, 10, 10, 0.5, 0.5, 0.5]))
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert abs(np.linalg.det(R) - 1.0) < 1e-13
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_hat_vee_roundtrip_and_bad_shapes():
    xi = np.arange(12.0).reshape(2, 6)
    np.testing.assert_array_equal(se3.vee(se3.hat(xi)), xi)
    with pytest.raises(ValueError, match="last dimension 6"):
        se3.se3_exp(np.zeros(5))
    with pytest.raises(ValueError, match="4, 4"):
        se3.se3_log(np.eye(3))
    with pytest.raises(ValueError, match="last dimension 3"):
        se3.skew(np.zeros(4))


def test_same_convention_as_pypose():
    """pypose's se3 Exp uses the same [rho, phi] ordering and left Jacobian (see docs/uncertainty.md)."""
    pp = pytest.importorskip("pypose")
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(5)
    xi = _random_twists(rng, 200)
    ref = pp.se3(torch.from_numpy(xi)).Exp().matrix().numpy()
    np.testing.assert_allclose(se3.se3_exp(xi), ref, atol=1e-10)
