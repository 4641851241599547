"""Tests for maps.svgp_map (SVGPMap, its file format, checkpoint import) and the import-map CLI."""

from __future__ import annotations

import json
import os

import gpytorch
import numpy as np
import pytest
import torch

from auvgp_env.cli import main as cli
from maps.predictor import MapPredictor
from maps.svgp_map import MAP_SCHEMA_VERSION, SVGPMap, data_fingerprint
from maps.svgp_model import init_hyperparameters, make_model


def _train(nu: float = 0.5, ard: bool = True, S: int = 48, steps: int = 40, seed: int = 0) -> SVGPMap:
    """A small SVGP map trained briefly on a smooth synthetic seabed (float64)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    xy = torch.tensor(rng.uniform(0.0, 120.0, (1200, 2)))
    z = -30 + 3 * torch.sin(xy[:, 0] / 15) + 2 * torch.cos(xy[:, 1] / 25) + 0.05 * torch.randn(1200, dtype=torch.float64)
    model, lik = make_model(xy[rng.choice(1200, S, replace=False)], nu=nu, ard=ard)
    init_hyperparameters(model, lik, xy, z)
    opt = torch.optim.Adam(list(model.parameters()) + list(lik.parameters()), lr=0.05)
    elbo = gpytorch.mlls.VariationalELBO(lik, model, num_data=1200)
    model.train()
    lik.train()
    for _ in range(steps):
        idx = torch.randint(0, 1200, (200,))
        opt.zero_grad()
        (-elbo(model(xy[idx]), z[idx])).backward()
        opt.step()
    return SVGPMap(model, lik, {"extent": [0.0, 120.0, 0.0, 120.0], "input_mode": "di", "steps": steps})


@pytest.fixture(scope="module")
def trained() -> SVGPMap:
    return _train()


@pytest.fixture(scope="module")
def queries() -> np.ndarray:
    return np.random.default_rng(5).uniform(-10.0, 130.0, (400, 2))


def _old_layout_state(m: SVGPMap) -> dict[str, torch.Tensor]:
    """The map's state in the paper code's checkpoint layout (old GPyTorch names, no buffers)."""
    sd = m.model.state_dict()
    return {
        "variational_strategy.inducing_points": sd["variational_strategy.inducing_points"].clone(),
        "variational_strategy._variational_distribution.variational_mean": sd[
            "variational_strategy._variational_distribution.variational_mean"
        ].clone(),
        "variational_strategy._variational_distribution.chol_variational_covar": sd[
            "variational_strategy._variational_distribution.chol_variational_covar"
        ].clone(),
        "mean.constant": sd["mean.raw_constant"].reshape(1).clone(),  # pre-1.9 name and shape (1,)
        "cov.raw_outputscale": sd["cov.raw_outputscale"].clone(),
        "cov.base_kernel.raw_lengthscale": sd["cov.base_kernel.raw_lengthscale"].clone(),
        "likelihood.noise_covar.raw_noise": m.likelihood.state_dict()["noise_covar.raw_noise"].clone(),
    }


# ----------------------------------------------------------------------------- basics
def test_protocol_and_metadata(trained: SVGPMap) -> None:
    assert isinstance(trained, MapPredictor)
    md = trained.metadata
    assert md["nu"] == 0.5 and md["ard"] is True and md["num_inducing"] == 48 and md["kernel"] == "matern"
    json.dumps(md)
    assert trained.extent == (0.0, 120.0, 0.0, 120.0)


def test_extent_defaults_to_inducing_box() -> None:
    Z = torch.tensor([[1.0, 2.0], [5.0, -3.0], [4.0, 7.0]], dtype=torch.float64)
    m, lik = make_model(Z)
    assert SVGPMap(m, lik, {}).extent == (1.0, 5.0, -3.0, 7.0)


def test_constructor_validation() -> None:
    m, lik = make_model(torch.zeros(3, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="JSON"):
        SVGPMap(m, lik, {"bad": object()})
    with pytest.raises(ValueError, match="input_mode"):
        SVGPMap(m, lik, {"input_mode": "xx"})
    with pytest.raises(ValueError, match="extent"):
        SVGPMap(m, lik, {"extent": [0, 1, 2]})
    with pytest.raises(ValueError, match="SVGPModel"):
        SVGPMap(torch.nn.Linear(2, 1), lik, {})  # type: ignore[arg-type]


def test_predict_shapes_noise_and_mode_restored(trained: SVGPMap, queries: np.ndarray) -> None:
    trained.model.train()
    mean, var = trained.predict(queries.reshape(20, 20, 2))
    assert trained.model.training  # mode restored
    trained.model.eval()
    assert mean.shape == (20, 20) and var.shape == (20, 20) and mean.dtype == np.float64
    _, var_n = trained.predict(queries.reshape(20, 20, 2), include_noise=True)
    # include_noise adds exactly the likelihood noise (m²); float64 round-off only.
    np.testing.assert_allclose(var_n - var, trained.noise, rtol=1e-9, atol=1e-12)
    assert np.all(var > 0)
    # A trained map predicts the synthetic seabed to within a metre near the data.
    m0, _ = trained.predict([[60.0, 60.0]])
    truth = -30 + 3 * np.sin(4.0) + 2 * np.cos(60 / 25)
    assert abs(m0[0] - truth) < 1.0


def test_predict_nan_and_bad_input(trained: SVGPMap) -> None:
    mean, var = trained.predict([[10.0, 10.0], [np.nan, 3.0], [np.inf, 1.0]])
    assert np.isfinite(mean[0]) and np.isnan(mean[1:]).all() and np.isnan(var[1:]).all()
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        trained.predict(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="complex"):
        trained.predict(np.zeros((4, 2), dtype=complex))
    with pytest.raises(ValueError, match="numeric"):
        trained.predict([["a", "b"]])


# ----------------------------------------------------------------------------- save / load
def test_save_load_round_trip(trained: SVGPMap, queries: np.ndarray, tmp_path) -> None:
    p = tmp_path / "m.map"
    trained.save(p)
    back = SVGPMap.load(p)
    m1, v1 = trained.predict(queries)
    m2, v2 = back.predict(queries)
    # Same float64 parameters, same computation: bit-for-bit up to BLAS ordering.
    np.testing.assert_allclose(m2, m1, rtol=0, atol=1e-10)
    np.testing.assert_allclose(v2, v1, rtol=1e-10)
    assert back.metadata["schema_version"] == MAP_SCHEMA_VERSION
    assert back.metadata["input_mode"] == "di" and back.metadata["steps"] == 40
    assert "gpytorch" in back.metadata["package_versions"]
    assert back.extent == trained.extent


def test_load_rejects_bad_files(trained: SVGPMap, tmp_path) -> None:
    p = tmp_path / "m.map"
    trained.save(p)
    raw = p.read_bytes()
    (tmp_path / "trunc.map").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="corrupted, truncated"):
        SVGPMap.load(tmp_path / "trunc.map")
    (tmp_path / "junk.map").write_bytes(b"not a map at all")
    with pytest.raises(ValueError, match="not a readable"):
        SVGPMap.load(tmp_path / "junk.map")
    with pytest.raises(FileNotFoundError):
        SVGPMap.load(tmp_path / "missing.map")

    payload = trained.to_payload()
    bad = dict(payload, schema_version=MAP_SCHEMA_VERSION + 1)
    torch.save(bad, tmp_path / "schema.map")
    with pytest.raises(ValueError, match="schema version"):
        SVGPMap.load(tmp_path / "schema.map")

    bad = {k: v for k, v in payload.items() if k != "likelihood_state"}
    torch.save(bad, tmp_path / "nokey.map")
    with pytest.raises(ValueError, match="likelihood_state"):
        SVGPMap.load(tmp_path / "nokey.map")

    ms = dict(payload["model_state"])
    del ms["cov.raw_outputscale"]
    torch.save(dict(payload, model_state=ms), tmp_path / "nostate.map")
    with pytest.raises(ValueError, match="cov.raw_outputscale"):
        SVGPMap.load(tmp_path / "nostate.map")

    ms = dict(payload["model_state"])
    ms["variational_strategy.inducing_points"] = torch.zeros(7, 2, dtype=torch.float64)
    torch.save(dict(payload, model_state=ms), tmp_path / "shape.map")
    with pytest.raises(ValueError, match=r"inducing_points.*shape \(7, 2\)"):
        SVGPMap.load(tmp_path / "shape.map")

    md = json.loads(payload["metadata_json"])
    del md["nu"]
    torch.save(dict(payload, metadata_json=json.dumps(md)), tmp_path / "nonu.map")
    with pytest.raises(ValueError, match="'nu'"):
        SVGPMap.load(tmp_path / "nonu.map")


class _Evil:
    """An arbitrary object: a weights_only load must refuse to rebuild it."""


def test_load_never_unpickles_objects(tmp_path) -> None:
    torch.save({"format": "auvgp-svgp-map", "obj": _Evil()}, tmp_path / "evil.map")
    with pytest.raises(ValueError, match="not a readable"):
        SVGPMap.load(tmp_path / "evil.map")


# ----------------------------------------------------------------------------- checkpoint import
@pytest.fixture(scope="module")
def trained25() -> SVGPMap:
    return _train(nu=2.5, S=40, steps=30, seed=1)


def test_checkpoint_import_matches(trained25: SVGPMap, queries: np.ndarray, tmp_path) -> None:
    path = tmp_path / "paper.pth"
    torch.save(_old_layout_state(trained25), path)
    imported = SVGPMap.from_checkpoint(path, nu=2.5)
    m1, v1 = trained25.predict(queries)
    m2, v2 = imported.predict(queries)
    # Identical float64 parameters → identical predictive up to round-off.
    np.testing.assert_allclose(m2, m1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v2, v1, rtol=1e-9)
    assert bool(imported.model.variational_strategy.variational_params_initialized)
    # Importing the in-memory dict works the same.
    m3, _ = SVGPMap.from_checkpoint(_old_layout_state(trained25)).predict(queries)
    np.testing.assert_allclose(m3, m1, rtol=0, atol=1e-9)


def test_checkpoint_current_names_and_wrapped(trained25: SVGPMap, queries: np.ndarray) -> None:
    st = _old_layout_state(trained25)
    st["mean.raw_constant"] = st.pop("mean.constant").reshape(())
    m1, _ = trained25.predict(queries)
    m2, _ = SVGPMap.from_checkpoint({"state_dict": st}).predict(queries)
    np.testing.assert_allclose(m2, m1, rtol=0, atol=1e-9)


def test_checkpoint_errors_name_the_key(trained25: SVGPMap) -> None:
    for key in (
        "cov.raw_outputscale",
        "mean.constant",
        "likelihood.noise_covar.raw_noise",
        "variational_strategy._variational_distribution.chol_variational_covar",
    ):
        st = _old_layout_state(trained25)
        del st[key]
        with pytest.raises(ValueError, match=key.split(".")[-1]):
            SVGPMap.from_checkpoint(st)
    st = _old_layout_state(trained25)
    st["variational_strategy._variational_distribution.variational_mean"] = torch.zeros(3, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"variational_mean.*shape \(3,\)"):
        SVGPMap.from_checkpoint(st)
    st = _old_layout_state(trained25)
    st["variational_strategy.inducing_points"] = torch.zeros(40, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"inducing_points.*\(S, 2\)"):
        SVGPMap.from_checkpoint(st)
    st = _old_layout_state(trained25)
    st["cov.base_kernel.raw_lengthscale"] = torch.zeros(1, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="raw_lengthscale"):
        SVGPMap.from_checkpoint(st)
    with pytest.raises(ValueError, match="state dict"):
        SVGPMap.from_checkpoint([1, 2])  # type: ignore[arg-type]


def test_import_map_cli(trained25: SVGPMap, queries: np.ndarray, tmp_path, capsys) -> None:
    ck = tmp_path / "paper.pth"
    out = tmp_path / "imported.map"
    torch.save(_old_layout_state(trained25), ck)
    rc = cli(["import-map", str(ck), "--nu", "2.5", "--out", str(out), "--input-mode", "ui"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["num_inducing"] == 40 and summary["nu"] == 2.5
    back = SVGPMap.load(out)
    assert back.metadata["input_mode"] == "ui"
    m1, v1 = trained25.predict(queries)
    m2, v2 = back.predict(queries)
    np.testing.assert_allclose(m2, m1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v2, v1, rtol=1e-9)
    # A broken checkpoint is reported as one clear error line, exit status 2.
    (tmp_path / "bad.pth").write_bytes(b"garbage")
    assert cli(["import-map", str(tmp_path / "bad.pth"), "--out", str(tmp_path / "x.map")]) == 2
    assert "not a readable PyTorch checkpoint" in capsys.readouterr().err


def test_data_fingerprint() -> None:
    a = np.arange(6.0).reshape(3, 2)
    z = np.array([1.0, 2.0, 3.0])
    f = data_fingerprint(a, z)
    assert f.startswith("sha256:") and f == data_fingerprint(a.copy(), z.copy())
    assert f != data_fingerprint(a, z + 1e-12)  # any value change
    assert f != data_fingerprint(a.astype(np.float32), z)  # dtype
    assert f != data_fingerprint(a.reshape(2, 3), z)  # shape


def test_float32_model_round_trip(tmp_path) -> None:
    Z = torch.tensor(np.random.default_rng(0).uniform(0, 50, (20, 2)))
    model, lik = make_model(Z, nu=1.5, dtype=torch.float32)
    init_hyperparameters(model, lik, Z.float(), torch.linspace(-20, -10, 20))
    model.variational_strategy.variational_params_initialized.fill_(1)
    m = SVGPMap(model, lik, {})
    m.save(tmp_path / "f32.map")
    back = SVGPMap.load(tmp_path / "f32.map")
    assert back.metadata["model_dtype"] == "float32"
    assert back.model.variational_strategy.inducing_points.dtype == torch.float32
    q = np.random.default_rng(1).uniform(0, 50, (50, 2))
    np.testing.assert_array_equal(back.predict(q)[0], m.predict(q)[0])  # same dtype, same maths


class _Marker:
    """Unpickling this would create a marker file."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_bad_map_files_never_run_code_nor_advise_weights_only(trained: SVGPMap, tmp_path) -> None:
    """issue 16 defects 1 and 10: a pickle payload (raw or inside a torch archive) is refused without being
    executed; no message advises weights_only=False."""
    import pickle

    marker = tmp_path / "PWNED"
    raw = tmp_path / "raw.map"
    raw.write_bytes(pickle.dumps(_Marker(str(marker))))
    wrapped = tmp_path / "wrapped.map"
    torch.save({"format": "auvgp-svgp-map", "x": _Marker(str(marker))}, wrapped)
    text = tmp_path / "text.map"
    text.write_text("x y z\n1 2 3\n")
    for p in (raw, wrapped, text):
        with pytest.raises(ValueError, match="not a readable auvgp map file") as info:
            SVGPMap.load(p)
        assert "weights_only" not in str(info.value) and "\n" not in str(info.value)
    assert not marker.exists()


