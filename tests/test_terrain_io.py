"""Tests for auvgp_env.sim.terrain_io: file formats, projection, rescaling, holes, get_terrain."""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_io import get_terrain, load_terrain, project_lonlat


def _surface(X, Y):
    """Smooth test seabed (m): a plane plus a bump, well sampled by 5-10 m cells."""
    return -40.0 + 0.02 * X - 0.01 * Y + 3.0 * np.sin(X / 40.0) * np.cos(Y / 55.0)


def _grid(nx=41, ny=31, cell=5.0, x0=100.0, y0=-50.0):
    x = x0 + cell * np.arange(nx)
    y = y0 + cell * np.arange(ny)
    X, Y = np.meshgrid(x, y)
    return x, y, _surface(X, Y)


def _write_xyz(path, x, y, z, header=None, delim=" ", order=None):
    rows = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    if order is not None:
        rows = rows[order]
    with open(path, "w") as fh:
        if header:
            fh.write(header + "\n")
        for r in rows:
            fh.write(delim.join(f"{v:.10g}" for v in r) + "\n")


# ----------------------------------------------------------------------------- npy / npz
def test_npy_needs_metres_per_cell(tmp_path):
    _, _, z = _grid()
    f = tmp_path / "bed.npy"
    np.save(f, z)
    with pytest.raises(ValueError, match="metres_per_cell"):
        load_terrain(f)
    with pytest.raises(ValueError, match="no lon/lat"):
        load_terrain(f, metres_per_cell=2.5, geographic=True)
    t = load_terrain(f, metres_per_cell=2.5)
    assert isinstance(t, Terrain) and t.name == "bed"
    assert t.shape == z.shape and t.resolution == (2.5, 2.5)
    assert t.extent == (0.0, 2.5 * 40, 0.0, 2.5 * 30)
    np.testing.assert_array_equal(t.z, z)
    assert t.metadata["filled_cells"] == 0 and t.metadata["format"] == "npy"


def test_npz_with_coordinates_and_descending_axis(tmp_path):
    x, y, z = _grid()
    f = tmp_path / "bed.npz"
    # y stored north-to-south (as rasters often are): the loader must flip it.
    np.savez(f, z=z[::-1], x=x, y=y[::-1])
    t = load_terrain(f)
    np.testing.assert_allclose(t.x, x)
    np.testing.assert_allclose(t.y, y)
    np.testing.assert_allclose(t.z, z)


def test_npz_cell_size_and_overrides(tmp_path):
    _, _, z = _grid()
    f = tmp_path / "bed.npz"
    np.savez(f, elevation=z, cell_size=np.array(4.0))
    t = load_terrain(f, depth_offset=-10.0, depth_scale=2.0)
    assert t.resolution == (4.0, 4.0)
    np.testing.assert_allclose(t.z, 2.0 * z - 10.0)
    t2 = load_terrain(f, metres_per_cell=1.0)
    assert t2.resolution == (1.0, 1.0)
    with pytest.raises(ValueError, match="key 'z'"):
        np.savez(tmp_path / "bad.npz", foo=z)
        load_terrain(tmp_path / "bad.npz", metres_per_cell=1.0)


def test_resolution_resamples_grid(tmp_path):
    x, y, z = _grid(cell=5.0)
    f = tmp_path / "bed.npz"
    np.savez(f, z=z, x=x, y=y)
    t = load_terrain(f, resolution_m=2.5)
    assert t.resolution == (2.5, 2.5)
    assert t.shape == (2 * 30 + 1, 2 * 40 + 1)
    # Original nodes are reproduced exactly by bilinear resampling.
    np.testing.assert_allclose(t.z[::2, ::2], z, atol=1e-9)


def test_irregular_axis_is_resampled(tmp_path):
    x = np.array([0.0, 1.0, 2.0, 4.0, 5.0, 6.0, 8.0])
    y = np.arange(5.0)
    X, Y = np.meshgrid(x, y)
    z = -30.0 + 0.5 * X + 0.25 * Y  # planar, so bilinear resampling is exact
    f = tmp_path / "irr.npz"
    np.savez(f, z=z, x=x, y=y)
    t = load_terrain(f)
    assert t.resolution == (1.0, 1.0)
    np.testing.assert_allclose(t.z, -30 + 0.5 * t.x[None, :] + 0.25 * t.y[:, None], atol=1e-9)
    assert "resampled_irregular_to_m" in t.metadata


