"""``auvgp_env.sim.crs``: the map frame's CRS (local transverse Mercator, projected input, the fallback)."""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np
import pytest

from auvgp_env.sim import crs as C

pyproj = pytest.importorskip("pyproj")


def _square(lon0: float, lat0: float, side_m: float, n: int = 21) -> tuple[np.ndarray, np.ndarray]:
    """A lon/lat lattice about (lon0, lat0) spanning ``side_m`` (a TM about the centre, inverted)."""
    t = pyproj.Transformer.from_crs(f"+proj=tmerc +lat_0={lat0} +lon_0={lon0} +ellps=WGS84", "EPSG:4326",
                                    always_xy=True)
    s = np.linspace(-side_m / 2, side_m / 2, n)
    X, Y = np.meshgrid(s, s)
    lon, lat = t.transform(X.ravel(), Y.ravel())
    return np.asarray(lon), np.asarray(lat)


def test_local_tm_round_trip_10km_within_1mm():
    lon, lat = _square(11.5, 58.25, 10_000.0)
    crs = C.crs_for_lonlat(lon, lat)
    assert crs["type"] == "local_tm" and json.loads(json.dumps(crs)) == crs  # JSON-able, metadata-ready
    assert crs["origin_lon_deg"] == pytest.approx(11.5, abs=1e-4)
    xy = C.lonlat_to_map(lon, lat, crs)
    assert np.abs(xy).max() == pytest.approx(5000.0, abs=5.0)  # metres about the bounding-box centre
    lon2, lat2 = C.map_to_lonlat(xy, crs)
    # 1 mm is ~9e-9 degrees of latitude
    err_m = np.hypot((lon2 - lon) * 111_320 * np.cos(np.radians(lat)), (lat2 - lat) * 110_574)
    assert err_m.max() < 1e-3
    # true distances: the TM errs < 1e-5 over 10 km (the fallback ~0.14 % at this latitude)
    geod = pyproj.Geod(ellps="WGS84")
    _, _, d = geod.inv(lon[0], lat[0], lon[-1], lat[-1])
    assert np.hypot(*(xy[-1] - xy[0])) == pytest.approx(d, rel=1e-5)


def test_projected_input_keeps_its_crs():
    x = 500_000.0 + np.array([-3000.0, 0.0, 4200.0])
    y = 6_455_000.0 + np.array([-2000.0, 0.0, 1000.0])
    crs = C.crs_for_projected("EPSG:32633", x, y)
    assert crs["type"] == "projected" and crs["input"] == "EPSG:32633"
    assert crs["origin"] == [501_000.0, 6_454_000.0]  # the centre to 1 km
    assert pyproj.CRS.from_wkt(crs["wkt"]).to_epsg() == 32633
    xy = C.to_map(x, y, crs, "EPSG:32633")
    np.testing.assert_allclose(xy, np.column_stack([x - 501_000.0, y - 6_454_000.0]), atol=1e-6)
    lon, lat = C.map_to_lonlat(xy, crs)
    ref = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(x, y)
    np.testing.assert_allclose(lon, ref[0], atol=1e-9)
    np.testing.assert_allclose(lat, ref[1], atol=1e-9)
    np.testing.assert_allclose(C.lonlat_to_map(lon, lat, crs), xy, atol=1e-6)
    for bad, words in (("EPSG:4326", "geographic"), ("EPSG:999999", "not a CRS")):
        with pytest.raises(ValueError, match=words):
            C.crs_for_projected(bad, x, y)


def test_fallback_warns_above_its_01_percent_extent(monkeypatch):
    """Without pyproj (its import made to fail): the equirectangular fallback, and its warning."""
    lon_s, lat_s = _square(11.5, 45.0, 5_000.0)
    lon_l, lat_l = _square(11.5, 45.0, 50_000.0)
    monkeypatch.setitem(sys.modules, "pyproj", None)  # import pyproj -> ImportError
    assert not C.have_pyproj()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        small = C.crs_for_lonlat(lon_s, lat_s)  # 5 km at 45 deg: under 0.1 %
    assert small["type"] == "local_equirectangular_wgs84" and small["wkt"] is None
    with pytest.warns(UserWarning, match=r"pyproj is not installed.*0\.\d+ %.*auvgp-env\[geo\]"):
        big = C.crs_for_lonlat(lon_l, lat_l)
    xy = C.lonlat_to_map(lon_l, lat_l, big)
    lon2, lat2 = C.map_to_lonlat(xy, big)  # the fallback's own inverse is exact
    np.testing.assert_allclose(lon2, lon_l, atol=1e-10)
    np.testing.assert_allclose(lat2, lat_l, atol=1e-10)
    with pytest.raises(ValueError, match="needs pyproj"):
        C.crs_for_projected("EPSG:32633", [0.0], [0.0])


