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
