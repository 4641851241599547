"""Tests of auvgp_env.sim.mission: point clouds, the train/validation split, subsets and the one-file format."""

import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from auvgp_env.sim.dead_reckoning import integrate_odometry
from auvgp_env.sim.geometry import georeference
from auvgp_env.sim.mission import MISSION_SCHEMA_VERSION, Mission
from auvgp_env.sim.simulate import simulate_survey
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain import Terrain


@pytest.fixture(scope="module")
def mission():
    x = np.arange(0.0, 301.0, 3.0)
    X, Y = np.meshgrid(x, x)
    ter = Terrain(-35.0 + 3.0 * np.sin(X / 40.0) * np.cos(Y / 55.0), x, x, name="wavy", metadata={"a": 1})
    return simulate_survey(ter, seed=3, yaw_rate_std=2e-3, altitude=12.0, sonar=SonarConfig(n_beams=16, swath_deg=120.0))


def test_fields_shapes_and_dtypes(mission):
    m = mission
    T, B = m.n_pings, m.n_beams
    assert B == 16 and T > 100
    for name, shape, dtype in [("t", (T,), np.float64), ("poses_gt", (T, 6), np.float64),
                               ("poses_dr", (T, 6), np.float64), ("odometry", (T, 6), np.float64),
                               ("odometry_true", (T, 6), np.float64), ("depth_attitude", (T, 3), np.float64),
                               ("beams", (T, B, 3), np.float64), ("ranges", (T, B), np.float64),
                               ("valid", (T, B), np.bool_), ("section", (T,), np.int8)]:
        a = getattr(m, name)
        assert a.shape == shape and a.dtype == dtype, name
    md = m.metadata
    assert md["kind"] == "survey" and md["schema_version"] == MISSION_SCHEMA_VERSION
    assert md["yaw_rate_std"] == 2e-3 and md["seed"] == 3 and md["terrain"]["name"] == "wavy"
    assert md["terrain"]["params"] == {"a": 1} and md["created_by"].startswith("auvgp-env")


def test_dr_is_the_integral_of_the_measured_odometry(mission):
    m = mission
    np.testing.assert_array_equal(integrate_odometry(m.poses_dr[0], m.odometry, m.t), m.poses_dr)
    # Noise only on the yaw rate (paper protocol): other components equal the truth exactly.
    np.testing.assert_array_equal(m.odometry[:, :5], m.odometry_true[:, :5])
    assert np.std(m.odometry[1:, 5] - m.odometry_true[1:, 5]) == pytest.approx(2e-3, rel=0.15)
    assert m.dr_drift()[-1] > 0.1  # 2e-3 rad/s over ~1000 s drifts metres
    # Depth/attitude sensors: truth plus small noise (default 0.05 m and 5e-4 rad).
    resid = m.depth_attitude - m.poses_gt[:, 2:5]
    assert np.std(resid[:, 0]) == pytest.approx(0.05, rel=0.15)
    assert np.std(resid[:, 1:]) == pytest.approx(5e-4, rel=0.15)


def test_point_clouds_and_split(mission):
    m = mission
    train, val = m.split()
    assert train.any() and val.any() and not np.any(train & val) and np.all(train | val)
    pts, pi, bi = m.point_cloud("gt", return_index=True)
    assert pts.shape == (m.n_valid, 3)
    np.testing.assert_array_equal(m.valid[pi, bi], True)
    full = m.beams_map("gt")
    np.testing.assert_array_equal(pts, full[pi, bi])
    np.testing.assert_allclose(full, georeference(m.poses_gt, m.beams), atol=0)  # zero mounting here
    tr_pts, tr_pi, _ = m.point_cloud("dr", subset="train", return_index=True)
    va_pts = m.point_cloud("dr", subset="validation")
    assert tr_pts.shape[0] + va_pts.shape[0] == m.n_valid
    assert np.all(train[tr_pi])
    # The centre section lies in the middle of the survey: its mean xy is close to the survey centre.
    va_gt = m.point_cloud("gt", subset="validation")
    assert np.linalg.norm(va_gt[:, :2].mean(0) - [150, 150]) < 20.0
    with pytest.raises(ValueError, match="source"):
        m.point_cloud("xx")
    with pytest.raises(ValueError, match="subset"):
        m.point_cloud("gt", subset="test")


def test_subset(mission):
    train, val = mission.split()
    s = mission.subset(val)
    assert s.n_pings == int(val.sum()) and np.all(s.section == 1)
    np.testing.assert_array_equal(s.beams, mission.beams[val])
    with pytest.raises(ValueError, match="shape"):
        mission.subset(np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="no pings"):
        mission.subset(np.zeros(mission.n_pings, dtype=bool))