def test_non_monotonic_coordinates_rejected(tmp_path):
    x, y, z = _grid(nx=5, ny=4)
    x[2], x[3] = x[3], x[2]
    f = tmp_path / "bad.npz"
    np.savez(f, z=z, x=x, y=y)
    with pytest.raises(ValueError, match="x coordinates are not monotonic"):
        load_terrain(f)


@pytest.mark.parametrize("shape", [(0, 0), (1, 1), (1, 7)])
def test_empty_or_single_cell_grid_rejected(tmp_path, shape):
    f = tmp_path / "tiny.npy"
    np.save(f, np.zeros(shape))
    with pytest.raises(ValueError, match="at least a 2x2"):
        load_terrain(f, metres_per_cell=1.0)


# ----------------------------------------------------------------------------- holes
def test_nan_holes_error_and_fill(tmp_path):
    x, y, z = _grid()
    zh = z.copy()
    zh[10:13, 20:24] = np.nan  # 12-cell hole inside
    zh[0, 0] = np.nan  # and one at the corner
    f = tmp_path / "holes.npz"
    np.savez(f, z=zh, x=x, y=y)
    with pytest.raises(ValueError, match=r"13 of \d+ grid cells are holes.*fill_holes='nearest'"):
        load_terrain(f)
    for mode, tol in (("nearest", 1.5), ("linear", 0.1)):
        t = load_terrain(f, fill_holes=mode)
        assert t.metadata["filled_cells"] == 13
        assert np.all(np.isfinite(t.z))
        np.testing.assert_array_equal(t.z[np.isfinite(zh)], z[np.isfinite(zh)])
        # Linear interpolation across a 4-cell (20 m) gap of a smooth surface is within
        # 0.1 m; nearest copies a neighbour up to 2 cells away (slope < 0.1 m/m * 10 m).
        assert np.max(np.abs(t.z - z)) < tol
    with pytest.raises(ValueError, match="fill_holes must be"):
        load_terrain(f, fill_holes="cubic")


def test_all_nan_rejected(tmp_path):
    f = tmp_path / "nan.npy"
    np.save(f, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="every cell"):
        load_terrain(f, metres_per_cell=1.0, fill_holes="nearest")


# ----------------------------------------------------------------------------- XYZ / CSV
def test_xyz_gridded_shuffled_rows(tmp_path):
    x, y, z = _grid()
    X, Y = np.meshgrid(x, y)
    f = tmp_path / "grid.xyz"
    order = np.random.default_rng(0).permutation(z.size)
    _write_xyz(f, X, Y, z, order=order)
    t = load_terrain(f)
    assert t.metadata["layout"] == "gridded"
    np.testing.assert_allclose(t.x, x)
    np.testing.assert_allclose(t.y, y)
    np.testing.assert_allclose(t.z, z, atol=1e-7)  # 10 significant digits written


def test_xyz_gridded_missing_nodes_are_holes(tmp_path):
    x, y, z = _grid(nx=11, ny=9)
    X, Y = np.meshgrid(x, y)
    keep = np.ones(z.size, dtype=bool)
    keep[[13, 40, 41]] = False
    f = tmp_path / "gaps.txt"
    _write_xyz(f, X.ravel()[keep], Y.ravel()[keep], z.ravel()[keep])
    with pytest.raises(ValueError, match="3 of 99"):
        load_terrain(f)
    t = load_terrain(f, fill_holes="linear")
    assert t.metadata["filled_cells"] == 3 and t.shape == (9, 11)


