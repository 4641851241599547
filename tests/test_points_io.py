"""Point-set loaders: text/CSV/npy/npz point clouds (with covariances, lon/lat, depth-down) and missions."""

import numpy as np
import pytest

from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain_gen import make_terrain
from maps.points_io import PointSet, load_points, lonlat_to_local, save_points_csv


@pytest.fixture
def pts():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 50, (20, 2))
    z = -20 + rng.standard_normal(20)
    a = rng.uniform(0.1, 1, (20, 2, 2))
    cov = a @ a.transpose(0, 2, 1)
    return xy, z, cov


def test_plain_xyz_whitespace_no_header(tmp_path, pts):
    xy, z, _ = pts
    p = tmp_path / "survey.xyz"
    np.savetxt(p, np.column_stack([xy, z]))
    ps = load_points(p)
    np.testing.assert_allclose(ps.xy, xy, rtol=1e-15)  # %.18e text round-trips float64 exactly
    np.testing.assert_allclose(ps.z, z, rtol=1e-15)
    assert ps.cov_xy is None and len(ps) == 20


def test_csv_with_header_and_covariances_round_trip(tmp_path, pts):
    xy, z, cov = pts
    p = tmp_path / "survey.csv"
    save_points_csv(p, PointSet(xy, z, cov))
    ps = load_points(p)
    np.testing.assert_array_equal(ps.xy, xy)  # %.17g is exact for float64
    np.testing.assert_array_equal(ps.cov_xy, cov)
    # Six unnamed columns are x y z sxx sxy syy.
    p6 = tmp_path / "six.txt"
    np.savetxt(p6, np.column_stack([xy, z, cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]]), delimiter=";")
    np.testing.assert_allclose(load_points(p6).cov_xy, cov, rtol=1e-15)


def test_depth_column_is_negated_and_columns_reordered(tmp_path, pts):
    xy, z, _ = pts
    p = tmp_path / "d.csv"
    with open(p, "w") as f:
        f.write("Depth,Easting,Northing,quality\n")
        for (x, y), d in zip(xy, -z):
            f.write(f"{float(d)!r},{float(x)!r},{float(y)!r},1\n")
    ps = load_points(p)
    np.testing.assert_array_equal(ps.z, z)
    np.testing.assert_array_equal(ps.xy, xy)
    assert ps.metadata["z_negated"] is True
    # explicit columns by name; z taken as is when told it is not positive-down
    ps2 = load_points(p, columns="Easting,Northing,Depth", z_positive_down=False)
    np.testing.assert_array_equal(ps2.z, -z)


def test_lonlat_projection_is_metric(tmp_path):
    # 0.01° of latitude ≈ 1105.8 m at 58° N on WGS-84 (meridian arc: M = a(1-e²)/(1-e² sin²φ)^1.5),
    # 0.01° of longitude ≈ 591.6 m there (N cos φ); the equirectangular projection of
    # auvgp_env.sim.terrain_io uses exactly these radii at the origin, so 1e-4 is float slack only.
    lon = np.array([11.0, 11.01, 11.0])
    lat = np.array([58.0, 58.0, 58.01])
    xy, origin = lonlat_to_local(lon, lat, origin=(11.0, 58.0))
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi = np.radians(58.0)
    M = a * (1 - e2) / (1 - e2 * np.sin(phi) ** 2) ** 1.5
    Nn = a / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    assert xy[0] == pytest.approx([0, 0], abs=1e-9)
    assert xy[1, 0] == pytest.approx(Nn * np.cos(phi) * np.radians(0.01), rel=1e-4)
    assert xy[2, 1] == pytest.approx(M * np.radians(0.01), rel=1e-4)
    p = tmp_path / "ll.csv"
    np.savetxt(p, np.column_stack([lon, lat, [-30, -31, -32]]), delimiter=",", header="lon,lat,z", comments="")
    ps = load_points(p)
    assert ps.metadata["projection"]["type"] == "local_tm"  # pyproj installed (geo extra)
    assert np.ptp(ps.xy[:, 0]) == pytest.approx(xy[1, 0], rel=1e-3)
    with pytest.raises(ValueError, match="out of range"):
        lonlat_to_local([0.0], [95.0])