def test_save_load_exact_round_trip(mission, tmp_path):
    p = tmp_path / "m.mission"  # any name: the file is written at exactly this path
    mission.save(p)
    assert p.exists()
    back = Mission.load(p)
    for name in ["t", "poses_gt", "poses_dr", "odometry", "odometry_true", "depth_attitude", "beams", "ranges",
                 "valid", "section"]:
        a, b = getattr(mission, name), getattr(back, name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
    assert back.sonar == mission.sonar and back.metadata == mission.metadata
    assert back.equals(mission)


def test_load_errors(mission, tmp_path):
    good = tmp_path / "good.npz"
    mission.save(good)
    with pytest.raises(FileNotFoundError):
        Mission.load(tmp_path / "missing.npz")
    # Truncated file.
    data = good.read_bytes()
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupted or truncated"):
        Mission.load(trunc)
    # Garbage bytes.
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all" * 10)
    with pytest.raises(ValueError, match="corrupted|truncated"):
        Mission.load(junk)
    # A plain .npy array.
    npy = tmp_path / "a.npy"
    np.save(npy, np.arange(3))
    with pytest.raises(ValueError, match="plain .npy"):
        Mission.load(npy)
    # A non-mission npz.
    other = tmp_path / "other.npz"
    np.savez(other, a=np.arange(3))
    with pytest.raises(ValueError, match="not a mission"):
        Mission.load(other)
    # Another schema version: rewrite the header.
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["mission_json"][()]))
    header["schema_version"] = 99
    arrays["mission_json"] = np.array(json.dumps(header))
    v99 = tmp_path / "v99.npz"
    np.savez(v99, **arrays)
    with pytest.raises(ValueError, match="schema version 99"):
        Mission.load(v99)
    # A missing array member.
    del arrays["beams"]
    header["schema_version"] = MISSION_SCHEMA_VERSION
    arrays["mission_json"] = np.array(json.dumps(header))
    nob = tmp_path / "nobeams.npz"
    np.savez(nob, **arrays)
    with pytest.raises(ValueError, match="beams"):
        Mission.load(nob)
    # A damaged member inside a valid zip.
    bad = tmp_path / "badmember.npz"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "ranges.npy":
                payload = payload[:100]
            zout.writestr(item, payload)
    with pytest.raises(ValueError, match="corrupted|inconsistent"):
        Mission.load(bad)


def test_constructor_validation(mission):
    kw = {name: getattr(mission, name) for name in ["t", "poses_gt", "poses_dr", "odometry", "odometry_true",
                                                     "depth_attitude", "beams", "ranges", "valid", "section"]}
    kw["ranges"] = kw["ranges"][:, :3]
    with pytest.raises(ValueError, match="ranges"):
        Mission(**kw, sonar=mission.sonar)
    kw["ranges"] = mission.ranges
    with pytest.raises(ValueError, match="JSON"):
        Mission(**kw, sonar=mission.sonar, metadata={"x": object()})


# ---------------------------------------------------------------------- issue 16: validation
def _fields(m):
    return {name: getattr(m, name).copy() for name in ("t", "poses_gt", "poses_dr", "odometry", "odometry_true",
                                                       "depth_attitude", "beams", "ranges", "valid", "section")}


@pytest.mark.parametrize(("name", "value", "match"), [
    ("poses_gt", np.inf, r"'poses_gt' must be finite, but row 5"),
    ("poses_dr", np.nan, r"'poses_dr' must be finite, but row 5"),
    ("odometry", -np.inf, r"'odometry' must be finite, but row 5"),
    ("t", np.nan, r"'t' must be finite, but row 5"),
])
def test_non_finite_poses_refused_with_array_and_row(mission, name, value, match):
    """issue 16 defect 8: inf poses gave "PF RMSE inf m" / reward -inf, NaN DR was accepted."""
    kw = _fields(mission)
    kw[name][5] = value
    with pytest.raises(ValueError, match=match):
        Mission(**kw, sonar=mission.sonar)


def test_complex_arrays_refused_not_truncated(mission):
    """issue 16 defect 8: complex arrays were truncated with only a ComplexWarning."""
    kw = _fields(mission)
    kw["poses_dr"] = kw["poses_dr"] + 1j
    with pytest.raises(ValueError, match="poses_dr.*complex"):
        Mission(**kw, sonar=mission.sonar)
    kw = _fields(mission)
    kw["valid"] = kw["valid"].astype(complex)
    with pytest.raises(ValueError, match="'valid' must be a bool array"):
        Mission(**kw, sonar=mission.sonar)


def test_unknown_section_refused(mission):
    """issue 16 defect 8: section=7 was accepted."""
    kw = _fields(mission)
    kw["section"][4] = 7
    with pytest.raises(ValueError, match=r"'section' must be 0 .* or 1 .*ping 4 has 7"):
        Mission(**kw, sonar=mission.sonar)


def test_nan_beams_stay_allowed(mission):
    """No-return beams are NaN by convention and injected faults may put inf there: not refused."""
    kw = _fields(mission)
    kw["beams"][0, 0] = np.inf
    kw["ranges"][0, 1] = np.nan
    Mission(**kw, sonar=mission.sonar)


def test_mission_nbytes_scales_with_pings_and_beams():
    from auvgp_env.sim.mission import mission_nbytes

    assert mission_nbytes(1000, 256) == pytest.approx(1000 * (256 * 66 + 672))
    assert mission_nbytes(1e12, 1e7) > 1e20  # float: no overflow on absurd requests


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hnp.arrays(st.sampled_from([np.float64, np.complex128, np.int8, np.float32]),
                  hnp.array_shapes(min_dims=1, max_dims=3, max_side=8)),
       st.sampled_from(["poses_gt", "poses_dr", "t", "section", "beams", "valid"]))
def test_mission_validation_raises_only_valueerror(mission, arr, name):
    """Property: any replacement array (NaN, inf, complex, wrong shape) -> a Mission or a ValueError, never
    another exception; an accepted one has finite poses and known sections."""
    kw = _fields(mission.subset(np.arange(4)))
    kw[name] = arr
    try:
        m = Mission(**kw, sonar=mission.sonar)
    except ValueError:
        return
    assert np.all(np.isfinite(m.poses_dr)) and np.all(np.isfinite(m.t)) and set(np.unique(m.section)) <= {0, 1}