def test_xyz_scattered_is_gridded(tmp_path):
    rng = np.random.default_rng(2)
    n = 3000
    px = rng.uniform(0, 300, n)
    py = rng.uniform(0, 200, n)
    f = tmp_path / "soundings.xyz"
    _write_xyz(f, px, py, _surface(px, py))
    with pytest.raises(ValueError, match="holes"):  # corners outside the convex hull
        load_terrain(f, resolution_m=5.0)
    t = load_terrain(f, resolution_m=5.0, fill_holes="nearest")
    assert t.metadata["layout"] == "scattered" and t.resolution == (5.0, 5.0)
    assert t.metadata["filled_cells"] > 0
    X, Y = np.meshgrid(t.x, t.y)
    inner = (X > 20) & (X < 280) & (Y > 20) & (Y < 180)
    # Linear interpolation of ~4.5 m spaced soundings of a surface with curvature
    # <= 3/40^2 m^-1: error <= curvature * h^2 / 8 ~ 0.005 m (more for long thin
    # triangles); allow 0.05 m.
    assert np.max(np.abs(t.z[inner] - _surface(X, Y)[inner])) < 0.05
    with pytest.raises(ValueError, match="use resolution_m"):
        load_terrain(f, metres_per_cell=2.0)
    # Default resolution: mean point spacing sqrt(area / n).
    t2 = load_terrain(f, fill_holes="nearest")
    assert t2.resolution[0] == pytest.approx(np.sqrt(300 * 200 / n), rel=0.05)


def test_csv_with_header_and_named_columns(tmp_path):
    x, y, z = _grid(nx=12, ny=10)
    X, Y = np.meshgrid(x, y)
    f = tmp_path / "grid.csv"
    # Columns in a non-default order, chosen by header names.
    rows = np.column_stack([z.ravel(), X.ravel(), Y.ravel()])
    with open(f, "w") as fh:
        fh.write("depth,easting,northing\n")
        for r in rows:
            fh.write(",".join(f"{v:.10g}" for v in r) + "\n")
    t = load_terrain(f)
    np.testing.assert_allclose(t.z, z, atol=1e-7)
    np.testing.assert_allclose(t.x, x)


def test_empty_and_bad_tables(tmp_path):
    f = tmp_path / "empty.xyz"
    f.write_text("# nothing\n")
    with pytest.raises(ValueError, match="no data rows"):
        load_terrain(f)
    f2 = tmp_path / "two.csv"
    f2.write_text("x,y\n1,2\n3,4\n")
    with pytest.raises(ValueError, match="3 columns"):
        load_terrain(f2)
    f3 = tmp_path / "one.xyz"
    f3.write_text("1 2 -30\n")
    with pytest.raises(ValueError, match="at least 3"):
        load_terrain(f3)


# ----------------------------------------------------------------------------- lon / lat
def _ecef(lon, lat):
    a, e2 = 6378137.0, 6.69437999014e-3
    lo, la = np.radians(lon), np.radians(lat)
    n = a / np.sqrt(1 - e2 * np.sin(la) ** 2)
    return np.stack([n * np.cos(la) * np.cos(lo), n * np.cos(la) * np.sin(lo), n * (1 - e2) * np.sin(la)], -1)


@pytest.mark.parametrize("lat0,bound", [(0.0, 1e-3), (45.0, 0.08), (60.0, 0.13)])
def test_projection_error_at_1km(lat0, bound):
    rng = np.random.default_rng(0)
    dlat = 500 / 111_000
    dlon = dlat / np.cos(np.radians(lat0))
    lon = 10.0 + rng.uniform(-dlon, dlon, 2000)
    lat = lat0 + rng.uniform(-dlat, dlat, 2000)
    x, y = project_lonlat(lon, lat, 10.0, lat0)
    i, j = rng.integers(0, 2000, (2, 5000))
    true = np.linalg.norm(_ecef(lon[i], lat[i]) - _ecef(lon[j], lat[j]), axis=1)  # chord = arc to 1e-6 m at 1 km
    assert np.max(np.abs(np.hypot(x[i] - x[j], y[i] - y[j]) - true)) < bound  # documented figures


