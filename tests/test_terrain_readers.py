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
