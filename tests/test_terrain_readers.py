"""Tests of auvgp_env.sim.terrain_readers: the extension registry and its errors (the formats: test_terrain_io)."""

import numpy as np
import pytest

from auvgp_env.sim import terrain_readers as R


def test_supported_extensions_come_from_the_registry():
    assert R.SUPPORTED_EXTENSIONS == tuple(R._READERS)
    text = {".xyz", ".txt", ".csv"}
    compressed = {t + c for t in text for c in (".gz", ".bz2", ".xz", ".zip")}
    assert set(R.SUPPORTED_EXTENSIONS) == {".npy", ".npz", *text, ".tif", ".tiff", ".nc", *compressed}
    assert all(e.startswith(".") and e == e.lower() for e in R.SUPPORTED_EXTENSIONS)


def test_terrain_reader_dispatch_and_errors(tmp_path):
    p = tmp_path / "grid.NPY"  # extensions are case-insensitive
    np.save(tmp_path / "grid.npy", np.zeros((3, 4)))
    (tmp_path / "grid.npy").rename(p)
    raw = R.terrain_reader(p)(p)
    assert isinstance(raw, R.RawTerrain) and raw.z.shape == (3, 4) and raw.info["format"] == "npy"
    with pytest.raises(ValueError, match="unsupported terrain file extension '.bmp'.*supported: .npy"):
        R.terrain_reader(tmp_path / "x.bmp")
    with pytest.raises(FileNotFoundError, match="not found"):
        R.terrain_reader(tmp_path / "missing.xyz")


def test_damaged_numpy_grids_give_one_line_without_allow_pickle(tmp_path):
    """issue 16 defects 9 and 10: a text file named .npz/.npy, a truncated .npz and pickled members are
    one clear ValueError naming the file, never numpy's allow_pickle= hint."""
    good = tmp_path / "good.npz"
    np.savez(good, z=np.zeros((20, 20)))
    cases = {"text.npz": b"1 2 3\n", "text.npy": b"1 2 3\n", "trunc.npz": good.read_bytes()[:-50]}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    np.savez(tmp_path / "obj.npz", z=np.array([{"a": 1}], dtype=object))
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    for name in (*cases, "obj.npz", "obj.npy"):
        p = tmp_path / name
        with pytest.raises(ValueError) as info:
            R.terrain_reader(p)(p)
        msg = str(info.value)
        assert str(p) in msg and "allow_pickle" not in msg, msg
        assert any(w in msg for w in ("corrupted", "truncated", "pickled", "not a .npy")), msg


def test_complex_terrain_grids_are_refused(tmp_path):
    """issue 16 defect 8: complex arrays are refused, not truncated with a ComplexWarning."""
    f = tmp_path / "c.npy"
    np.save(f, np.zeros((4, 4), complex))
    with pytest.raises(ValueError, match="terrain heights must be real numbers"):
        R.terrain_reader(f)(f)
    g = tmp_path / "c.npz"
    np.savez(g, z=np.zeros((4, 4)), x=np.arange(4) + 0j, y=np.arange(4.0))
    with pytest.raises(ValueError, match="coordinates 'x' must be real numbers"):
        R.terrain_reader(g)(g)


# ---------------------------------------------------------------------------- issue 15: compressed tables, names
def _table_text(header, sep=","):
    x, y = np.meshgrid(100.0 + 5 * np.arange(12), -50.0 + 5 * np.arange(10))
    z = -40.0 + 0.1 * x + 0.05 * y
    rows = "".join(f"{a:.10g}{sep}{b:.10g}{sep}{c:.10g}\n" for a, b, c in zip(x.ravel(), y.ravel(), z.ravel()))
    return (sep.join(header) + "\n" if header else "") + rows, z


def _write(path, text, comp):
    import bz2
    import gzip
    import lzma
    import zipfile
    if comp == ".zip":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("grid.txt", text)
    else:
        path.write_bytes({".gz": gzip.compress, ".bz2": bz2.compress, ".xz": lzma.compress}[comp](text.encode()))


@pytest.mark.parametrize("ext", [".csv", ".xyz", ".txt"])
@pytest.mark.parametrize("comp", [".gz", ".bz2", ".xz", ".zip"])
def test_table_reader_reads_every_compressed_form(tmp_path, ext, comp):
    from auvgp_env.sim.terrain_io import load_terrain
    text, z = _table_text(["x", "y", "z"] if ext == ".csv" else None, "," if ext == ".csv" else " ")
    p = tmp_path / f"grid{ext.upper()}{comp}"  # case-insensitive, as the plain forms
    _write(p, text, comp)
    raw = R.terrain_reader(p)(p)
    assert raw.info["layout"] == "gridded"
    np.testing.assert_allclose(raw.z, z, atol=1e-9)
    t = load_terrain(p)
    np.testing.assert_allclose(t.z, z, atol=1e-9)
    assert t.name == "grid" and t.metadata["z_convention"] == "z up (as read)"
    bad = tmp_path / f"bad{ext}{comp}"
    bad.write_bytes(p.read_bytes()[:30])
    with pytest.raises(ValueError, match=rf"terrain file .*bad{ext}\{comp}.*corrupted or truncated"):
        R.terrain_reader(bad)(bad)