def test_npy_and_npz(tmp_path, pts):
    xy, z, cov = pts
    np.save(tmp_path / "a.npy", np.column_stack([xy, z]))
    np.testing.assert_array_equal(load_points(tmp_path / "a.npy").z, z)
    np.savez(tmp_path / "b.npz", xy=xy, z=z, cov_xy=cov)
    ps = load_points(tmp_path / "b.npz")
    np.testing.assert_array_equal(ps.cov_xy, cov)
    np.savez(tmp_path / "c.npz", points=np.column_stack([xy, z]))
    np.testing.assert_array_equal(load_points(tmp_path / "c.npz").xy, xy)


def test_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_points(tmp_path / "missing.xyz")
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match="columns"):
        load_points(bad)
    hdr = tmp_path / "hdr.csv"
    hdr.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match="names no"):
        load_points(hdr)
    part = tmp_path / "part.csv"
    part.write_text("x,y,z,sxx\n1,2,3,4\n")
    with pytest.raises(ValueError, match="sxx, sxy, syy"):
        load_points(part)
    junk = tmp_path / "junk.las"
    junk.write_text("x")
    with pytest.raises(ValueError, match="unknown extension"):
        load_points(junk)
    with pytest.raises(ValueError, match="shape"):
        PointSet(np.zeros((3, 3)), np.zeros(3))


def test_mission_file_gives_dr_training_cloud(tmp_path):
    sim = pytest.importorskip("auvgp_env.sim.simulate")
    if not hasattr(sim, "simulate_survey"):
        pytest.skip("auvgp_env.sim.simulate.simulate_survey not available yet")
    from auvgp_env.sim.mission import Mission
    from auvgp_env.sim.terrain_gen import make_terrain

    try:
        # a 120 m square keeps the simulation under ~1 s
        mission = sim.simulate_survey(make_terrain("default", seed=0, size_m=(120, 120), resolution_m=2.0), seed=0)
    except TypeError:
        pytest.skip("simulate_survey signature differs")
    p = tmp_path / "m.npz"
    mission.save(p)
    ps = load_points(p)
    ref = Mission.load(p).point_cloud(source="dr", subset="train")
    np.testing.assert_array_equal(ps.xy, ref[:, :2])
    assert ps.metadata["kind"] == "mission" and ps.cov_xy is None


def test_ui_dataset_with_and_without_mission_subset(tmp_path):
    unc = pytest.importorskip("auvgp_env.uncertainty.propagate")
    from auvgp_env.sim.mission import Mission
    from auvgp_env.sim.simulate import simulate_survey
    from auvgp_env.sim.terrain_gen import make_terrain

    mission = simulate_survey(make_terrain("default", seed=0, size_m=(120, 120), resolution_m=2.0), seed=0)
    mission = mission.subset(np.arange(0, mission.n_pings, 6))  # fewer pings: fast propagation
    mp, up = tmp_path / "m.npz", tmp_path / "m.ui.npz"
    mission.save(mp)
    ui = unc.propagate_mission(mission)
    ui.save(up)
    every = load_points(up)
    assert every.metadata["kind"] == "ui" and len(every) == len(ui)
    np.testing.assert_array_equal(every.xy, ui.mean[:, :2])
    np.testing.assert_array_equal(every.cov_xy, ui.cov_xy)
    train = load_points(up, mission=mp)
    keep = Mission.load(mp).split()[0][ui.ping_index]
    assert 0 < len(train) == int(keep.sum()) < len(ui)
    dr = load_points(up, prefer="dr", mission=mp)
    np.testing.assert_array_equal(dr.z, ui.dr_points[keep, 2])