def test_lonlat_csv_is_projected(tmp_path):
    lon = 11.0 + np.arange(21) / 3600.0  # 1 arc-second cells
    lat = np.arange(16) / 3600.0  # at the equator
    LON, LAT = np.meshgrid(lon, lat)
    z = -50.0 + 0.001 * np.arange(LON.size).reshape(LON.shape)
    f = tmp_path / "geo.csv"
    _write_xyz(f, LON, LAT, z, header="lon,lat,elevation", delim=",")
    # (written with 10 significant digits: ~1e-9 deg = 0.1 mm)
    t = load_terrain(f)
    assert t.metadata["projection"]["method"] == "local_tm"  # pyproj installed (geo extra)
    dx, dy = t.resolution
    # 1" of longitude at the equator = a * pi / 648000 = 30.922 m; of latitude 30.715 m (WGS84).
    assert dx == pytest.approx(30.922, abs=2e-3)
    assert dy == pytest.approx(30.715, abs=2e-3)
    # Centred on the grid centre.
    assert (t.extent[0] + t.extent[1]) / 2 == pytest.approx(0.0, abs=1e-6)
    # Forcing metric coordinates keeps the degrees as metres; and metres_per_cell rescales.
    assert load_terrain(f, geographic=False).resolution[0] == pytest.approx(1 / 3600.0, rel=1e-5)
    t2 = load_terrain(f, metres_per_cell=2.0)
    assert t2.resolution == (2.0, 2.0) and t2.shape == (16, 21)


def test_geographic_out_of_range_rejected(tmp_path):
    x, y, z = _grid()
    f = tmp_path / "m.npz"
    np.savez(f, z=z, lon=x * 10, lat=y)
    with pytest.raises(ValueError, match="out of range"):
        load_terrain(f, geographic=True)


# ----------------------------------------------------------------------------- GeoTIFF / NetCDF
# rasterio itself uses affine's deprecated `*` when writing; not our code.
@pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")
def test_geotiff_geographic_and_nodata(tmp_path):
    rasterio = pytest.importorskip("rasterio", reason="GeoTIFF needs the geo extra (rasterio)")
    from rasterio.transform import from_origin

    ny, nx = 12, 15
    z = (-60.0 + np.arange(ny * nx).reshape(ny, nx) * 0.01).astype(np.float32)
    z[3, 4] = -9999.0
    f = tmp_path / "bathy.tif"
    res = 1.0 / 3600.0
    with rasterio.open(
        f, "w", driver="GTiff", height=ny, width=nx, count=1, dtype="float32",
        crs="EPSG:4326", transform=from_origin(18.0, 59.01, res, res), nodata=-9999.0,
    ) as ds:
        ds.write(z, 1)
    with pytest.raises(ValueError, match="1 of 180"):
        load_terrain(f)
    t = load_terrain(f, fill_holes="nearest")
    assert t.metadata["filled_cells"] == 1 and t.metadata["format"] == "geotiff"
    assert "projection" in t.metadata
    # North-up raster: first row is the northernmost; after loading row 0 is the southernmost.
    assert t.z[0, 0] == pytest.approx(float(z[-1, 0]), abs=1e-3)  # resampled through the transverse Mercator (a fraction of a mm of a cell)
    # Cell sizes equal the true (ECEF chord) distances between neighbouring cell centres at
    # the grid centre; the local projection is exact there to ~1e-6 relative.
    lat0, lon0 = 59.01 - ny * res / 2, 18.0 + nx * res / 2
    true_dx = np.linalg.norm(_ecef(lon0 + res / 2, lat0) - _ecef(lon0 - res / 2, lat0))
    true_dy = np.linalg.norm(_ecef(lon0, lat0 + res / 2) - _ecef(lon0, lat0 - res / 2))
    assert t.resolution[0] == pytest.approx(true_dx, rel=1e-5)
    assert t.resolution[1] == pytest.approx(true_dy, rel=1e-5)


# rasterio itself uses affine's deprecated `*` when writing; not our code.
@pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")
def test_geotiff_projected_metres(tmp_path):
    rasterio = pytest.importorskip("rasterio", reason="GeoTIFF needs the geo extra (rasterio)")
    from rasterio.transform import from_origin

    x, y, z = _grid()
    f = tmp_path / "utm.tiff"
    with rasterio.open(
        f, "w", driver="GTiff", height=z.shape[0], width=z.shape[1], count=1, dtype="float64",
        crs="EPSG:32633", transform=from_origin(500000.0, 6500000.0, 5.0, 5.0),
    ) as ds:
        ds.write(z[::-1], 1)
    t = load_terrain(f)
    assert t.resolution == (5.0, 5.0)
    assert t.x[0] == pytest.approx(500002.5)  # cell centres
    np.testing.assert_allclose(t.z, z)


