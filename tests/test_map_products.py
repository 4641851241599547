"""``maps.map_products`` and ``auvgp predict``: points to CSV, grids to GeoTIFF and NetCDF (issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.cli import main
from auvgp_env.fileio import atomic_write_path
from auvgp_env.sim.crs import crs_for_lonlat, crs_for_projected, lonlat_to_map
from maps.map_products import (
    grid_axes,
    local_to_lonlat,
    map_crs,
    map_origin,
    predict_grid,
    predict_points,
    read_prediction_points,
)
from maps.svgp_map import SVGPMap

MAP = "auvgp_env/data/default_ui.map"  # S = 400, extent (0, 1000, 0, 1000) m
ORIGIN = (11.5, 58.25)  # lon, lat (degrees) given to a copy of the map for the lon/lat cases


@pytest.fixture(scope="module")
def smap() -> SVGPMap:
    return SVGPMap.load(MAP)


@pytest.fixture(scope="module")
def geo_map(tmp_path_factory, smap) -> str:
    """The default map with a projection origin in its metadata, as train-map stores for lon/lat data."""
    m = SVGPMap.load(MAP)
    m.metadata["data_source"] = {"projection": {"type": "local_equirectangular_wgs84", "origin_lon_deg": ORIGIN[0],
                                                "origin_lat_deg": ORIGIN[1]}}
    path = tmp_path_factory.mktemp("geo") / "geo.map"
    m.save(path)
    return str(path)


def _one_line_error(capsys, *words: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


@pytest.mark.portability
def test_predict_points_equals_svgp_map_predict(smap):
    """Tolerance: the compiled float64 predictor's documented agreement with GPyTorch (1e-5 m mean,
    1e-5 relative variance, docs/maps-prediction.md); chunking (here 7 per call) changes nothing."""
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(-50, 1050, 150), rng.uniform(-50, 1050, 150)])
    xy[3] = np.nan
    mean, std, std_n = predict_points(smap, xy, chunk=7)
    ref_m, ref_v = smap.predict(xy)
    _, ref_vn = smap.predict(xy, include_noise=True)
    ok = np.isfinite(xy).all(axis=1)
    assert np.isnan(mean[3]) and np.isnan(std[3]) and np.isnan(std_n[3])
    np.testing.assert_allclose(mean[ok], ref_m[ok], rtol=0, atol=1e-5)
    np.testing.assert_allclose(std[ok] ** 2, ref_v[ok], rtol=1e-5)
    np.testing.assert_allclose(std_n[ok] ** 2, ref_vn[ok], rtol=1e-5)
    assert np.all(std_n[ok] > std[ok])


def test_progress_bar_and_memory_guard(smap, capsys):
    xy = np.random.default_rng(2).uniform(0, 1000, (25, 2))
    mean, _, _ = predict_points(smap, xy, progress=True, chunk=10)
    assert "predict" in capsys.readouterr().err  # tqdm bar on stderr for more than one chunk
    # Chunks of 10 vs the default chunk: the same float64 predictor, but the (n, S) products of another n
    # may be blocked differently by the CPU's BLAS kernel (last bits); 1e-9 m is ~1e-11 of the depths.
    np.testing.assert_allclose(mean, predict_points(smap, xy)[0], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="memory limit"):
        predict_grid(smap, None, 0.01, max_memory="1M")


def test_predict_grid_axes_and_values(smap):
    x, y, mean, std = predict_grid(smap, (100, 400, 200, 350), 50.0)
    np.testing.assert_allclose(x, [125, 175, 225, 275, 325, 375])
    np.testing.assert_allclose(y, [225, 275, 325])
    assert mean.shape == std.shape == (3, 6)
    gm, gv = smap.predict(np.stack(np.meshgrid(x, y), axis=-1))
    np.testing.assert_allclose(mean, gm, atol=1e-5)
    np.testing.assert_allclose(std ** 2, gv, rtol=1e-5)
    # default extent: the map's own; a partial last cell still covers the extent
    x, y, _, _ = predict_grid(smap, None, 300.0)
    assert x.size == y.size == 4 and x[-1] + 150 >= 1000
    assert grid_axes((0, 10, 0, 1), 4)[0].tolist() == [2, 6, 10]
    for ext, res, words in [((0, 1000, 0, 1000), 0.0, "positive"), ((0, 1000, 0, 1000), float("nan"), "positive"),
                            ((5000, 6000, 0, 100), 10.0, "outside"), ((10, 0, 0, 10), 1.0, "xmin < xmax")]:
        with pytest.raises(ValueError, match=words):
            predict_grid(smap, ext, res)


def test_lonlat_round_trip(tmp_path):
    xy = np.array([[0.0, 0.0], [1234.5, -678.9], [-5000.0, 4000.0]])
    lon, lat = local_to_lonlat(xy, ORIGIN)  # an (lon, lat) origin: the fallback of maps without a CRS dict
    back = lonlat_to_map(lon, lat, {"type": "local_equirectangular_wgs84", "wkt": None, "origin": [0.0, 0.0],
                                    "origin_lon_deg": ORIGIN[0], "origin_lat_deg": ORIGIN[1]})
    np.testing.assert_allclose(back, xy, atol=1e-6)
    p = tmp_path / "ll.csv"
    p.write_text("lon,lat\n" + "\n".join(f"{a:.12f},{b:.12f}" for a, b in zip(lon, lat)) + "\n")
    got, ll = read_prediction_points(str(p), origin=ORIGIN)  # xy-only file, header names lon/lat
    np.testing.assert_allclose(got, xy, atol=1e-4)
    np.testing.assert_allclose(ll, np.column_stack([lon, lat]))
    with pytest.raises(ValueError, match="no projection origin"):
        read_prediction_points(str(p), origin=None)
    # with a depth column, through load_points (projected about the data centre, then the map's origin)
    p3 = tmp_path / "ll3.csv"
    p3.write_text("lon,lat,depth\n" + "\n".join(f"{a:.12f},{b:.12f},40" for a, b in zip(lon, lat)) + "\n")
    got3, _ = read_prediction_points(str(p3), origin=ORIGIN)
    np.testing.assert_allclose(got3, xy, atol=1e-4)


def test_cli_points_csv_round_trip(tmp_path, smap, capsys):
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 1000, (40, 2))
    pts = tmp_path / "pts.xyz"
    np.savetxt(pts, xy)  # x y only, no header, no depth
    out = tmp_path / "pred.csv"
    assert main(["predict", MAP, str(pts), "--out", str(out), "--quiet"]) == 0
    assert "40 points" in capsys.readouterr().out
    assert out.read_text().splitlines()[0] == "x,y,mean,std,std_with_noise"
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(table[:, :2], xy)  # written with 17 digits: exact round trip
    mean, std, std_n = predict_points(smap, xy)
    # The CLI runs predict_points on the same map file with the same default chunk: the same arithmetic.
    np.testing.assert_array_equal(table[:, 2], mean)
    np.testing.assert_array_equal(table[:, 3], std)
    np.testing.assert_array_equal(table[:, 4], std_n)
    # x y z files go through load_points with --columns as in train-map
    pz = tmp_path / "pz.csv"
    pz.write_text("a,b,c\n" + "\n".join(f"{u},{v},-40" for u, v in xy) + "\n")
    assert main(["predict", MAP, str(pz), "--columns", "a,b,c", "--out", str(out), "--force", "--quiet"]) == 0
    np.testing.assert_array_equal(np.loadtxt(out, delimiter=",", skiprows=1)[:, 2], mean)


def test_cli_points_lonlat_out(tmp_path, geo_map):
    xy = np.array([[100.0, 200.0], [500.0, 500.0]])
    lon, lat = local_to_lonlat(xy, ORIGIN)
    p = tmp_path / "ll.txt"
    np.savetxt(p, np.column_stack([lon, lat]), fmt="%.12f")
    out = tmp_path / "ll_pred.csv"
    assert main(["predict", geo_map, str(p), "--lonlat", "--out", str(out), "--quiet"]) == 0
    assert out.read_text().splitlines()[0] == "x,y,lon,lat,mean,std,std_with_noise"
    t = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(t[:, :2], xy, atol=1e-4)
    np.testing.assert_allclose(t[:, 2:4], np.column_stack([lon, lat]))
    assert map_origin(SVGPMap.load(geo_map)) == ORIGIN


def test_cli_grid_geotiff(tmp_path, smap):
    rasterio = pytest.importorskip("rasterio")
    out = tmp_path / "grid.tif"
    argv = ["predict", MAP, "--grid-resolution", "100", "--extent", "0", "1000", "0", "600", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    x, y, mean, std = predict_grid(smap, (0, 1000, 0, 600), 100.0)
    with rasterio.open(out) as ds:
        assert ds.count == 2 and (ds.width, ds.height) == (10, 6)
        assert ds.descriptions == ("mean", "std")
        assert np.isnan(ds.nodata)
        assert ds.transform.a == 100.0 and ds.transform.e == -100.0
        assert (ds.transform.c, ds.transform.f) == (0.0, 600.0)
        assert ds.crs is None
        band1, band2 = ds.read(1), ds.read(2)
        assert ds.xy(0, 0) == (x[0], y[-1])  # row 0 is the north edge
    # The CLI's predict_grid is this call on the same map; float64 bands round-trip bit for bit.
    np.testing.assert_array_equal(band1, mean[::-1])
    np.testing.assert_array_equal(band2, std[::-1])
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_cli_grid_netcdf(tmp_path, smap):
    netCDF4 = pytest.importorskip("netCDF4")
    out = tmp_path / "grid.nc"
    assert main(["predict", MAP, "--grid-resolution", "250", "--out", str(out), "--quiet"]) == 0
    x, y, mean, std = predict_grid(smap, None, 250.0)
    with netCDF4.Dataset(out) as ds:
        assert ds.Conventions == "CF-1.8"
        np.testing.assert_array_equal(ds["x"][:], x)
        np.testing.assert_array_equal(ds["y"][:], y)
        assert ds["x"].units == ds["y"].units == "m" and ds["x"].axis == "X"
        for name, ref in (("mean", mean), ("std", std)):
            v = ds[name]
            assert v.dimensions == ("y", "x") and v.units == "m" and v.long_name
            assert np.isnan(v._FillValue)
            np.testing.assert_array_equal(np.ma.filled(v[:], np.nan), ref)


def test_atomic_write_path(tmp_path):
    target = tmp_path / "f.bin"
    with atomic_write_path(target) as tmp:
        assert tmp != str(target) and tmp.startswith(str(tmp_path))
        with open(tmp, "wb") as f:
            f.write(b"new")
    assert target.read_bytes() == b"new"
    with pytest.raises(FileExistsError, match="--force"):
        with atomic_write_path(target):
            pass
    with pytest.raises(RuntimeError):
        with atomic_write_path(target, force=True) as tmp:
            open(tmp, "wb").write(b"half")
            raise RuntimeError("writer failed")
    assert target.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    pts = tmp_path / "p.xyz"
    np.savetxt(pts, [[1.0, 2.0]])
    exists = tmp_path / "exists.tif"
    exists.write_bytes(b"old")
    cases = [
        (["predict", str(tmp_path / "nope.map"), str(pts), "--out", str(tmp_path / "a.csv")], "nope.map"),
        (["predict", MAP, "--grid-resolution", "0", "--out", str(tmp_path / "a.tif")], "--grid-resolution"),
        (["predict", MAP, "--grid-resolution", "-5", "--out", str(tmp_path / "a.nc")], "positive"),
        (["predict", MAP, "--grid-resolution", "10", "--extent", "5000", "6000", "0", "10",
          "--out", str(tmp_path / "a.tif")], "outside"),
        (["predict", MAP, "--grid-resolution", "100", "--out", str(exists)], "--force"),
        (["predict", MAP, "--grid-resolution", "100", "--out", str(tmp_path / "a.png")], ".tif"),
        (["predict", MAP, "--out", str(tmp_path / "a.tif")], "--grid-resolution"),
        (["predict", MAP, "--grid-resolution", "0.01", "--max-memory", "1M", "--out", str(tmp_path / "a.tif")],
         "--max-memory"),
        (["predict", MAP, str(pts), "--out", str(pts), "--force"], "input file"),
        (["predict", MAP, str(pts), "--lonlat", "--out", str(tmp_path / "a.csv")], "projection origin"),
        (["predict", MAP, str(pts), "--out", str(tmp_path / "missing" / "a.csv")], "create it first"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        _one_line_error(capsys, words)
    assert exists.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists.tif", "p.xyz"]


def test_cli_device(tmp_path, smap, capsys, monkeypatch):
    """predict --device: cuda without CUDA is one line naming the flag and the fix (exit 2, nothing
    written); auto falls back to the CPU and writes the same numbers as the default."""
    monkeypatch.setattr("torch.cuda.is_available", lambda: False)
    xy = np.random.default_rng(2).uniform(0, 1000, (30, 2))
    pts = tmp_path / "pts.xyz"
    np.savetxt(pts, xy)
    out = tmp_path / "pred.csv"
    assert main(["predict", MAP, str(pts), "--out", str(out), "--quiet", "--device", "cuda"]) == 2
    _one_line_error(capsys, "--device 'cuda'", "CUDA is not available", "--device cpu")
    assert not out.exists()
    assert main(["predict", MAP, str(pts), "--out", str(out), "--quiet", "--device", "auto"]) == 0
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    mean, std, std_n = predict_points(smap, xy)
    np.testing.assert_array_equal(table[:, 2], mean)
    np.testing.assert_array_equal(table[:, 4], std_n)
    with pytest.raises(ValueError, match="CUDA is not available"):
        predict_grid(smap, None, 100.0, device="cuda")


# ---------------------------------------------------------------------------- CRS (pyproj)
def _map_with_crs(tmp_path, crs: dict) -> str:
    m = SVGPMap.load(MAP)
    m.metadata["data_source"] = {"projection": crs}
    path = tmp_path / "crs.map"
    m.save(path)
    return str(path)


def test_crs_round_trip_lonlat_train_predict_10km(tmp_path, capsys):
    """lon/lat CSV -> train-map (local TM stored in the map) -> predict at lon/lat: back within 1 mm."""
    pyproj = pytest.importorskip("pyproj")
    rng = np.random.default_rng(0)
    t = pyproj.Transformer.from_crs("+proj=tmerc +lat_0=58.25 +lon_0=11.5 +ellps=WGS84", "EPSG:4326", always_xy=True)
    e, n = rng.uniform(-5000, 5000, (2, 400))  # a 10 km square
    lon, lat = t.transform(e, n)
    z = -40.0 - 0.002 * e + 0.001 * n
    train = tmp_path / "soundings.csv"
    train.write_text("lon,lat,depth\n" + "".join(f"{a:.12f},{b:.12f},{-c:.3f}\n" for a, b, c in zip(lon, lat, z)))
    mp = tmp_path / "ll.map"
    assert main(["train-map", str(train), "--out", str(mp), "--inducing", "16", "--steps", "20", "--batch", "100",
                 "--quiet"]) == 0
    crs = map_crs(SVGPMap.load(mp))
    assert crs is not None and crs["type"] == "local_tm" and pyproj.CRS.from_wkt(crs["wkt"]).is_projected
    pts = tmp_path / "at.csv"
    pts.write_text("lon,lat\n" + "".join(f"{a:.12f},{b:.12f}\n" for a, b in zip(lon[:50], lat[:50])))
    out = tmp_path / "pred.csv"
    capsys.readouterr()
    assert main(["predict", str(mp), str(pts), "--out", str(out), "--quiet"]) == 0
    tab = np.genfromtxt(out, delimiter=",", names=True)
    err_m = np.hypot((tab["lon"] - lon[:50]) * 111_320 * np.cos(np.radians(58.25)), (tab["lat"] - lat[:50]) * 111_000)
    assert err_m.max() < 1e-3
    xy = lonlat_to_map(lon[:50], lat[:50], crs)
    np.testing.assert_allclose(np.column_stack([tab["x"], tab["y"]]), xy, atol=1e-3)
    # metric points in the map frame also get their lon/lat, through the map's CRS
    xyf = tmp_path / "xy.csv"
    np.savetxt(xyf, xy, delimiter=",", header="x,y", comments="")
    assert main(["predict", str(mp), str(xyf), "--out", str(out), "--force", "--quiet"]) == 0
    tab2 = np.genfromtxt(out, delimiter=",", names=True)
    np.testing.assert_allclose(tab2["lon"], lon[:50], atol=1e-9)
    np.testing.assert_allclose(tab2["mean"], tab["mean"], atol=1e-6)


def test_predict_points_given_in_an_epsg_crs(tmp_path, smap, capsys):
    pyproj = pytest.importorskip("pyproj")
    tm = crs_for_lonlat([], [], ORIGIN)
    mp = _map_with_crs(tmp_path, tm)
    lon, lat = local_to_lonlat(np.array([[100.0, 200.0], [900.0, 800.0]]), tm)
    ux, uy = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True).transform(lon, lat)
    f = tmp_path / "utm.csv"
    f.write_text("x,y\n" + "".join(f"{a:.4f},{b:.4f}\n" for a, b in zip(ux, uy)))
    out = tmp_path / "p.csv"
    assert main(["predict", mp, str(f), "--crs", "EPSG:32632", "--out", str(out), "--quiet"]) == 0
    tab = np.genfromtxt(out, delimiter=",", names=True)
    np.testing.assert_allclose(np.column_stack([tab["x"], tab["y"]]), [[100.0, 200.0], [900.0, 800.0]], atol=1e-3)
    np.testing.assert_allclose(tab["lon"], lon, atol=1e-8)
    mean, _, _ = predict_points(smap, np.column_stack([tab["x"], tab["y"]]))
    np.testing.assert_allclose(tab["mean"], mean, atol=1e-9)
    capsys.readouterr()
    assert main(["predict", MAP, str(f), "--crs", "EPSG:32632", "--out", str(out), "--force", "--quiet"]) == 2
    _one_line_error(capsys, "no CRS")


def test_geotiff_and_netcdf_carry_the_map_crs(tmp_path, smap):
    rasterio = pytest.importorskip("rasterio")
    xr = pytest.importorskip("xarray")
    pyproj = pytest.importorskip("pyproj")
    x0, y0 = 640_000.0, 6_460_000.0
    proj = crs_for_projected("EPSG:32632", [x0], [y0])
    assert proj["origin"] == [x0, y0]
    for crs in (crs_for_lonlat([], [], ORIGIN), proj):
        mp = _map_with_crs(tmp_path, crs)
        ox, oy = crs["origin"]
        x, y, mean, std = predict_grid(smap, (0, 1000, 0, 600), 100.0)
        tif, nc = tmp_path / f"g_{crs['type']}.tif", tmp_path / f"g_{crs['type']}.nc"
        for out in (tif, nc):
            assert main(["predict", mp, "--grid-resolution", "100", "--extent", "0", "1000", "0", "600",
                         "--out", str(out), "--quiet"]) == 0
        with rasterio.open(tif) as ds:
            assert ds.crs is not None and pyproj.CRS.from_wkt(ds.crs.to_wkt()) == pyproj.CRS.from_wkt(crs["wkt"])
            assert (ds.transform.c, ds.transform.f) == (ox + 0.0, oy + 600.0)
            np.testing.assert_array_equal(ds.read(1), mean[::-1])
            np.testing.assert_array_equal(ds.read(2), std[::-1])
            lon, lat = pyproj.Transformer.from_crs(ds.crs.to_wkt(), "EPSG:4326", always_xy=True).transform(
                *ds.xy(5, 5))
        np.testing.assert_allclose([lon, lat], np.ravel(local_to_lonlat([[x[5], y[-6]]], crs)), atol=1e-9)
        with xr.open_dataset(nc) as ds:
            assert ds["mean"].attrs["grid_mapping"] == "crs" and ds["std"].attrs["grid_mapping"] == "crs"
            assert pyproj.CRS.from_wkt(ds["crs"].attrs["crs_wkt"]) == pyproj.CRS.from_wkt(crs["wkt"])
            assert pyproj.CRS.from_cf(ds["crs"].attrs).is_projected
            np.testing.assert_allclose(ds["x"].values, x + ox)
            np.testing.assert_allclose(ds["y"].values, y + oy)
            np.testing.assert_array_equal(ds["mean"].values, mean)
            np.testing.assert_array_equal(ds["std"].values, std)


def test_train_map_crs_flag_stores_the_projected_crs(tmp_path, capsys):
    """train-map --crs EPSG:32633: the map keeps that CRS; predict takes lon/lat and gives UTM-consistent x/y."""
    pyproj = pytest.importorskip("pyproj")
    rng = np.random.default_rng(2)
    e, n = 500_000.0 + rng.uniform(-2000, 2000, 300), 6_455_000.0 + rng.uniform(-2000, 2000, 300)
    f = tmp_path / "utm.csv"
    f.write_text("easting,northing,z\n" + "".join(f"{a:.3f},{b:.3f},{-40 - 0.001 * (a - 5e5):.3f}\n"
                                                   for a, b in zip(e, n)))
    mp = tmp_path / "utm.map"
    assert main(["train-map", str(f), "--crs", "EPSG:32633", "--mode", "di", "--inducing", "16", "--steps", "20",
                 "--batch", "100", "--out", str(mp), "--quiet"]) == 0
    crs = map_crs(SVGPMap.load(mp))
    assert crs is not None and crs["type"] == "projected" and crs["origin"] == [500_000.0, 6_455_000.0]
    assert pyproj.CRS.from_wkt(crs["wkt"]).to_epsg() == 32633
    lon, lat = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(e[:5], n[:5])
    pts = tmp_path / "ll.csv"
    pts.write_text("lon,lat\n" + "".join(f"{a:.10f},{b:.10f}\n" for a, b in zip(lon, lat)))
    out = tmp_path / "p.csv"
    assert main(["predict", str(mp), str(pts), "--out", str(out), "--quiet"]) == 0
    tab = np.genfromtxt(out, delimiter=",", names=True)
    np.testing.assert_allclose(tab["x"], e[:5] - 500_000.0, atol=1e-3)
    np.testing.assert_allclose(tab["y"], n[:5] - 6_455_000.0, atol=1e-3)
