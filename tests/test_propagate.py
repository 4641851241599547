"""Tests of auvgp_env.uncertainty.{sigma_points,cholesky,inputs,propagate}: sigma-point propagation vs brute-force
Monte Carlo, fast vs generic path, zero noise, PSD, repair/skip counting, bad input, the UI dataset file,
propagate_mission and the CLI (one file: they share the synthetic tracks and missions below)."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auvgp_env.cli import main
from auvgp_env.limits import ResourceLimitError
from auvgp_env.sim.dead_reckoning import DRNoise, corrupt_odometry, integrate_odometry, odometry_from_poses
from auvgp_env.sim.geometry import georeference, rotation_matrix
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.uncertainty import ekf
from auvgp_env.uncertainty import propagate as U
from auvgp_env.uncertainty import sigma_points as S
from auvgp_env.uncertainty.cholesky import robust_cholesky
from auvgp_env.uncertainty.inputs import UncertainInputs, default_ui_path

MOUNT_XYZ = (0.8, 0.0, -0.3)
MOUNT_RPY = (0.01, -0.02, 0.03)


def _beams(rng, T, B, r=(20.0, 60.0)):
    th = np.linspace(-1.0, 1.0, B)[None, :] + 0.01 * rng.normal(size=(T, B))
    rng_ = rng.uniform(*r, size=(T, B))
    return np.stack([0.5 * rng.normal(size=(T, B)), rng_ * np.sin(th), -rng_ * np.cos(th)], axis=-1)


def _poses(rng, T, spread=500.0):
    return np.c_[
        rng.uniform(-spread, spread, (T, 2)), rng.uniform(-30, -10, (T, 1)), 0.05 * rng.normal(size=(T, 2)), rng.uniform(-3, 3, (T, 1))
    ]


def _realistic_W(rng, poses, scale=1.0):
    """W = J P J^T from an Euler-state covariance like the EKF's (metres, ~1e-2 rad yaw), with correlations."""
    W = []
    for p in poses:
        sd = np.array([2.0, 2.0, 0.1, 1e-3, 1e-3, 1e-2]) * rng.uniform(0.5, 1.5, 6) * scale
        Cr = np.eye(6)
        Cr[0, 5] = Cr[5, 0] = 0.5
        Cr[1, 5] = Cr[5, 1] = -0.3
        J = ekf.euler_to_twist_jacobian(p)
        W.append(J @ (Cr * np.outer(sd, sd)) @ J.T)
    W = np.array(W)
    return 0.5 * (W + np.swapaxes(W, 1, 2))


def _base(beams_sensor):
    R_m = rotation_matrix(*MOUNT_RPY)
    return beams_sensor @ R_m.T + np.asarray(MOUNT_XYZ)


def test_sigma_weights_and_kappa_zero():
    w0, w = S.sigma_weights(0.0)
    assert w0 == 0.0 and w == pytest.approx(1 / 18)  # p_0 drops out, 2L = 18 points of weight 1/(2L)
    w0, w = S.sigma_weights(3.0)
    assert w0 + 18 * w == pytest.approx(1.0) and w0 == pytest.approx(0.25)
    with pytest.raises(ValueError, match="kappa"):
        S.sigma_weights(-1.0)


@pytest.mark.parametrize("kappa", [0.0, 2.0])
def test_unscented_matches_brute_force_monte_carlo(kappa):
    """Random poses, beams and covariances, 40,000 samples of N(0, Xi) through exp map + MBES model."""
    rng = np.random.default_rng(10)
    n = 8
    poses = _poses(rng, n)
    W = _realistic_W(rng, poses)
    beams = _beams(rng, n, 1)
    Om = S.beam_noise_covariance(beams[:, 0], MOUNT_RPY, 0.05, np.deg2rad(0.1))
    ui = S.propagate_beams(poses, W, beams, mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY, kappa=kappa)
    Xi = np.zeros((n, 9, 9))
    Xi[:, :6, :6] = W
    Xi[:, 6:, 6:] = Om
    m, c = S.monte_carlo_moments(poses, Xi, _base(beams[:, 0]), 40_000, rng=1)
    # Mean: the spread is metres, but antithetic MC cancels first-order noise; the UT mean agrees to
    # third order in the noise, so 1 mm (issue requirement) holds with margin (~0.3 mm observed).
    assert np.abs(ui.mean - m).max() < 1e-3
    # Covariance: MC sampling noise ~sqrt(2/40000) ~ 0.7 % per entry; 5 % is the bound.
    rel = np.linalg.norm(ui.cov - c, axis=(1, 2)) / np.linalg.norm(c, axis=(1, 2))
    assert rel.max() < 0.05, rel
    assert ui.stats["n_beams"] == n and ui.stats["n_repaired"] == 0


