"""Missions, UI datasets and maps inherit the CRS of the terrain they were simulated over (issue 15).

A survey simulated over a projected GeoTIFF (EPSG:32633) carries the GeoTIFF's CRS through
``Mission.save``/``load`` and ``auvgp propagate``; ``auvgp train-map`` writes it into the map
(``metadata["data_source"]["projection"]``), so ``auvgp predict`` gives lon/lat back and the
GeoTIFF/NetCDF exports are georeferenced. A procedural terrain has no CRS, and nothing claims one.
"""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.cli import main
from auvgp_env.sim.mission import Mission, metadata_crs, terrain_crs
from auvgp_env.sim.simulate import _summary, simulate_survey, simulate_transect
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain_gen import make_terrain
from auvgp_env.sim.terrain_io import load_terrain
from auvgp_env.uncertainty.inputs import UncertainInputs
from maps.map_products import map_crs
from maps.points_io import load_points
from maps.svgp_map import SVGPMap

rasterio = pytest.importorskip("rasterio", reason="GeoTIFF terrains need the geo extra (rasterio)")
pyproj = pytest.importorskip("pyproj", reason="CRS transforms need the geo extra (pyproj)")

# Lower-left corner of the grid in EPSG:32633 (UTM 33N) metres: near 15°E 58.6°N.
_X0, _Y0 = 500_000.0, 6_500_000.0
_CELL, _N = 5.0, 48  # 240 m x 240 m: a few survey loops at 32 beams, seconds to simulate
# Map-frame points to predict at, well inside the survey (the frame is the CRS's own metres).
_QUERY = np.array([[_X0 + 60.0, _Y0 + 70.0], [_X0 + 120.0, _Y0 + 120.0], [_X0 + 181.5, _Y0 + 150.25]])
# 1 mm: the bound for a lon/lat round trip, converted to degrees below at the grid's latitude.
_TOL_M = 1e-3


def _utm_geotiff(path):
    """A 48 x 48 cell GeoTIFF in EPSG:32633 with a smooth seabed (-40 m +- 3 m, z up)."""
    from rasterio.transform import from_origin

    j, i = np.mgrid[0:_N, 0:_N]  # row 0 is the northern edge in a GeoTIFF
    z = -40.0 + 3.0 * np.sin(i / 7.0) * np.cos(j / 9.0)
    with rasterio.open(path, "w", driver="GTiff", height=_N, width=_N, count=1, dtype="float64", crs="EPSG:32633",
                       transform=from_origin(_X0, _Y0 + _N * _CELL, _CELL, _CELL)) as ds:
        ds.write(z, 1)


def _metres_apart(lon_a, lat_a, lon_b, lat_b):
    """Distances (m) between lon/lat points on WGS84 (pyproj's geodesic: the same yardstick as the issue's)."""
    _, _, d = pyproj.Geod(ellps="WGS84").inv(lon_a, lat_a, lon_b, lat_b)
    return np.abs(np.asarray(d))


@pytest.fixture(scope="module")
def utm_survey(tmp_path_factory):
    """The GeoTIFF, its terrain, a survey mission over it (via ``auvgp simulate``) and its UI dataset."""
    d = tmp_path_factory.mktemp("utm")
    tif = d / "utm.tif"
    _utm_geotiff(tif)
    mpath, uipath = d / "survey.npz", d / "survey.ui.npz"
    assert main(["simulate", "--terrain", str(tif), "--beams", "32", "--altitude", "15", "--seed", "1",
                 "--out", str(mpath)]) == 0
    assert main(["propagate", str(mpath), "--out", str(uipath)]) == 0
    return {"dir": d, "tif": tif, "terrain": load_terrain(tif), "mission": mpath, "ui": uipath}


def test_mission_and_ui_dataset_carry_the_terrain_crs(utm_survey):
    terrain = utm_survey["terrain"]
    want = terrain_crs(terrain.metadata)
    assert want is not None and want["type"] == "projected" and want["epsg"] == 32633
    assert want["origin"] == [0.0, 0.0]  # the terrain keeps the GeoTIFF's own metres
    m = Mission.load(utm_survey["mission"])  # through Mission.save (auvgp simulate) and load
    assert m.metadata["projection"] == want and m.crs == want
    assert m.subset(np.arange(5)).crs == want
    ui = UncertainInputs.load(utm_survey["ui"])
    assert ui.metadata["projection"] == want
    for ps in (load_points(utm_survey["mission"]), load_points(utm_survey["ui"], mission=utm_survey["mission"]),
               load_points(utm_survey["ui"])):
        assert ps.metadata["projection"] == want
    # the mission's points really are in the GeoTIFF's metres (inside its extent)
    assert _X0 < float(ps.xy[:, 0].min()) and float(ps.xy[:, 0].max()) < _X0 + _N * _CELL