def test_netcdf_gebco_style(tmp_path):
    netCDF4 = pytest.importorskip("netCDF4", reason="NetCDF needs the geo extra (netCDF4)")
    lon = 10.0 + np.arange(20) / 240.0  # 15" GEBCO cells
    lat = 45.0 + np.arange(14) / 240.0
    LON, LAT = np.meshgrid(lon, lat)
    elev = -100.0 + 200.0 * (LON - 10.0) + 100.0 * (LAT - 45.0)
    f = tmp_path / "gebco.nc"
    with netCDF4.Dataset(f, "w") as ds:
        ds.createDimension("lat", lat.size)
        ds.createDimension("lon", lon.size)
        vlat = ds.createVariable("lat", "f8", ("lat",))
        vlat.units = "degrees_north"
        vlat[:] = lat
        vlon = ds.createVariable("lon", "f8", ("lon",))
        vlon.units = "degrees_east"
        vlon[:] = lon
        ve = ds.createVariable("elevation", "f4", ("lat", "lon"), fill_value=-32767.0)
        data = np.ma.masked_array(elev.astype(np.float32), mask=np.zeros(elev.shape, bool))
        data.mask[5, 5] = True
        ve[:] = data
    with pytest.raises(ValueError, match="1 of 280"):
        load_terrain(f)
    t = load_terrain(f, fill_holes="linear", metres_per_cell=2.0, depth_scale=0.1, depth_offset=-30.0)
    assert t.metadata["format"] == "netcdf" and t.metadata["filled_cells"] == 1
    assert t.resolution == (2.0, 2.0) and t.shape == (14, 20)
    # Planar data: the linear fill is exact up to float32 storage (~1e-5 m at 100 m).
    np.testing.assert_allclose(t.z, 0.1 * elev - 30.0, atol=1e-3)  # bilinear resampling on the transverse Mercator grid