@pytest.mark.parametrize("lat0, limit_km", [(30.0, 22.0), (45.0, 12.7), (60.0, 7.4)])
def test_fallback_error_figure_matches_pyproj(lat0, limit_km):
    """The docstring's figure: the fallback reaches 0.1 % at ~13 km at 45 deg (measured with geodesics)."""
    from auvgp_env.sim.terrain_io import project_lonlat

    geod = pyproj.Geod(ellps="WGS84")
    for side, over in ((0.9 * limit_km * 1e3, False), (1.1 * limit_km * 1e3, True)):
        lon, lat = _square(11.5, lat0, side)
        x, y = project_lonlat(lon, lat, 11.5, lat0)
        a, b = np.random.default_rng(0).integers(0, lon.size, (2, 3000))
        a, b = a[a != b], b[a != b]
        d = geod.inv(lon[a], lat[a], lon[b], lat[b])[2]
        rel = np.max(np.abs(np.hypot(x[a] - x[b], y[a] - y[b]) / d - 1))
        assert (rel > 1e-3) == over, (side, rel)
        assert (C.equirectangular_error(lat, lat0) > 1e-3) == over


def test_projected_with_an_explicit_origin_names_the_data_centre():
    # A projected terrain grid stays in its CRS's metres (origin 0, 0); lon/lat name the data's
    # centre, not the CRS's false origin (UTM 33N's (0, 0) is near 10.5°E, 0°N).
    x = np.array([500_000.0, 504_000.0])
    y = np.array([6_500_000.0, 6_503_000.0])
    crs = C.crs_for_projected("EPSG:32633", x, y, origin=(0.0, 0.0))
    assert crs["origin"] == [0.0, 0.0] and crs["epsg"] == 32633 and "UTM zone 33N" in crs["name"]
    ref = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(502_000.0, 6_501_500.0)
    assert (crs["origin_lon_deg"], crs["origin_lat_deg"]) == pytest.approx(ref, abs=1e-9)
    np.testing.assert_allclose(C.to_map(x, y, crs, "EPSG:32633"), np.column_stack([x, y]), atol=1e-6)
    # a WKT input (what a GeoTIFF gives) is labelled by its EPSG code
    wkt = pyproj.CRS.from_epsg(32633).to_wkt()
    assert C.crs_for_projected(wkt, x, y, origin=(0.0, 0.0))["input"] == "EPSG:32633"
    with pytest.raises(ValueError, match="only metres"):
        C.crs_for_projected("EPSG:2263", x, y)  # NY State Plane, US survey feet
    with pytest.raises(ValueError, match="finite"):
        C.crs_for_projected("EPSG:32633", x, y, origin=(np.nan, 0.0))


def test_crs_kind_and_description():
    assert C.crs_kind("EPSG:4326") == ("geographic", "EPSG:4326")
    assert C.crs_kind(pyproj.CRS.from_epsg(32633).to_wkt()) == ("projected", "EPSG:32633")
    with pytest.raises(ValueError, match="does not know"):
        C.crs_kind("EPSG:999999")
    lon, lat = _square(-70.25, -33.5, 2_000.0)
    tm = C.crs_for_lonlat(lon, lat)
    assert C.describe_crs(tm) == "local transverse Mercator (pyproj) about 70.2500°W 33.5000°S"
    pr = C.crs_for_projected("EPSG:32633", [500_000.0], [6_500_000.0])
    d = C.describe_crs(pr)
    assert d.startswith("projected EPSG:32633 (WGS 84 / UTM zone 33N)") and "origin (500000, 6500000) m" in d
    assert C.describe_crs(None) == "plain metres (no CRS)"
    eq = {"type": C.EQUIRECT, "wkt": None, "proj": None, "origin": [0.0, 0.0], "origin_lon_deg": 1.0,
          "origin_lat_deg": 2.0}
    assert C.describe_crs(eq).startswith("local equirectangular fallback (no pyproj")
