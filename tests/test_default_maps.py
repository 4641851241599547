"""Bundled default maps: present, loadable, the right kind and extent; regeneration is reproducible."""

import dataclasses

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


@pytest.mark.parametrize("kind", ["di", "ui"])
def test_bundled_maps_are_calibrated_on_held_out_lines(kind):
    # The maps are trained without every 4th straight survey line of the outer loops (5 of 20)
    # and calibrated on those lines (maps.calibrate.calibrate_map): before, the map is
    # overconfident on unseen soundings; after, the issue-12 bands hold, in sample and out of
    # sample (2-fold by line). The bands are the goal, not the fitted values (0.64-0.66, 0.96-0.97).
    m = SVGPMap.load(default_map_path(kind))
    rec = m.metadata["holdout"]
    assert rec["every"] == 4 and rec["line_ids"] == [3, 7, 11, 15, 19] and rec["n_lines_training_section"] == 20
    cal = m.metadata["calibration"]
    assert cal["variance_scale"] > 2.0  # the raw latent variance is several times too small
    r = cal["report"]
    assert r["before"]["within_1sigma"] < 0.55 and r["before"]["within_2sigma"] < 0.85
    for key in ("after", "cross_validated"):
        assert 0.60 <= r[key]["within_1sigma"] <= 0.76 and 0.90 <= r[key]["within_2sigma"] <= 0.98, (key, r[key])
    # Every predictor applies it: the map's variance is the calibrated one, the latent one is kept.
    q = np.array([[500.0, 500.0], [100.0, 900.0]])
    _, v_cal = m.predict(q)
    _, v_raw = m.predict(q, calibrated=False)
    np.testing.assert_allclose(v_cal, cal["variance_scale"] * v_raw + cal["model_error_var_m2"], rtol=1e-9)


def test_bad_kind():
    with pytest.raises(ValueError, match="'di' or 'ui'"):
        default_map_path("xx")


@pytest.mark.portability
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
    # The calibration on the held-out lines too (wall_s, the one timing field, is not stored).
    assert ma.metadata["calibration"] == mb.metadata["calibration"] and ma.metadata == mb.metadata
    assert np.array_equal(ma.predict(q)[1], mb.predict(q)[1])
    # Byte for byte: nothing time-dependent. Both builds run in this process (same CPU kernels, one torch
    # thread): determinism, not a claim that another machine rebuilds the same bytes.
    assert a["ui"].read_bytes() == b["ui"].read_bytes()


def test_held_out_lines_are_not_trained_on(tmp_path):
    # With K = 4 the held-out beams leave the training set; with K = 0 nothing is held out and
    # the map carries no calibration (the pre-calibration pipeline).
    cfg = DefaultMapsConfig(max_points=10**9, num_inducing=8, max_steps=1, batch_size=500)
    m4 = SVGPMap.load(build_default_maps(tmp_path / "k4", cfg, ("di",))["di"])
    m0 = SVGPMap.load(build_default_maps(tmp_path / "k0", dataclasses.replace(cfg, holdout_every=0), ("di",))["di"])
    d4, d0 = m4.metadata["default_map"], m0.metadata["default_map"]
    assert d0["n_heldout_beams"] == 0 and "calibration" not in m0.metadata and "holdout" not in m0.metadata
    assert d4["n_heldout_beams"] == m4.metadata["holdout"]["n_heldout_points"] > 0
    assert d4["n_training_beams"] + d4["n_heldout_beams"] == d0["n_training_beams"]  # a partition, nothing thinned
    assert m4.metadata["n_train"] == d4["n_training_beams"]
    assert m4.metadata["calibration"]["report"]["n_soundings"] == d4["n_heldout_beams"]


def test_cli(tmp_path, capsys):
    rc = main(["default-maps", "--out-dir", str(tmp_path), "--kinds", "di", "--num-inducing", "16",
               "--max-steps", "2", "--max-points", "1000"])
    assert rc == 0 and (tmp_path / "default_di.map").is_file()
    out = capsys.readouterr().out
    assert "wrote DI map" in out and "held-out lines: within 1σ" in out