def test_old_missions_read_the_crs_from_their_terrain_metadata(utm_survey):
    m = Mission.load(utm_survey["mission"])
    md = {k: v for k, v in m.metadata.items() if k != "projection"}  # a mission simulated before the key
    assert metadata_crs(md) == m.crs
    old = {"projection": {"method": "local_equirectangular_wgs84", "lon0": 11.5, "lat0": 58.2}}
    assert terrain_crs(old) == {"type": "local_equirectangular_wgs84", "wkt": None, "proj": None,
                                "origin": [0.0, 0.0], "origin_lon_deg": 11.5, "origin_lat_deg": 58.2}


def test_map_from_a_mission_predicts_back_in_lonlat_and_exports_its_crs(utm_survey, capsys):
    d = utm_survey["dir"]
    want = terrain_crs(utm_survey["terrain"].metadata)
    mapf = d / "map.pt"
    assert main(["train-map", str(utm_survey["ui"]), "--mission", str(utm_survey["mission"]), "--mode", "ui",
                 "--inducing", "16", "--steps", "20", "--batch", "256", "--quiet", "--out", str(mapf)]) == 0
    err = capsys.readouterr().err
    assert "map frame CRS (from the ui's terrain): projected EPSG:32633" in err
    smap = SVGPMap.load(mapf)
    assert smap.metadata["data_source"]["projection"] == want and map_crs(smap) == want

    # points in the map frame -> predict -> lon/lat columns equal pyproj's own transform to 1 mm
    pts = d / "query.csv"
    np.savetxt(pts, _QUERY, delimiter=",", header="x,y", comments="", fmt="%.6f")
    out = d / "pred.csv"
    assert main(["predict", str(mapf), str(pts), "--out", str(out), "--quiet"]) == 0
    table = np.genfromtxt(out, delimiter=",", names=True)
    lon_ref, lat_ref = pyproj.Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(
        _QUERY[:, 0], _QUERY[:, 1])
    assert np.all(_metres_apart(table["lon"], table["lat"], lon_ref, lat_ref) < _TOL_M)
    assert np.all(np.isfinite(table["mean"])) and np.all(np.abs(table["mean"] + 40.0) < 10.0)  # near the seabed
    # and lon/lat in -> the same map-frame points back (to 1 mm)
    ll = d / "query_ll.csv"
    np.savetxt(ll, np.column_stack([lon_ref, lat_ref]), delimiter=",", header="lon,lat", comments="", fmt="%.12f")
    out_ll = d / "pred_ll.csv"
    assert main(["predict", str(mapf), str(ll), "--lonlat", "--out", str(out_ll), "--quiet"]) == 0
    back = np.genfromtxt(out_ll, delimiter=",", names=True)
    np.testing.assert_allclose(np.column_stack([back["x"], back["y"]]), _QUERY, atol=_TOL_M)
    np.testing.assert_allclose(back["mean"], table["mean"], atol=1e-6)  # the same points: the same answer

    # grid exports: the GeoTIFF and the NetCDF carry EPSG:32633, coordinates in its metres
    tif, nc = d / "grid.tif", d / "grid.nc"
    for f in (tif, nc):
        assert main(["predict", str(mapf), "--grid-resolution", "20", "--out", str(f), "--quiet"]) == 0
    with rasterio.open(tif) as ds:
        assert ds.crs.to_epsg() == 32633
        ext = smap.extent  # the grid starts at the map's lower-left corner, in EPSG:32633 metres
        assert ds.bounds.left == pytest.approx(ext[0], abs=1e-6) and ds.bounds.bottom == pytest.approx(ext[2], abs=1e-6)
        assert _X0 < ds.bounds.left < _X0 + _N * _CELL
    netcdf4 = pytest.importorskip("netCDF4")
    with netcdf4.Dataset(nc) as ds:
        assert pyproj.CRS.from_wkt(ds["crs"].crs_wkt).to_epsg() == 32633
        assert float(ds["x"][0]) == pytest.approx(ext[0] + 10.0, abs=1e-6)  # first cell centre: half a 20 m cell in