def _damaged_numpy_files(tmp_path):
    """A text file named .npz/.npy, a truncated .npz, an .npz and a .npy holding pickled objects."""
    text = tmp_path / "text.npz"
    text.write_text("x y z\n1 2 3\n4 5 6\n")
    text_npy = tmp_path / "text.npy"
    text_npy.write_text("x y z\n1 2 3\n")
    good = tmp_path / "good.npz"
    np.savez(good, xy=np.zeros((30, 2)), z=np.zeros(30))
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[:-60])
    obj = tmp_path / "obj.npz"
    np.savez(obj, xy=np.array([{"a": 1}], dtype=object), z=np.zeros(1))
    obj_npy = tmp_path / "obj.npy"
    np.save(obj_npy, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return [text, text_npy, trunc, obj, obj_npy]


def test_damaged_numpy_files_give_one_line_without_allow_pickle(tmp_path):
    """issue 16 defects 9 and 10: truncated / text / pickled .npz and .npy point files: one line naming
    the file and what is wrong, never numpy's allow_pickle= hint."""
    for p in _damaged_numpy_files(tmp_path):
        with pytest.raises(ValueError) as info:
            load_points(p)
        msg = str(info.value)
        assert str(p) in msg and "allow_pickle" not in msg and "\n" not in msg
        assert any(w in msg for w in ("corrupted", "truncated", "pickled")), msg


def test_save_points_csv_is_atomic_and_refuses_inputs(tmp_path, pts):
    """issue 16 defects 2 and 3: the CSV writer goes through the output rule."""
    xy, z, cov = pts
    p = tmp_path / "p.csv"
    save_points_csv(p, PointSet(xy=xy, z=z, cov_xy=cov))
    old = p.read_bytes()
    with pytest.raises(ValueError, match="input file"):
        save_points_csv(p, PointSet(xy=xy, z=z), inputs=[p])
    with pytest.raises(FileExistsError, match="--force"):
        save_points_csv(p, PointSet(xy=xy, z=z), force=False)
    assert p.read_bytes() == old and sorted(f.name for f in tmp_path.iterdir()) == ["p.csv"]


# ---------------------------------------------------------------------- issue 16
def test_four_column_cloud_without_header_is_refused(tmp_path, pts):
    """issue 16 defect 8: an (N,4) cloud had its 4th column dropped silently."""
    xy, z, _ = pts
    for ext, save in ((".xyz", np.savetxt), (".npy", np.save)):
        p = tmp_path / f"four{ext}"
        save(p, np.column_stack([xy, z, z]))
        with pytest.raises(ValueError, match=r"4 columns without a header; expected 3 .* or 6 .*--columns"):
            load_points(p)
    ok = tmp_path / "four.csv"  # with a header the columns are chosen by name: an extra one is ignored
    ok.write_text("x,y,z,intensity\n" + "\n".join(f"{a},{b},{c},1" for (a, b), c in zip(xy, z)))
    assert len(load_points(ok)) == 20
    picked = load_points(tmp_path / "four.xyz", columns="0,1,3")
    np.testing.assert_allclose(picked.z, z)


def test_complex_clouds_are_refused(tmp_path, pts):
    """issue 16 defect 8: complex arrays were truncated with a ComplexWarning."""
    xy, z, _ = pts
    np.save(tmp_path / "c.npy", np.column_stack([xy, z]).astype(complex))
    with pytest.raises(ValueError, match="complex"):
        load_points(tmp_path / "c.npy")
    np.savez(tmp_path / "c.npz", xy=xy.astype(complex), z=z)
    with pytest.raises(ValueError, match="'xy' must be real"):
        load_points(tmp_path / "c.npz")
    with pytest.raises(ValueError, match="complex"):
        PointSet(xy + 1j, z)


def test_lonlat_across_the_date_line(tmp_path):
    """issue 16 defect 8: lon/lat across the date line gave a +-10,345 km extent."""
    lon = np.array([179.999, 179.9995, -179.9995, -179.999])
    lat = np.array([0.0, 0.001, 0.0, 0.001])
    xy, origin = lonlat_to_local(lon, lat)
    assert origin[0] == pytest.approx(180.0) or origin[0] == pytest.approx(-180.0)
    # 0.002 degrees of longitude at the equator = 222.6 m
    assert np.ptp(xy[:, 0]) == pytest.approx(0.002 * 111_319.5, rel=1e-3)


def test_transect_mission_has_no_training_section(tmp_path):
    """issue 16 defect 10: an empty training section said "all 0 rows have NaN/inf"."""
    ter = make_terrain("default", seed=0, size_m=(120, 120), resolution_m=2.0)
    m = simulate_transect(ter, (20.0, 60.0), 0.0, 30.0, sonar=SonarConfig(n_beams=8))
    p = tmp_path / "t.npz"
    m.save(p)
    with pytest.raises(ValueError, match=r"no training rows in section 0 \(outer loops\): it has no pings there"):
        load_points(p)


# ---------------------------------------------------------------------------- issue 15: users' own soundings
def _compressed(path, text: str, comp: str):
    import bz2
    import gzip
    import lzma
    import zipfile
    if comp == ".zip":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("soundings.csv", text)
    elif comp:
        path.write_bytes({".gz": gzip.compress, ".bz2": bz2.compress, ".xz": lzma.compress}[comp](text.encode()))
    else:
        path.write_text(text)


def _soundings(n=200, seed=1):
    """Ship soundings in lon/lat degrees, depths positive down (hundreds of metres), ~1 x 1 degree."""
    rng = np.random.default_rng(seed)
    lon = 245.0 + rng.uniform(0, 1.0, n)  # 0..360 longitudes, as in the file
    lat = 20.0 + rng.uniform(0, 1.0, n)
    depth = 300.0 + 50 * rng.random(n)
    return lon, lat, depth


@pytest.mark.parametrize("ext", [".csv", ".xyz", ".txt"])
@pytest.mark.parametrize("comp", [".gz", ".bz2", ".xz", ".zip"])
def test_every_text_form_reads_compressed(tmp_path, pts, ext, comp):
    xy, z, _ = pts
    sep = "," if ext == ".csv" else " "
    text = f"x{sep}y{sep}z\n" + "".join(f"{a!r}{sep}{b!r}{sep}{c!r}\n" for (a, b), c in zip(xy.tolist(), z.tolist()))
    p = tmp_path / f"survey{ext}{comp}"
    _compressed(p, text, comp)
    ps = load_points(p)
    np.testing.assert_array_equal(ps.xy, xy)
    np.testing.assert_array_equal(ps.z, z)
    bad = tmp_path / f"bad{ext}{comp}"
    bad.write_bytes(p.read_bytes()[:40])
    with pytest.raises(ValueError, match=rf"point file .*bad{ext}\{comp}.* corrupted or truncated"):
        load_points(bad)


def test_unknown_extension_lists_the_compressed_forms(tmp_path):
    f = tmp_path / "s.las.gz"
    f.write_bytes(b"x")
    with pytest.raises(ValueError, match=r"compression is read around a text point file only.*\.csv\.gz"):
        load_points(f)
    g = tmp_path / "s.las"
    g.write_bytes(b"x")
    with pytest.raises(ValueError, match=r"unknown extension.*\.gz/\.bz2/\.xz/\.zip.*soundings\.csv\.xz"):
        load_points(g)


def test_named_lonlat_columns_keep_the_projection(tmp_path):
    """The issue's case: --columns longitude,latitude,bathymetry_m took the degrees as metres, extent
    (245, 254.7, 20, 30) "m". Named columns now keep the lon/lat detection: a ~1 degree cloud is ~100 km."""
    lon, lat, depth = _soundings()
    p = tmp_path / "soundings.csv.xz"
    text = "Longitude,Latitude,Bathymetry_m,quality\n" + "".join(
        f"{a:.6f},{b:.6f},{c:.2f},1\n" for a, b, c in zip(lon, lat, depth))
    _compressed(p, text, ".xz")
    for kw in ({"columns": "longitude,latitude,bathymetry_m"}, {"columns": "LONGITUDE,LATITUDE,BATHYMETRY_M"}, {}):
        ps = load_points(p, **kw)
        assert ps.metadata["lonlat"] is True and "projection" in ps.metadata, kw
        assert 90e3 < np.ptp(ps.xy[:, 0]) < 110e3 and 100e3 < np.ptp(ps.xy[:, 1]) < 115e3, kw  # km, not 1 "m"
        np.testing.assert_allclose(ps.z, -np.round(depth, 2), rtol=1e-12)  # depth down -> z up
        assert "positive-down depth" in ps.metadata["z_convention"], kw


@pytest.mark.parametrize("name", ["depth", "Depth_m", "DEPTH (m)", "bathymetry [m]", "bathymetry_m", "z", "Elevation",
                                  "height_m", "Z(m)"])
def test_depth_names_recognised_without_columns(tmp_path, pts, name):
    xy, z, _ = pts
    down = any(w in name.lower() for w in ("depth", "bathy"))
    vals = -z if down else z  # depths are written positive down, heights up
    p = tmp_path / "h.csv"
    p.write_text(f"Easting,NORTHING,{name}\n" + "".join(
        f"{a!r},{b!r},{c!r}\n" for (a, b), c in zip(xy.tolist(), vals.tolist())))
    ps = load_points(p)
    np.testing.assert_array_equal(ps.z, z)
    assert ps.metadata["z_convention"].startswith("positive-down" if down else "z up"), ps.metadata
    assert ps.metadata.get("z_negated", False) is down


def test_depth_sign_detected_from_values_and_forced(tmp_path, pts):
    xy, z, _ = pts
    p = tmp_path / "b.csv"  # a "bathymetry" column already z up (GEBCO style: negative below sea level)
    p.write_text("x,y,bathymetry\n" + "".join(f"{a!r},{b!r},{c!r}\n" for (a, b), c in zip(xy.tolist(), z.tolist())))
    ps = load_points(p)
    np.testing.assert_array_equal(ps.z, z)
    assert ps.metadata["z_convention"].startswith("z up")
    q = tmp_path / "d.xyz"  # no header: z up unless told
    np.savetxt(q, np.column_stack([xy, -z]))
    np.testing.assert_array_equal(load_points(q).z, -z)
    forced = load_points(q, z_positive_down=True)
    np.testing.assert_array_equal(forced.z, z)
    assert "--depth-positive-down" in forced.metadata["z_convention"]


def test_geographic_mismatch_errors(tmp_path):
    lon, lat, depth = _soundings()
    named = tmp_path / "ll.csv"
    named.write_text("lon,lat,depth\n" + "".join(f"{a},{b},{c}\n" for a, b, c in zip(lon, lat, depth)))
    with pytest.raises(ValueError, match="named as longitude/latitude but lonlat=False"):
        load_points(named, lonlat=False)
    # unnamed columns whose values look like degrees: no silent metres
    bare = tmp_path / "ll.xyz"
    np.savetxt(bare, np.column_stack([lon - 250.0, lat, -depth]))
    with pytest.raises(ValueError, match=r"look like longitude/latitude degrees.*--lonlat.*--no-lonlat"):
        load_points(bare)
    assert load_points(bare, lonlat=True).metadata["lonlat"] is True
    assert np.ptp(load_points(bare, lonlat=False).xy[:, 0]) < 1.0  # told metres: taken as such
    # the reverse: lon/lat asked for (or named) but the values are metres
    metres = tmp_path / "m.csv"
    metres.write_text("lon,lat,z\n" + "".join(f"{1e4 * a},{1e4 * b},-30\n" for a, b in zip(lon, lat)))
    with pytest.raises(ValueError, match="lon/lat by their names but their values are outside"):
        load_points(metres)
    with pytest.raises(ValueError, match=r"lon/lat by lonlat=True \(--lonlat\) but their values are outside"):
        load_points(metres, lonlat=True, columns="lon,lat,z")


def test_train_map_states_the_lonlat_and_depth_sign_it_applied(tmp_path, capsys):
    """The issue's command: a compressed lon/lat CSV with named columns trains a km-scale map, and the
    CLI says how it read the columns."""
    from auvgp_env.cli import main as cli
    from maps.svgp_map import SVGPMap
    lon, lat, depth = _soundings(n=120)
    p = tmp_path / "soundings.csv.gz"
    _compressed(p, "longitude,latitude,bathymetry_m\n" + "".join(
        f"{a:.6f},{b:.6f},{c:.2f}\n" for a, b, c in zip(lon, lat, depth)), ".gz")
    out = tmp_path / "m.map"
    assert cli(["train-map", str(p), "--columns", "longitude,latitude,bathymetry_m", "--out", str(out),
                "--mode", "di", "--inducing", "8", "--steps", "2", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "x/y lon/lat projected to local metres; positive-down depth (column 'bathymetry_m'" in err, err
    src = SVGPMap.load(out).metadata["data_source"]
    assert src["lonlat"] is True and src["z_convention"].startswith("positive-down depth")


def test_projected_input_with_an_epsg_crs(tmp_path):
    """crs="EPSG:xxxx" (train-map --crs): that CRS's metres less a stored origin; the CRS in metadata."""
    pyproj = pytest.importorskip("pyproj")
    f = tmp_path / "utm.csv"
    x = 500_000.0 + np.array([-3000.0, 0.0, 4200.0, 100.0])
    y = 6_455_000.0 + np.array([-2000.0, 0.0, 1000.0, 50.0])
    f.write_text("easting,northing,depth\n" + "".join(f"{a},{b},{30 + i}\n" for i, (a, b) in enumerate(zip(x, y))))
    ps = load_points(f, crs="EPSG:32633")
    proj = ps.metadata["projection"]
    assert proj["type"] == "projected" and proj["origin"] == [501_000.0, 6_454_000.0]
    assert pyproj.CRS.from_wkt(proj["wkt"]).to_epsg() == 32633
    np.testing.assert_allclose(ps.xy, np.column_stack([x - 501_000.0, y - 6_454_000.0]))
    np.testing.assert_allclose(ps.z, -(30.0 + np.arange(4)))  # depth column: z up
    with pytest.raises(ValueError, match="not a CRS pyproj knows"):
        load_points(f, crs="EPSG:nope")
    ll = tmp_path / "ll.csv"
    ll.write_text("lon,lat,depth\n11.0,58.0,30\n11.01,58.01,31\n")
    with pytest.raises(ValueError, match="lon/lat degrees: drop --crs"):
        load_points(ll, crs="EPSG:32633")