def test_generic_full_covariance_path_matches_monte_carlo_with_cross_terms():
    rng = np.random.default_rng(11)
    n = 6
    poses = _poses(rng, n)
    W = _realistic_W(rng, poses)
    beams = _beams(rng, n, 1)
    Om = S.beam_noise_covariance(beams[:, 0], MOUNT_RPY, 0.05, np.deg2rad(0.1))
    Xi = np.zeros((n, 9, 9))
    Xi[:, :6, :6] = W
    Xi[:, 6:, 6:] = Om
    # a pose-patch cross-covariance (correlation 0.5 between x-translation and the first patch axis)
    Xi[:, 0, 6] = Xi[:, 6, 0] = 0.5 * np.sqrt(W[:, 0, 0] * Om[:, 0, 0])
    ui = S.propagate_beams(poses, None, beams, Xi=Xi[:, None], mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY)
    assert ui.stats["method"] == "generic"
    block = S.propagate_beams(poses, W, beams, Omega=Om[:, None], mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY)
    assert np.abs(ui.cov - block.cov).max() > 1e-4  # the cross term matters
    m, c = S.monte_carlo_moments(poses, Xi, _base(beams[:, 0]), 40_000, rng=2)
    assert np.abs(ui.mean - m).max() < 1e-3  # same bounds and reasons as above
    rel = np.linalg.norm(ui.cov - c, axis=(1, 2)) / np.linalg.norm(c, axis=(1, 2))
    assert rel.max() < 0.05


@pytest.mark.portability
def test_fast_and_generic_paths_give_identical_results():
    rng = np.random.default_rng(12)
    T, B = 30, 17
    poses = _poses(rng, T)
    W = _realistic_W(rng, poses)
    beams = _beams(rng, T, B)
    valid = rng.random((T, B)) > 0.15
    beams[~valid] = np.nan
    kw = dict(mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY, range_std=0.1, angular_std=0.003)
    fast = S.propagate_beams(poses, W, beams, valid, **kw)
    gen = S.propagate_beams(poses, W, beams, valid, method="generic", chunk_beams=50, **kw)
    np.testing.assert_array_equal(fast.ping_index, gen.ping_index)
    np.testing.assert_array_equal(fast.beam_index, gen.beam_index)
    # same formulas in a different evaluation order: agreement to round-off (cov up to ~1e2 m^2)
    np.testing.assert_allclose(fast.mean, gen.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.cov, gen.cov, rtol=1e-10, atol=1e-11)
    # georeference() on different batch shapes may differ in the last bit (BLAS blocking)
    np.testing.assert_allclose(fast.dr_points, gen.dr_points, rtol=0, atol=1e-12)
    # and the chunk size changes nothing
    small = S.propagate_beams(poses, W, beams, valid, chunk_beams=1, **kw)
    np.testing.assert_allclose(small.cov, fast.cov, rtol=1e-13, atol=1e-14)


def test_zero_noise_gives_exactly_zero_covariance_and_the_georeferenced_beam():
    rng = np.random.default_rng(13)
    T, B = 6, 9
    poses = _poses(rng, T)
    beams = _beams(rng, T, B)
    gt = poses + 0.1
    for method in ("fast", "generic"):
        ui = S.propagate_beams(
            poses, np.zeros((T, 6, 6)), beams, Omega=np.zeros((3, 3)), mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY,
            method=method, gt_poses=gt,
        )
        assert not np.any(ui.cov)  # exactly zero, not merely small
        np.testing.assert_array_equal(ui.mean, ui.dr_points)  # exactly the DR-georeferenced beam
        # ... which is georeference() of the same beams (last-bit differences between batch shapes only)
        geo = georeference(poses, beams, MOUNT_XYZ, MOUNT_RPY).reshape(-1, 3)
        np.testing.assert_allclose(ui.mean, geo, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ui.gt_points, georeference(gt, beams, MOUNT_XYZ, MOUNT_RPY).reshape(-1, 3), atol=1e-12)
        assert ui.stats["n_zero_noise"] == T * B and ui.stats["n_repaired"] == 0
        assert ui.stats["max_sigma_xy"] == 0.0


