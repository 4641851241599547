"""Tests of auvgp_env.sim.terrain_readers: the extension registry and its errors (the formats: test_terrain_io)."""

import numpy as np
import pytest

from auvgp_env.sim import terrain_readers as R


def test_supported_extensions_come_from_the_registry():
    assert R.SUPPORTED_EXTENSIONS == tuple(R._READERS)
    assert set(R.SUPPORTED_EXTENSIONS) == {".npy", ".npz", ".xyz", ".txt", ".csv", ".tif", ".tiff", ".nc"}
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