def test_save_is_atomic_and_follows_the_output_rule(trained: SVGPMap, tmp_path, monkeypatch) -> None:
    """issue 16 defects 2, 3, 4: save replaces atomically (no .tmp left), refuses its inputs, devices and
    missing folders, and replaces an existing file only with force."""
    p = tmp_path / "m.map"
    trained.save(p)
    old = p.read_bytes()

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        trained.save(p)
    monkeypatch.undo()
    assert p.read_bytes() == old and sorted(os.listdir(tmp_path)) == ["m.map"]
    with pytest.raises(FileExistsError, match="--force"):
        trained.save(p, force=False)
    with pytest.raises(ValueError, match="input file"):
        trained.save(p, inputs=[p])
    with pytest.raises(ValueError, match="device"):
        trained.save("/dev/null")
    with pytest.raises(FileNotFoundError, match="create it first"):
        trained.save(tmp_path / "missing" / "m.map")
    assert SVGPMap.load(p).num_inducing == trained.num_inducing


# ---------------------------------------------------------------------- issue 16 defect 7: map validation
_VD = "variational_strategy._variational_distribution."


@pytest.mark.parametrize(("key", "index", "value", "match"), [
    ("mean.constant", 0, float("nan"), "mean.raw_constant"),
    (_VD + "chol_variational_covar", (3, 3), float("nan"), "chol_variational_covar"),
    ("variational_strategy.inducing_points", (2, 0), float("inf"), "inducing_points"),
    ("cov.base_kernel.raw_lengthscale", (0, 0), float("inf"), "raw_lengthscale"),
    ("likelihood.noise_covar.raw_noise", 0, float("inf"), "raw_noise"),
    (_VD + "variational_mean", 1, float("-inf"), "variational_mean"),
])
def test_import_refuses_non_finite_parameters(trained25: SVGPMap, tmp_path, capsys, key, index, value, match) -> None:
    """issue 16 defects 7 and 9: import-map wrote maps with a NaN mean / NaN Cholesky / inf inducing
    point (localize then refused them, or GPyTorch raised NanError/NotPSDError)."""
    st = _old_layout_state(trained25)
    st[key] = st[key].clone()
    st[key][index] = value
    with pytest.raises(ValueError, match=f"{match}.*not finite"):
        SVGPMap.from_checkpoint(st, nu=2.5)
    ck, out = tmp_path / "bad.pth", tmp_path / "bad.map"
    torch.save(st, ck)
    assert cli(["import-map", str(ck), "--nu", "2.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not finite" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # nothing invalid is written


def test_import_refuses_a_singular_cholesky_and_inverted_extent(trained25: SVGPMap, tmp_path, capsys) -> None:
    """issue 16 defect 7: a PSD variational covariance (nonzero Cholesky diagonal) and an ordered extent."""
    st = _old_layout_state(trained25)
    st[_VD + "chol_variational_covar"] = st[_VD + "chol_variational_covar"].clone()
    st[_VD + "chol_variational_covar"][5, 5] = 0.0
    with pytest.raises(ValueError, match="Cholesky factor has a zero at diagonal entry 5"):
        SVGPMap.from_checkpoint(st, nu=2.5)
    ck = tmp_path / "good.pth"
    torch.save(_old_layout_state(trained25), ck)
    out = tmp_path / "inv.map"
    assert cli(["import-map", str(ck), "--nu", "2.5", "--out", str(out), "--extent", "100", "0", "0", "100"]) == 2
    assert "xmin < xmax" in capsys.readouterr().err and not out.exists()


def _payload_with(trained: SVGPMap, key: str, value: float, part: str = "model_state") -> dict:
    payload = trained.to_payload()
    t = payload[part][key].clone()
    t.view(-1)[0] = value
    payload[part][key] = t
    return payload


@pytest.mark.parametrize(("part", "key", "value"), [
    ("model_state", "cov.base_kernel.raw_lengthscale", float("inf")),
    ("likelihood_state", "noise_covar.raw_noise", float("inf")),
    ("model_state", "mean.raw_constant", float("-inf")),
    ("model_state", "variational_strategy.inducing_points", float("inf")),
])
def test_load_refuses_inf_parameters(trained: SVGPMap, tmp_path, part, key, value) -> None:
    """issue 16 defect 7: the loader accepted inf length-scales, inf noise and a -inf mean (RMSE 396 km, exit 0)."""
    path = tmp_path / "m.map"
    torch.save(_payload_with(trained, key, value, part), path)
    with pytest.raises(ValueError, match=rf"{path}.*not finite"):
        SVGPMap.load(path)


def test_load_refuses_inverted_or_degenerate_extent(trained: SVGPMap, tmp_path) -> None:
    """issue 16 defect 7: an inverted extent made the raster return -50.89 everywhere."""
    for ext in ([120.0, 0.0, 0.0, 120.0], [0.0, 120.0, 5.0, 5.0], [0.0, float("inf"), 0.0, 1.0]):
        payload = trained.to_payload()
        md = json.loads(payload["metadata_json"])
        md["extent"] = ext
        payload["metadata_json"] = json.dumps(md)
        path = tmp_path / "e.map"
        torch.save(payload, path)
        with pytest.raises(ValueError, match=r"extent"):
            SVGPMap.load(path)
    with pytest.raises(ValueError, match="xmin < xmax"):
        SVGPMap(trained.model, trained.likelihood, {"extent": [1.0, 0.0, 0.0, 1.0]})


def test_zero_byte_and_truncated_map_files_are_clear_errors(trained: SVGPMap, tmp_path) -> None:
    """issue 16 defect 10: a 0-byte or truncated map file is a one-line ValueError naming the file."""
    empty = tmp_path / "empty.map"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.map is not a readable auvgp map file"):
        SVGPMap.load(empty)
    good = tmp_path / "good.map"
    torch.save(trained.to_payload(), good)
    cut = tmp_path / "cut.map"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match=r"cut\.map is not a readable auvgp map file"):
        SVGPMap.load(cut)