def test_zero_pose_noise_leaves_only_the_rotated_sonar_noise():
    rng = np.random.default_rng(14)
    poses = _poses(rng, 4)
    beams = _beams(rng, 4, 5)
    Om = S.beam_noise_covariance(beams, MOUNT_RPY, 0.05, 0.002)
    R = rotation_matrix(poses[:, 3], poses[:, 4], poses[:, 5])
    expect = np.einsum("tij,tbjk,tlk->tbil", R, Om, R).reshape(-1, 3, 3)
    for method in ("fast", "generic"):
        ui = S.propagate_beams(
            poses, np.zeros((4, 6, 6)), beams, Omega=Om, mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY, method=method
        )
        # linear in e: exact up to round-off of ~1e-2 m^2 entries
        np.testing.assert_allclose(ui.cov, expect, rtol=1e-12, atol=1e-16)
        # blockdiag(0, Omega) is singular but valid: the zero block is not a repair, and not "zero noise"
        assert ui.stats["n_zero_noise"] == 0 and ui.stats["n_repaired"] == 0


@given(
    seed=st.integers(0, 2**31 - 1),
    pose_scale=st.floats(1e-4, 3.0),
    range_std=st.floats(0.0, 1.0),
    angular_std=st.floats(0.0, 0.05),
    kappa=st.sampled_from([0.0, 1.0, 3.0]),
    cross=st.booleans(),
)
def test_covariances_are_symmetric_psd(seed, pose_scale, range_std, angular_std, kappa, cross):
    rng = np.random.default_rng(seed)
    T, B = 3, 4
    poses = _poses(rng, T)
    A = rng.normal(size=(T, 6, 6)) * pose_scale * np.array([1, 1, 1, 0.01, 0.01, 0.01])[:, None]
    W = A @ np.swapaxes(A, 1, 2)
    beams = _beams(rng, T, B)
    if cross:  # generic path with a random full 9x9 covariance per beam (pose-patch cross terms)
        G = rng.normal(size=(T, B, 9, 9)) * np.r_[[pose_scale] * 3, [0.01 * pose_scale] * 3, [range_std + 1e-3] * 3][:, None]
        ui = S.propagate_beams(poses, None, beams, Xi=G @ np.swapaxes(G, -1, -2), kappa=kappa)
    else:
        ui = S.propagate_beams(poses, W, beams, range_std=range_std, angular_std=angular_std, kappa=kappa)
    np.testing.assert_array_equal(ui.cov, np.swapaxes(ui.cov, 1, 2))
    lam = np.linalg.eigvalsh(ui.cov)
    # weighted sums of outer products with non-negative weights: PSD up to round-off of the entries
    assert np.all(lam >= -1e-12 * np.maximum(lam[:, -1:], 1e-30))
    assert np.all(ui.sigma_xy >= 0)


def test_round_off_negative_eigenvalue_is_repaired_and_counted():
    rng = np.random.default_rng(15)
    T, B = 5, 3
    poses = _poses(rng, T)
    W = _realistic_W(rng, poses)
    # make ping 2 rank-deficient with a -1e-15 (relative) eigenvalue, like round-off in an EKF
    w, V = np.linalg.eigh(W[2])
    w[0] = -1e-15 * w[-1]
    W[2] = (V * w) @ V.T
    W[2] = 0.5 * (W[2] + W[2].T)
    beams = _beams(rng, T, B)
    ui = S.propagate_beams(poses, W, beams)
    assert ui.stats["n_repaired_pings"] == 1 and ui.stats["n_repaired"] == B
    assert ui.stats["n_zero_noise"] == 0
    cov2 = ui.cov[ui.ping_index == 2]
    assert np.all(np.isfinite(cov2)) and np.all(np.linalg.eigvalsh(cov2) > 0)
    # the repair is tiny: same covariance as the unrepaired neighbourhood to ~1e-9 relative
    w[0] = 0.0
    W_psd = W.copy()
    W_psd[2] = (V * np.maximum(w, 1e-12 * w[-1])) @ V.T
    ref = S.propagate_beams(poses, 0.5 * (W_psd + np.swapaxes(W_psd, 1, 2)), beams)
    np.testing.assert_allclose(cov2, ref.cov[ref.ping_index == 2], rtol=1e-6)
    generic = S.propagate_beams(poses, W, beams, method="generic")
    assert generic.stats["n_repaired"] == B