def test_lonlat_terrain_mission_carries_its_transverse_mercator(tmp_path):
    lon = np.linspace(11.50, 11.51, 40)
    lat = np.linspace(58.20, 58.205, 30)
    f = tmp_path / "ll.npz"
    np.savez(f, lon=lon, lat=lat, z=-30.0 + 0.0 * lat[:, None] * lon[None, :])
    t = load_terrain(f)
    m = simulate_transect(t, (-100.0, 0.0), 0.0, 60.0, seed=0)
    assert m.crs is not None and m.crs["type"] == "local_tm" and m.crs == terrain_crs(t.metadata)
    assert m.crs["origin_lon_deg"] == pytest.approx(11.505) and m.crs["origin_lat_deg"] == pytest.approx(58.2025)
    # rescaled to an AUV-scale seabed (metres_per_cell): its metres are no longer the CRS's, so no CRS
    small = load_terrain(f, metres_per_cell=2.0)
    assert "projection" in small.metadata and terrain_crs(small.metadata) is None
    x0, _, y0, y1 = small.extent
    assert simulate_transect(small, (x0 + 5.0, 0.5 * (y0 + y1)), 0.0, 40.0, seed=0).crs is None


def test_procedural_terrain_gives_no_projection(tmp_path, capsys):
    t = make_terrain("default", seed=0, size_m=(200.0, 200.0), resolution_m=4.0)
    m = simulate_survey(t, seed=0, sonar=SonarConfig(n_beams=16), altitude=15.0)
    assert m.crs is None and "projection" not in m.metadata
    assert "map frame CRS: plain metres (no CRS)" in _summary(m)
    f, mapf = tmp_path / "m.npz", tmp_path / "map.pt"
    m.save(f)
    assert Mission.load(f).crs is None
    assert "projection" not in load_points(f).metadata
    assert main(["train-map", str(f), "--mode", "di", "--inducing", "8", "--steps", "5", "--quiet",
                 "--out", str(mapf)]) == 0
    assert "map frame CRS (from the mission's terrain): plain metres (no CRS)" in capsys.readouterr().err
    assert map_crs(SVGPMap.load(mapf)) is None


def test_far_from_the_origin_propagation_works_in_a_local_frame(utm_survey):
    """A UTM survey (|x| ~ 6.5e6 m) gives the same UI covariances as the same survey flown at the origin.

    Before the local frame, the left-perturbation term ``x^ N da`` at 6.5e6 m made every covariance
    need repair and sigma_xy ~1000 km; now both frames agree to round-off.
    """
    from auvgp_env.sim.terrain import Terrain
    from auvgp_env.uncertainty.propagate import local_frame_offset, propagate_mission

    t = utm_survey["terrain"]
    here = Mission.load(utm_survey["mission"])
    assert local_frame_offset(here.poses_dr).tolist() == [_X0, _Y0, 0.0]  # the first DR position, to 1 km
    local = Terrain(t.z, t.x - _X0, t.y - _Y0, name="local")
    sonar = here.sonar
    there = simulate_survey(local, seed=1, sonar=sonar, altitude=15.0)
    assert local_frame_offset(there.poses_dr).tolist() == [0.0, 0.0, 0.0]
    ui_far, ui_near = UncertainInputs.load(utm_survey["ui"]), propagate_mission(there)
    assert len(ui_far) == len(ui_near) and ui_far.metadata["local_frame_offset_m"] == [_X0, _Y0, 0.0]
    assert ui_far.stats["n_repaired"] == ui_near.stats["n_repaired"]
    # 1e-6 m: the two missions differ only by round-off of positions at 6.5e6 m (~1e-9 m per step)
    np.testing.assert_allclose(ui_far.mean - [_X0, _Y0, 0.0], ui_near.mean, atol=1e-6)
    np.testing.assert_allclose(ui_far.cov, ui_near.cov, atol=1e-9, rtol=1e-6)
    assert float(np.median(ui_far.sigma_xy)) < 5.0  # metres of DR drift over a 1000 s survey, not kilometres