def test_missing_extra_gives_install_hint(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake(name, *a, **k):
        if name in ("rasterio", "netCDF4"):
            raise ImportError(name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    for ext in (".tif", ".nc"):
        f = tmp_path / f"x{ext}"
        f.write_bytes(b"\0")
        with pytest.raises(ImportError, match=r"pip install auvgp-env\[geo\]"):
            load_terrain(f)


# ----------------------------------------------------------------------------- dispatch
def test_unsupported_and_missing_files(tmp_path):
    with pytest.raises(ValueError, match="unsupported.*\\.npy"):
        load_terrain(tmp_path / "bed.las")
    with pytest.raises(FileNotFoundError):
        load_terrain(tmp_path / "nope.npz")


def test_get_terrain_names_paths_and_errors(tmp_path):
    t = get_terrain("rolling_hills", seed=2, size_m=(100.0, 100.0), resolution_m=5.0)
    assert t.name == "rolling_hills" and t.shape == (21, 21)
    assert get_terrain("default", size_m=(50.0, 50.0), resolution_m=5.0).shape == (11, 11)
    _, _, z = _grid()
    f = tmp_path / "bed.npy"
    np.save(f, z)
    t2 = get_terrain(str(f), metres_per_cell=3.0)
    np.testing.assert_array_equal(t2.z, z)
    assert get_terrain(f, metres_per_cell=3.0).shape == z.shape  # PathLike works too
    with pytest.raises(ValueError, match=r"path not found.*valid names: .*rolling_hills.*sand_waves"):
        get_terrain("atlantis")
    with pytest.raises(ValueError, match="path not found"):
        get_terrain(str(tmp_path / "missing.npz"))


def test_netcdf_xy_layout_transposed(tmp_path):
    netCDF4 = pytest.importorskip("netCDF4", reason="NetCDF needs the geo extra (netCDF4)")
    x, y, z = _grid(nx=9, ny=6)
    f = tmp_path / "xy.nc"
    with netCDF4.Dataset(f, "w") as ds:
        ds.createDimension("x", x.size)
        ds.createDimension("y", y.size)
        ds.createVariable("x", "f8", ("x",))[:] = x
        ds.createVariable("y", "f8", ("y",))[:] = y
        ds.createVariable("z", "f8", ("x", "y"))[:] = z.T  # stored [x, y]
    t = load_terrain(f)
    assert "projection" not in t.metadata  # metres, not lon/lat
    np.testing.assert_allclose(t.z, z)
    np.testing.assert_allclose(t.x, x)


# ---------------------------------------------------------------------- issue 16
def test_lonlat_across_the_date_line_has_its_real_extent(tmp_path):
    """issue 16 defect 8: lon/lat across the date line gave a +-10,345 km extent."""
    from auvgp_env.sim.terrain_io import unwrap_longitudes

    lon = np.array([179.99, 179.995, -179.995, -179.99])
    np.testing.assert_allclose(unwrap_longitudes(lon), [179.99, 179.995, 180.005, 180.01])
    np.testing.assert_array_equal(unwrap_longitudes(np.array([10.0, 11.0])), [10.0, 11.0])
    lon = (179.99 + 0.001 * np.arange(20) + 180.0) % 360.0 - 180.0  # 179.990 ... 179.999, -180.000 ... -179.991
    lat = np.arange(0.0, 0.01, 0.001)
    LON, LAT = np.meshgrid(lon, lat)
    f = tmp_path / "dateline.csv"
    _write_xyz(f, LON, LAT, -40.0 + 0 * LON, header="lon,lat,elevation", delim=",")
    t = load_terrain(f)
    width = t.extent[1] - t.extent[0]
    # 0.019 degrees of longitude at the equator = 0.019 * 111.32 km = 2.115 km (not 20,000 km).
    # The lattice is split by the wrap, so the points are gridded as scattered data at the mean
    # spacing (~103 m): the grid may end up to one cell short of the span.
    span = 0.019 * 111_319.5
    assert span - 110.0 < width <= span + 1e-6


def test_grid_messages_name_what_the_user_can_pass(tmp_path):
    """issue 16 defect 10: grid errors suggested fill_holes=/metres_per_cell=, which the CLI lacked."""
    x, y, z = _grid()
    z[3, 3] = np.nan
    f = tmp_path / "h.npz"
    np.savez(f, z=z, x=x, y=y)
    with pytest.raises(ValueError, match=r"fill_holes='nearest' \(Python\) or --fill-holes nearest \(auvgp simulate\)"):
        load_terrain(f)
    g = tmp_path / "bed.npy"
    np.save(g, np.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"metres_per_cell=<cell m> \(Python\) or --metres-per-cell"):
        load_terrain(g)


def test_lonlat_terrain_has_a_crs_and_missions_carry_it(tmp_path):
    """A lon/lat grid goes through the local TM (pyproj); its CRS dict travels into missions."""
    pyproj = pytest.importorskip("pyproj")
    from auvgp_env.sim.crs import map_to_lonlat
    from auvgp_env.sim.simulate import simulate_transect

    lon = 11.5 + np.arange(60) * 0.0001  # ~5.8 m x 11.1 m cells at 58 deg
    lat = 58.2 + np.arange(40) * 0.0001
    LON, LAT = np.meshgrid(lon, lat)
    z = -40.0 + 300.0 * (LON - 11.5) - 100.0 * (LAT - 58.2)  # a plane: bilinear resampling is exact
    np.savez(tmp_path / "ll.npz", z=z, lon=lon, lat=lat)
    t = load_terrain(tmp_path / "ll.npz")
    crs = t.metadata["projection"]
    assert crs["type"] == "local_tm" and pyproj.CRS.from_wkt(crs["wkt"]).is_projected
    assert t.shape == (40, 60)
    # every cell centre back in lon/lat has the plane's height there (to the float round-off)
    X, Y = np.meshgrid(t.x, t.y)
    glon, glat = map_to_lonlat(np.column_stack([X.ravel(), Y.ravel()]), crs)
    inside = (glon > lon[0]) & (glon < lon[-1]) & (glat > lat[0]) & (glat < lat[-1])
    np.testing.assert_allclose(t.z.ravel()[inside], (-40.0 + 300.0 * (glon - 11.5) - 100.0 * (glat - 58.2))[inside],
                               atol=1e-6)
    m = simulate_transect(t, (0.0, 0.0), 0.0, 20.0, seed=0)
    assert m.metadata["terrain"]["params"]["projection"]["wkt"] == crs["wkt"]