def test_robust_cholesky_zero_rows_are_exact_and_not_repairs():
    rng = np.random.default_rng(19)
    A = rng.normal(size=(5, 4, 4))
    A = A @ np.swapaxes(A, 1, 2)
    A[:, 1, :] = A[:, :, 1] = 0.0  # an exactly-zero row/column in every matrix
    A[2] = 0.0  # and one all-zero matrix
    C, repaired, zero = robust_cholesky(A)
    assert not repaired.any() and zero.tolist() == [False, False, True, False, False]
    np.testing.assert_allclose(C @ np.swapaxes(C, 1, 2), A, atol=1e-12)
    assert not np.any(C[:, 1, :]) and not np.any(C[:, :, 1]) and not np.any(C[2])
    assert np.all(C == np.tril(C))


def test_clearly_indefinite_or_bad_covariance_is_rejected():
    rng = np.random.default_rng(16)
    poses = _poses(rng, 2)
    beams = _beams(rng, 2, 3)
    W = _realistic_W(rng, poses)
    bad = W.copy()
    bad[1] = -bad[1]
    with pytest.raises(ValueError, match="not positive semi-definite"):
        S.propagate_beams(poses, bad, beams)
    asym = W.copy()
    asym[0, 0, 1] += 1.0
    with pytest.raises(ValueError, match="symmetric"):
        S.propagate_beams(poses, asym, beams)
    nan = W.copy()
    nan[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        S.propagate_beams(poses, nan, beams)


def test_nan_beams_are_skipped_and_counted():
    rng = np.random.default_rng(17)
    T, B = 4, 6
    poses = _poses(rng, T)
    beams = _beams(rng, T, B)
    valid = np.ones((T, B), bool)
    valid[0, 1] = False
    beams[0, 1] = np.nan  # a no-return
    beams[2, 3, 0] = np.nan  # marked valid but NaN: skipped too, never propagated as NaN
    valid[3, 0] = False  # invalid but finite: respected
    ui = S.propagate_beams(poses, _realistic_W(rng, poses), beams, valid)
    assert ui.stats["n_skipped_nan"] == 3 and len(ui) == T * B - 3
    assert np.all(np.isfinite(ui.mean)) and np.all(np.isfinite(ui.cov))
    got = set(zip(ui.ping_index.tolist(), ui.beam_index.tolist()))
    assert (0, 1) not in got and (2, 3) not in got and (3, 0) not in got and (1, 5) in got
    # ping-major, beam-minor order
    assert np.all(np.diff(ui.ping_index * B + ui.beam_index) > 0)


def test_shape_mismatches_raise_clear_errors():
    rng = np.random.default_rng(18)
    poses = _poses(rng, 3)
    W = _realistic_W(rng, poses)
    beams = _beams(rng, 3, 4)
    with pytest.raises(ValueError, match=r"beams_sensor must have shape \(T, B, 3\)"):
        S.propagate_beams(poses, W, beams[:2])
    with pytest.raises(ValueError, match=r"W must have shape \(T, 6, 6\)"):
        S.propagate_beams(poses, W[:, :5, :5], beams)
    with pytest.raises(ValueError, match="valid must have shape"):
        S.propagate_beams(poses, W, beams, np.ones((3, 5), bool))
    with pytest.raises(ValueError, match="Omega must have shape"):
        S.propagate_beams(poses, W, beams, Omega=np.eye(2))
    with pytest.raises(ValueError, match="Xi must have shape"):
        S.propagate_beams(poses, None, beams, Xi=np.zeros((3, 6, 6)))
    with pytest.raises(ValueError, match="poses must have shape"):
        S.propagate_beams(poses[:, :5], W, beams)
    with pytest.raises(ValueError, match="method"):
        S.propagate_beams(poses, W, beams, method="slow")
    with pytest.raises(ValueError, match="give the pose covariance"):
        S.propagate_beams(poses, None, beams)


def test_beam_noise_covariance_is_range_along_and_angular_across():
    b = np.array([[0.0, 30.0, -40.0]])  # range 50 m
    Om = S.beam_noise_covariance(b, (0, 0, 0), range_std=0.05, angular_std=1e-3)[0]
    u = b[0] / 50.0
    assert u @ Om @ u == pytest.approx(0.05**2)
    lam = np.linalg.eigvalsh(Om)
    np.testing.assert_allclose(lam, [0.05**2, 0.05**2, 0.05**2], rtol=1e-12)  # 1e-3 rad * 50 m = 0.05 m
    Om2 = S.beam_noise_covariance(b, (0, 0, 0), range_std=0.05, angular_std=2e-3)[0]
    np.testing.assert_allclose(np.linalg.eigvalsh(Om2), [0.05**2, 0.1**2, 0.1**2], rtol=1e-12)
    # the mounting rotates the direction into the base frame
    Om3 = S.beam_noise_covariance(b, (0.0, 0.0, np.pi / 2), 0.05, 2e-3)[0]
    ub = rotation_matrix(0.0, 0.0, np.pi / 2) @ u
    assert ub @ Om3 @ ub == pytest.approx(0.05**2)


def _track(T=300, B=16, yaw_rate_std=2e-3, seed=0):
    """A synthetic straight survey leg: GT, noisy odometry, DR and flat-seabed beams."""
    rng = np.random.default_rng(seed)
    t = np.arange(T, dtype=float)
    gt = np.zeros((T, 6))
    gt[:, 0] = 1.5 * t
    gt[:, 1] = 20.0 * np.sin(t / 100.0)
    gt[:, 2] = -20.0
    gt[:, 5] = np.arctan2(0.2 * np.cos(t / 100.0), 1.5)
    odom_true = odometry_from_poses(gt, t)
    odom = corrupt_odometry(odom_true, rng, yaw_rate_std)
    dr = integrate_odometry(gt[0], odom, t)
    th = np.radians(np.linspace(-60, 60, B))
    r = 10.0 / np.cos(th)
    beams = np.broadcast_to(np.stack([np.zeros(B), r * np.sin(th), -r * np.cos(th)], -1), (T, B, 3)).copy()
    return t, gt, odom_true, odom, dr, beams


def test_sigma_grows_along_the_survey_as_dr_drift_grows():
    t, gt, _, odom, dr, beams = _track()
    W = ekf.ekf_dr_covariance(dr, odom, t, ekf.odometry_noise_covariance(2e-3), P0=np.full(6, 1e-8))
    ui = S.propagate_beams(dr, W, beams, range_std=0.05)
    sig = ui.sigma_xy.reshape(t.size, -1).mean(axis=1)
    quarters = sig.reshape(4, -1).mean(axis=1)
    assert np.all(np.diff(quarters) > 0)
    assert np.mean(np.diff(sig) > 0) > 0.95  # prediction-only EKF: (nearly) every ping grows
    assert sig[-1] > 10 * sig[5]


def _mission(tmp_path, yaw_rate_std=2e-3, with_yaw=True):
    t, gt, odom_true, odom, dr, beams = _track(T=120, B=8, yaw_rate_std=yaw_rate_std)
    T, B = beams.shape[:2]
    valid = np.ones((T, B), bool)
    valid[5, 2] = False
    beams[5, 2] = np.nan
    ranges = np.linalg.norm(beams, axis=-1)
    md = {"kind": "survey"}
    if with_yaw:
        md.update(yaw_rate_std=yaw_rate_std, dr_noise=DRNoise(yaw_rate_std=yaw_rate_std).to_dict())
    m = Mission(
        t=t, poses_gt=gt, poses_dr=dr, odometry=odom, odometry_true=odom_true, depth_attitude=gt[:, 2:5],
        beams=beams, ranges=ranges, valid=valid, section=np.zeros(T, np.int8),
        sonar=SonarConfig(n_beams=B, swath_deg=120.0, mount_xyz=MOUNT_XYZ), metadata=md,
    )
    path = tmp_path / "m.npz"
    m.save(path)
    return m, path


def test_propagate_mission_uses_the_mission_noise_level(tmp_path):
    m, _ = _mission(tmp_path)
    ui = U.propagate_mission(m)
    assert len(ui) == m.n_valid and ui.stats["n_skipped_nan"] == 1
    np.testing.assert_allclose(ui.dr_points, m.beams_map("dr")[m.valid])
    np.testing.assert_allclose(ui.gt_points, m.beams_map("gt")[m.valid])
    assert ui.metadata["Q_c_std"][5] == pytest.approx(2e-3)
    doubled = U.propagate_mission(m, U.PropagationConfig(process_noise_factor=2.0))
    assert doubled.stats["mean_sigma_xy"] > 1.5 * ui.stats["mean_sigma_xy"]
    m2, _ = _mission(tmp_path, with_yaw=False)
    with pytest.raises(ValueError, match="yaw_rate_std"):
        U.propagate_mission(m2)
    assert U.propagate_mission(m2, U.PropagationConfig(yaw_rate_std=2e-3)).stats == ui.stats


def test_ui_dataset_roundtrip_and_bad_files(tmp_path):
    m, _ = _mission(tmp_path)
    ui = U.propagate_mission(m)
    path = tmp_path / "ui.npz"
    ui.save(path)
    back = UncertainInputs.load(path)
    for name in ("mean", "cov", "dr_points", "gt_points", "ping_index", "beam_index"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ui, name))
    np.testing.assert_array_equal(back.cov_xy, ui.cov[:, :2, :2])
    assert back.stats == ui.stats and back.metadata["config"]["kappa"] == 0.0

    with pytest.raises(FileNotFoundError):
        UncertainInputs.load(tmp_path / "missing.npz")
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match="corrupted or truncated"):
        UncertainInputs.load(trunc)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["ui_json"][()]))
    header["schema_version"] = 99
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, **{**arrays, "ui_json": np.array(json.dumps(header))})
    with pytest.raises(ValueError, match="schema version 99"):
        UncertainInputs.load(wrong)
    mism = tmp_path / "mism.npz"
    np.savez(mism, **{**arrays, "cov": arrays["cov"][:-1]})
    with pytest.raises(ValueError, match="shape"):
        UncertainInputs.load(mism)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match="not a UI dataset"):
        UncertainInputs.load(other)
    plain = tmp_path / "plain.npy"
    np.save(plain, np.zeros(3))
    with pytest.raises(ValueError, match="plain .npy"):
        UncertainInputs.load(plain)
    lacking = tmp_path / "lacking.npz"
    np.savez(lacking, **{k: v for k, v in arrays.items() if k != "beam_index"})
    with pytest.raises(ValueError, match="lacks arrays"):
        UncertainInputs.load(lacking)


