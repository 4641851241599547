"""Bundled default maps: present, loadable, the right kind and extent; regeneration is reproducible."""

import numpy as np
import pytest
import torch

from auvgp_env.cli import main
from auvgp_env.envs.default_maps import DefaultMapsConfig, build_default_maps, default_map_path
from maps.svgp_map import SVGPMap


@pytest.mark.parametrize("kind", ["di", "ui"])
def test_bundled_maps_exist_and_are_small(kind):
    p = default_map_path(kind)
    # Shipped inside the wheel: a few MB at most (S = 400 in float64 is ~1.3 MB).
    assert p.is_file() and p.stat().st_size < 2_000_000
    m = SVGPMap.load(p)
    assert m.metadata["input_mode"] == kind
    assert m.extent == (0.0, 1000.0, 0.0, 1000.0)
    assert m.num_inducing == DefaultMapsConfig().num_inducing
    cfg = m.metadata["default_map"]["default_maps_config"]
    assert cfg["yaw_rate_std"] == 1e-3 and cfg["num_inducing"] == m.num_inducing


def test_bad_kind():
    with pytest.raises(ValueError, match="'di' or 'ui'"):
        default_map_path("xx")


def test_regeneration_is_reproducible(tmp_path):
    # A tiny configuration of the same pipeline (survey → propagate → train → save), twice.
    cfg = DefaultMapsConfig(max_points=2000, num_inducing=16, max_steps=3, batch_size=500)
    a = build_default_maps(tmp_path / "a", cfg, ("ui",))
    b = build_default_maps(tmp_path / "b", cfg, ("ui",))
    ma, mb = SVGPMap.load(a["ui"]), SVGPMap.load(b["ui"])
    sa, sb = ma.model.state_dict(), mb.model.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    q = np.array([[500.0, 500.0], [100.0, 900.0]])
    assert np.array_equal(ma.predict(q)[0], mb.predict(q)[0])


def test_cli(tmp_path, capsys):
    rc = main(["default-maps", "--out-dir", str(tmp_path), "--kinds", "di", "--num-inducing", "16",
               "--max-steps", "2", "--max-points", "1000"])
    assert rc == 0 and (tmp_path / "default_di.map").is_file()
    assert "wrote DI map" in capsys.readouterr().out