def test_unknown_compressed_extension_lists_the_compressed_forms(tmp_path):
    with pytest.raises(ValueError, match=r"unsupported terrain file extension '\.npy\.gz'.*\.csv\.xz"):
        R.terrain_reader(tmp_path / "g.npy.gz")


@pytest.mark.parametrize("names", [
    ["Easting", "NORTHING", "Depth_m"],  # negative values under a depth name: already z up, kept
    ["X", "Y", "Elevation (m)"],
    ["x", "y", "bathymetry [m]"],
])
def test_column_names_any_case_and_unit_suffixes(tmp_path, names):
    text, z = _table_text(names)
    p = tmp_path / "g.csv"
    p.write_text(text)
    raw = R.terrain_reader(p)(p)
    np.testing.assert_allclose(raw.z, z, atol=1e-9)
    assert raw.info["z_convention"] == "z up (as read)"


def test_positive_down_depth_column_is_negated(tmp_path):
    text, z = _table_text(["Depth_m", "Lon", "LAT"])
    x, y = np.meshgrid(11.0 + np.arange(12) / 3600.0, 58.0 + np.arange(10) / 3600.0)
    rows = "".join(f"{-c:.10g},{a:.10g},{b:.10g}\n" for a, b, c in zip(x.ravel(), y.ravel(), z.ravel()))
    p = tmp_path / "g.csv.gz"
    _write(p, "Depth_m,Lon,LAT\n" + rows, ".gz")
    raw = R.terrain_reader(p)(p)
    assert raw.geo_hint is True  # LAT/Lon in any case still mark degrees
    np.testing.assert_allclose(raw.z, z, atol=1e-9)
    assert raw.info["z_convention"].startswith("positive-down depth (column 'depth')")
    assert R.column_key(' "Depth (m)" ') == "depth" and R.column_key("bathymetry_m") == "bathymetry"


def test_lonlat_tables_project_or_raise_on_a_mismatch(tmp_path):
    """Named lon/lat with 0..360 longitudes (the issue's 245..254) are degrees, projected to km, not metres;
    degree-looking x/y without names, and lon/lat names on metre values, are clear errors."""
    from auvgp_env.sim.terrain_io import load_terrain
    rng = np.random.default_rng(0)
    lon, lat = 245.0 + rng.uniform(0, 0.2, 400), 20.0 + rng.uniform(0, 0.2, 400)
    z = -300.0 - 10 * np.sin(lon * 30)
    rows = "".join(f"{a:.6f},{b:.6f},{c:.3f}\n" for a, b, c in zip(lon, lat, -z))
    named = tmp_path / "ll.csv.bz2"
    _write(named, "Longitude,Latitude,Depth_m\n" + rows, ".bz2")
    t = load_terrain(named, resolution_m=500.0, fill_holes="nearest")
    ext = t.extent
    assert 19e3 < ext[1] - ext[0] < 21.5e3 and 21e3 < ext[3] - ext[2] < 22.5e3, ext  # ~0.2 deg: km scale
    assert t.metadata["projection"]["method"] == "local_tm"  # pyproj installed (geo extra)
    assert t.metadata["z_convention"].startswith("positive-down depth")
    assert np.nanmax(t.z) < -250  # depths down -> z up
    unnamed = tmp_path / "ll.csv"
    unnamed.write_text("x,y,z\n" + "".join(f"{a - 250:.6f},{b:.6f},{c:.3f}\n" for a, b, c in zip(lon, lat, z)))
    with pytest.raises(ValueError, match="look like longitude/latitude degrees.*geographic=True"):
        load_terrain(unnamed, resolution_m=500.0)
    assert load_terrain(unnamed, geographic=True, resolution_m=500.0, fill_holes="nearest").extent[1] > 9e3
    metres = tmp_path / "m.csv"
    metres.write_text("lon,lat,z\n" + "".join(f"{a * 1e4:.3f},{b * 1e4:.3f},{c:.3f}\n" for a, b, c in zip(lon, lat, z)))
    with pytest.raises(ValueError, match="names its coordinates as longitude/latitude but their values are outside"):
        load_terrain(metres, resolution_m=500.0)


# ---------------------------------------------------------------------------- CRS of projected grids
_X = 500_000.0 + 5.0 * np.arange(30)  # UTM 33N metres, 5 m cells near 15°E, 58.6°N
_Y = 6_500_000.0 + 5.0 * np.arange(20)


def _write_netcdf(path, grid_mapping_attrs, coord_names=("x", "y")):
    netCDF4 = pytest.importorskip("netCDF4", reason="NetCDF needs the geo extra (netCDF4)")
    xn, yn = coord_names
    with netCDF4.Dataset(path, "w") as ds:
        ds.createDimension(yn, _Y.size)
        ds.createDimension(xn, _X.size)
        ds.createVariable(yn, "f8", (yn,))[:] = _Y
        ds.createVariable(xn, "f8", (xn,))[:] = _X
        z = ds.createVariable("elevation", "f8", (yn, xn))
        z[:] = -40.0 + 0.01 * (_X[None, :] - _X[0]) + 0.0 * _Y[:, None]
        if grid_mapping_attrs is not None:
            gm = ds.createVariable("crs", "i4")
            for k, v in grid_mapping_attrs.items():
                setattr(gm, k, v)
            z.grid_mapping = "crs"