def test_cli_propagate(tmp_path, capsys):
    m, path = _mission(tmp_path)
    out = tmp_path / "out.npz"
    assert main(["propagate", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"beams: {m.n_valid} propagated" in text and "sigma_xy: mean" in text and "time:" in text
    ui = UncertainInputs.load(out)
    assert len(ui) == m.n_valid
    # default output beside the mission
    assert main(["propagate", str(path), "--kappa", "1.0"]) == 0
    assert UncertainInputs.load(default_ui_path(path)).stats["kappa"] == 1.0
    # bad input: one clear line, exit code 2
    assert main(["propagate", str(tmp_path / "nope.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["propagate", str(path), "--kappa", "-2"]) == 2


# ---------------------------------------------------------------------- issue 16
@pytest.mark.parametrize(("flag", "value"), [("--range-std", "-0.1"), ("--angular-std-deg", "-1"),
                                             ("--kappa", "nan"), ("--yaw-rate-std", "inf")])
def test_cli_refuses_negative_or_non_finite_noise(tmp_path, capsys, flag, value):
    """issue 16 defect 8: negative --range-std and --angular-std-deg were accepted (squared away)."""
    _, path = _mission(tmp_path)
    out = tmp_path / "out.npz"
    assert main(["propagate", str(path), "--out", str(out), flag, value]) == 2
    err = capsys.readouterr().err
    assert f"({flag}) must be a finite number >= 0" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_propagation_memory_guard(tmp_path, capsys):
    """issue 16 defect 6: the propagation's memory is estimated before allocating; --max-memory overrides."""
    m, path = _mission(tmp_path)
    assert U.propagation_nbytes(10, 1000, 4096) == pytest.approx(1000 * 384 + 10 * 1152 + 4096 * 4096)
    with pytest.raises(ResourceLimitError, match=f"propagating {m.n_valid} beams"):
        U.propagate_mission(m, max_memory="1K")
    out = tmp_path / "o.npz"
    assert main(["propagate", str(path), "--out", str(out), "--max-memory", "1K"]) == 2
    assert "--max-memory" in capsys.readouterr().err and not out.exists()
    with pytest.raises(ValueError, match="chunk_beams"):
        U.PropagationConfig(chunk_beams=0)
