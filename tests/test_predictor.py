"""Tests for maps.predictor: the predictor registry (make_predictor, predictor_names, register_predictor)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

import maps.predictor as predictor_mod
from maps.compiled import CompiledPredictor
from maps.predictor import MapPredictor, make_predictor, predictor_names, register_predictor
from maps.raster import RasterPredictor
from maps.svgp_map import SVGPMap
from maps.svgp_model import make_model

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability


@pytest.fixture(scope="module")
def small_map() -> SVGPMap:
    """An untrained 20-inducing-point map over 0..50 m (q(u) = prior): enough to build predictors."""
    z = torch.as_tensor(np.random.default_rng(0).uniform(0.0, 50.0, (20, 2)))
    model, lik = make_model(z, nu=0.5, ard=True)
    return SVGPMap(model, lik, {"extent": [0.0, 50.0, 0.0, 50.0]})


def test_registered_names() -> None:
    assert {"compiled", "raster"} <= set(predictor_names())
    assert predictor_names() == tuple(sorted(predictor_names()))


def test_raster_by_name(small_map: SVGPMap) -> None:
    p = make_predictor("raster", small_map, resolution_m=5.0)
    assert isinstance(p, RasterPredictor) and isinstance(p, MapPredictor)
    assert p.resolution_m == 5.0
    want = small_map.raster(resolution_m=5.0).predict(np.array([[12.3, 40.1]]))
    # The factory is RasterPredictor(map, resolution_m) as small_map.raster is: same build, bit-identical.
    np.testing.assert_array_equal(p.predict(np.array([[12.3, 40.1]])), want)
    assert make_predictor("raster", small_map, resolution_m=5.0, margin_m=10.0).margin_m == 10.0


def test_compiled_by_name_ignores_resolution(small_map: SVGPMap) -> None:
    p = make_predictor("compiled", small_map, resolution_m=123.0)
    assert isinstance(p, CompiledPredictor)
    assert p.dtype == np.float64
    q = np.array([[1.0, 2.0], [30.0, 45.0]])
    # The factory is CompiledPredictor(map) with the defaults small_map.compiled() uses: same arithmetic.
    np.testing.assert_array_equal(p.predict(q)[0], small_map.compiled().predict(q)[0])


def test_unknown_name_lists_known(small_map: SVGPMap) -> None:
    with pytest.raises(ValueError, match=r"unknown map predictor 'grid'.*compiled.*raster"):
        make_predictor("grid", small_map)


def test_register_a_new_predictor(small_map: SVGPMap, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(predictor_mod, "_REGISTRY", dict(predictor_mod._REGISTRY))
    seen: dict[str, object] = {}

    def factory(svgp_map: SVGPMap, *, resolution_m: float = 1.0, **options: object) -> MapPredictor:
        seen.update(resolution_m=resolution_m, **options)
        return svgp_map.compiled()

    register_predictor("test-only", factory)
    assert "test-only" in predictor_names()
    p = make_predictor("test-only", small_map, resolution_m=2.5, flag=True)
    assert isinstance(p, CompiledPredictor)
    assert seen == {"resolution_m": 2.5, "flag": True}


def test_register_rejects_bad_entries() -> None:
    with pytest.raises(ValueError, match="non-empty string"):
        register_predictor("", lambda m, **kw: m)
    with pytest.raises(ValueError, match="callable"):
        register_predictor("x", 3)  # type: ignore[arg-type]  # the wrong type is the point


def test_registry_is_complete_in_a_fresh_process_importing_only_the_protocol_module() -> None:
    # CLI choices and config validators call predictor_names() before any map exists.
    code = "from maps.predictor import predictor_names; print(predictor_names())"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "('compiled', 'raster')"