def _check_projected(info, u, v):
    pyproj = pytest.importorskip("pyproj")
    from auvgp_env.sim.crs import map_to_lonlat

    crs = info["projection"]
    assert crs["type"] == "projected" and crs["epsg"] == 32633 and crs["origin"] == [0.0, 0.0]
    assert info["crs"] == "EPSG:32633"
    # the grid stays in the CRS's metres, and the dict gives every cell back in lon/lat exactly
    xs, ys = (a.ravel() for a in np.meshgrid(u, v))
    ref = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(xs, ys)
    lon, lat = map_to_lonlat(np.column_stack([xs, ys]), crs)
    np.testing.assert_allclose(lon, ref[0], atol=1e-9)  # 1e-9 deg ~ 0.1 mm
    np.testing.assert_allclose(lat, ref[1], atol=1e-9)
    assert 14.9 < crs["origin_lon_deg"] < 15.1 and 58.5 < crs["origin_lat_deg"] < 58.7  # the grid's centre


def test_projected_geotiff_carries_its_crs_into_terrain_and_missions(tmp_path):
    rasterio = pytest.importorskip("rasterio", reason="GeoTIFF needs the geo extra (rasterio)")
    pytest.importorskip("pyproj")
    from rasterio.transform import from_origin

    from auvgp_env.sim.simulate import simulate_transect
    from auvgp_env.sim.terrain_io import load_terrain

    z = -40.0 + np.zeros((20, 30))
    f = tmp_path / "utm.tif"
    with rasterio.open(f, "w", driver="GTiff", height=20, width=30, count=1, dtype="float64", crs="EPSG:32633",
                       transform=from_origin(500_000.0, 6_500_100.0, 5.0, 5.0)) as ds:
        ds.write(z, 1)
    raw = R.terrain_reader(f)(f)
    _check_projected(raw.info, raw.u, raw.v)
    t = load_terrain(f)
    assert t.x[0] == pytest.approx(500_002.5) and t.metadata["projection"]["epsg"] == 32633
    m = simulate_transect(t, (500_030.0, 6_500_050.0), 0.0, 20.0, seed=0)
    assert m.metadata["terrain"]["params"]["projection"]["wkt"] == t.metadata["projection"]["wkt"]
    # a projected CRS in feet is refused, naming the unit
    g = tmp_path / "feet.tif"
    with rasterio.open(g, "w", driver="GTiff", height=20, width=30, count=1, dtype="float64", crs="EPSG:2263",
                       transform=from_origin(1_000_000.0, 200_000.0, 5.0, 5.0)) as ds:
        ds.write(z, 1)
    with pytest.raises(ValueError, match="feet.tif.*only metres"):
        R.terrain_reader(g)(g)


@pytest.mark.parametrize("attrs", [{"crs_wkt": "WKT"}, {"spatial_ref": "WKT"}, {"epsg_code": "EPSG:32633"},
                                   {"EPSG": 32633}])
def test_projected_netcdf_grid_mapping_is_read(tmp_path, attrs):
    pyproj = pytest.importorskip("pyproj")
    wkt = pyproj.CRS.from_epsg(32633).to_wkt()
    f = tmp_path / "utm.nc"
    _write_netcdf(f, {k: (wkt if v == "WKT" else v) for k, v in attrs.items()})
    raw = R.terrain_reader(f)(f)
    assert raw.info["grid_mapping"] == "crs" and not raw.geo_hint
    _check_projected(raw.info, raw.u, raw.v)


def test_netcdf_grid_mapping_geographic_and_mismatches(tmp_path):
    pytest.importorskip("pyproj")
    # a geographic grid mapping marks lon/lat even with neutral coordinate names
    f = tmp_path / "geo.nc"
    _write_netcdf(f, {"epsg_code": "4326"})
    raw = R.terrain_reader(f)(f)
    assert raw.geo_hint and raw.info["crs"] == "EPSG:4326" and "projection" not in raw.info
    # projected mapping over lon/lat-named coordinates: the file contradicts itself
    g = tmp_path / "bad.nc"
    _write_netcdf(g, {"epsg_code": "32633"}, coord_names=("lon", "lat"))
    with pytest.raises(ValueError, match="projected CRS but the coordinates 'lon', 'lat' look like lon/lat"):
        R.terrain_reader(g)(g)
    h = tmp_path / "unknown.nc"
    _write_netcdf(h, {"epsg_code": "999999"})
    with pytest.raises(ValueError, match="unknown.nc: grid mapping 'crs'.*does not know"):
        R.terrain_reader(h)(h)
    # no grid mapping: as before (metres, no CRS)
    k = tmp_path / "plain.nc"
    _write_netcdf(k, None)
    raw = R.terrain_reader(k)(k)
    assert "projection" not in raw.info and "crs" not in raw.info and not raw.geo_hint
