"""SVGP map training: surface recovery, ELBO, DI/UI equivalence, seeding, bad input, interrupt, CLI."""

import dataclasses
import json
import time

import gpytorch
import numpy as np
import pytest
import torch
from linear_operator.utils.errors import NotPSDError

import maps.train_data as train_data_mod
import maps.train_setup as train_setup_mod
from auvgp_env.cli import main as cli
from auvgp_env.limits import ResourceLimitError
from maps.points_io import PointSet, save_points_csv
from maps.svgp_map import SVGPMap
from maps.train import TrainConfig, train_map, train_map_from_points
from maps.train_loop import full_elbo


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # These models are tiny (S=32): a second intra-op thread only adds spin-waits on a loaded
    # 2-core CI machine (measured 3-5x slower). Restored afterwards for other modules.
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


def surface(p):
    # smooth seabed (m, z up): 2 m / 1.5 m undulations with 94 m / 126 m wavelengths
    return -20.0 + 2.0 * np.sin(p[..., 0] / 15.0) + 1.5 * np.cos(p[..., 1] / 20.0)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 100, (400, 2))
    z = surface(xy) + 0.05 * rng.standard_normal(400)
    return xy, z


FAST = dict(num_inducing=32, batch_size=200, max_steps=150, trace_every=10)


@pytest.fixture(scope="module")
def trained(data):
    xy, z = data
    return train_map(xy, z, config=TrainConfig(nu=2.5, **FAST), progress=False)


def test_recovers_smooth_surface_and_elbo_improves(data, trained):
    xy, z = data
    g = np.stack(np.meshgrid(np.linspace(10, 90, 25), np.linspace(10, 90, 25)), -1).reshape(-1, 2)
    mu, var = trained.predict(g)
    rmse = float(np.sqrt(np.mean((mu - surface(g)) ** 2)))
    # 150 Adam steps with S=32 on 400 points give ≈0.10-0.15 m (measured 0.11 for 200 steps);
    # 0.3 m is ~6x the 0.05 m noise and ~17 % of the 1.7 m signal std: a failed fit (constant
    # mean, rmse ≈ 1.7 m) or a mis-scaled one cannot pass it.
    assert rmse < 0.3, rmse
    assert np.all(var > 0)
    tr = trained.metadata["elbo_trace"]
    assert tr["smoothed"][-1] > tr["smoothed"][0] + 10.0  # starts ≈ -40 per datum, ends ≈ -1
    assert trained.metadata["best_elbo"] >= trained.metadata["final_elbo"] - 1e-12


def test_metadata_complete_and_json(data, trained):
    xy, z = data
    md = trained.metadata
    for key in ("kernel", "nu", "ard", "num_inducing", "extent", "input_mode", "data_fingerprint", "n_train",
                "n_dropped_nonfinite", "steps", "final_elbo", "best_elbo", "wall_s", "optimizer", "inducing_init",
                "seed", "stopped_by", "elbo_trace"):
        assert key in md, key
    json.dumps(md)
    assert md["kernel"] == "matern" and md["nu"] == 2.5 and md["num_inducing"] == 32
    assert md["extent"] == pytest.approx([xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max()])
    assert md["input_mode"] == "di" and md["n_train"] == 400 and md["steps"] == 150
    assert md["stopped_by"] in ("max_steps", "criterion")
    assert len(md["data_fingerprint"]) == 64
    assert md["elbo_trace"]["step"][:3] == [10, 20, 30]
    assert isinstance(trained, SVGPMap)


@pytest.mark.portability
def test_ui_with_zero_covariance_equals_di(data):
    xy, z = data
    cfg = TrainConfig(mode="ui", **{**FAST, "max_steps": 20})
    di = train_map(xy, z, None, cfg, progress=False)
    ui = train_map(xy, z, np.zeros((400, 2, 2)), cfg, progress=False)
    assert ui.metadata["input_mode"] == "ui" and di.metadata["input_mode"] == "di"
    for (k, a), (_, b) in zip(di.model.state_dict().items(), ui.model.state_dict().items()):
        assert torch.equal(a, b), k
    assert di.metadata["elbo_trace"]["elbo"] == ui.metadata["elbo_trace"]["elbo"]


def test_ui_samples_change_the_fit_and_seed_is_reproducible(data):
    xy, z = data
    cov = np.tile(np.diag([4.0, 1.0]), (400, 1, 1))
    cfg = TrainConfig(mode="ui", **{**FAST, "max_steps": 15})
    a = train_map(xy, z, cov, cfg, progress=False)
    b = train_map(xy, z, cov, cfg, progress=False)
    c = train_map(xy, z, cov, TrainConfig(mode="ui", seed=1, **{**FAST, "max_steps": 15}), progress=False)
    d = train_map(xy, z, None, cfg, progress=False)
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not torch.equal(sa["variational_strategy.inducing_points"], c.model.state_dict()["variational_strategy.inducing_points"])
    assert not torch.equal(sa["variational_strategy._variational_distribution.variational_mean"],
                           d.model.state_dict()["variational_strategy._variational_distribution.variational_mean"])
    assert a.metadata["data_fingerprint"] == b.metadata["data_fingerprint"] != d.metadata["data_fingerprint"]
    # the caller's global torch RNG is untouched
    torch.manual_seed(123)
    r1 = torch.rand(1)
    torch.manual_seed(123)
    train_map(xy, z, cov, TrainConfig(mode="ui", **{**FAST, "max_steps": 2}), progress=False)
    assert torch.equal(torch.rand(1), r1)


@pytest.mark.parametrize("opt,init", [("ngd", "random"), ("adam", "kmeans"), ("adam", "greedy")])
def test_options_train(data, opt, init):
    xy, z = data
    m = train_map(xy, z, config=TrainConfig(optimizer=opt, inducing_init=init, **{**FAST, "max_steps": 40}), progress=False)
    tr = m.metadata["elbo_trace"]["smoothed"]
    assert tr[-1] > tr[0] + 5.0
    assert m.metadata["optimizer"] == opt and m.metadata["inducing_init"] == init
    assert m.model.natural == (opt == "ngd")


def test_bad_input_dropped_reduced_or_rejected(data, caplog):
    xy, z = data
    xy2, z2 = xy[:20].copy(), z[:20].copy()
    xy2[3, 0] = np.nan
    z2[5] = np.inf
    with caplog.at_level("WARNING", logger="maps.train"):
        m = train_map(xy2, z2, config=TrainConfig(**{**FAST, "max_steps": 5}), progress=False)
    md = m.metadata
    assert md["n_dropped_nonfinite"] == 2 and md["n_train"] == 18
    assert md["num_inducing"] == 18 and md["num_inducing_requested"] == 32  # S reduced to N
    assert any("dropped 2" in r.message for r in caplog.records)
    assert any("reducing S" in msg for msg in md["messages"])
    with pytest.raises(ValueError, match=r"xy must have shape \(N, 2\)"):
        train_map(xy[:, :1], z, progress=False)
    with pytest.raises(ValueError, match="z must have shape"):
        train_map(xy, z[:-1], progress=False)
    with pytest.raises(ValueError, match="cov_xy must have shape"):
        train_map(xy, z, np.zeros((400, 3, 3)), progress=False)
    with pytest.raises(ValueError, match="no finite"):
        train_map(np.full((3, 2), np.nan), np.zeros(3), progress=False)
    neg = np.tile(np.array([[1.0, 2.0], [2.0, 1.0]]), (400, 1, 1))  # eigenvalues 3, -1
    with pytest.raises(ValueError, match="positive semi-definite"):
        train_map(xy, z, neg, progress=False)
    asym = np.tile(np.array([[1.0, 0.5], [0.1, 1.0]]), (400, 1, 1))
    with pytest.raises(ValueError, match="symmetric"):
        train_map(xy, z, asym, progress=False)
    with pytest.raises(ValueError, match="optimizer"):
        train_map(xy, z, config=TrainConfig(optimizer="sgd"), progress=False)


def test_interrupt_keeps_best_map(data, monkeypatch):
    xy, z = data
    calls = {"n": 0}
    orig = train_data_mod.BatchSampler.next

    def next_or_interrupt(self):
        calls["n"] += 1
        if calls["n"] > 25:
            raise KeyboardInterrupt
        return orig(self)

    monkeypatch.setattr(train_data_mod.BatchSampler, "next", next_or_interrupt)
    m = train_map(xy, z, config=TrainConfig(**FAST), progress=False)
    md = m.metadata
    assert md["stopped_by"] == "interrupted" and md["steps"] == 25
    assert 1 <= md["best_step"] <= 25
    mu, _ = m.predict(xy[:5])
    assert np.all(np.isfinite(mu))


def test_stopping_criterion_ends_training(data):
    xy, z = data
    # a loose tolerance and short window: the plateau after the initial descent stops it early
    m = train_map(xy, z, config=TrainConfig(**{**FAST, "max_steps": 400}, stop_n_window=10, stop_rel_tol=1e-2),
                  progress=False)
    assert m.metadata["stopped_by"] == "criterion" and m.metadata["steps"] < 400
    seen = []
    m = train_map(xy, z, config=TrainConfig(**FAST), progress=False,
                  callback=lambda step, elbo, sm: seen.append(sm) or sm > -20.0)
    assert m.metadata["stopped_by"] == "callback" and seen[-1] > -20.0 and all(v <= -20.0 for v in seen[:-1])
    assert m.metadata["steps"] == len(seen)


def test_train_map_from_points_and_cli(tmp_path, data):
    xy, z = data
    ps = PointSet(xy[:200], z[:200], np.tile(np.eye(2) * 0.01, (200, 1, 1)), {"source": "test"})
    m = train_map_from_points(ps, TrainConfig(**{**FAST, "max_steps": 5}), progress=False)
    assert m.metadata["input_mode"] == "ui" and m.metadata["data_source"] == {"source": "test"}
    csv = tmp_path / "cloud.csv"
    save_points_csv(csv, ps)
    out = tmp_path / "map.pt"
    rc = cli(["train-map", str(csv), "--out", str(out), "--inducing", "16", "--steps", "20", "--batch", "100",
              "--mode", "di", "--no-ard", "--nu", "1.5", "--seed", "3", "--quiet"])
    assert rc == 0 and out.exists()
    loaded = SVGPMap.load(out)
    assert loaded.metadata["input_mode"] == "di" and loaded.metadata["steps"] == 20
    assert loaded.metadata["num_inducing"] == 16 and loaded.metadata["ard"] is False and loaded.metadata["nu"] == 1.5
    assert cli(["train-map", str(tmp_path / "nope.csv"), "--out", str(out)]) == 2


def test_float32_breakdown_falls_back_to_float64(data, monkeypatch):
    xy, z = data
    real = train_setup_mod.make_model

    def fragile(Z, nu, ard, natural, dtype):
        model, lik = real(Z, nu=nu, ard=ard, natural=natural, dtype=dtype)
        if dtype == torch.float32:
            def boom(x):
                raise NotPSDError("simulated Cholesky failure")
            model.forward = boom
        return model, lik

    monkeypatch.setattr(train_setup_mod, "make_model", fragile)
    cfg = TrainConfig(dtype="float32", **{**FAST, "max_steps": 5})
    m = train_map(xy, z, config=cfg, progress=False)
    assert m.metadata["dtype"] == "float64" and "retrained in float64" in m.metadata["precision_fallback"]
    assert m.metadata["steps"] == 5
    with pytest.raises(ValueError, match="positive definite"):
        train_map(xy, z, config=TrainConfig(dtype="float32", float64_fallback=False, **FAST), progress=False)


def test_ngd_decay_schedule_is_applied_recorded_and_validated():
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 100, (400, 2))
    z = -30 + np.sin(xy[:, 0] / 15.0)
    cfg = TrainConfig(num_inducing=16, batch_size=100, max_steps=20, optimizer="ngd", ngd_lr=1.0,
                      ngd_decay_steps=10.0, use_stopping=False, seed=0)
    decayed = train_map(xy, z, config=cfg, progress=False)
    fixed = train_map(xy, z, config=TrainConfig(**{**cfg.__dict__, "ngd_decay_steps": None}), progress=False)
    assert decayed.metadata["ngd_decay_steps"] == 10.0 and fixed.metadata["ngd_decay_steps"] is None
    # Same data, seed and minibatches: only the NGD step differs, so q(u) must differ.
    m_d, _ = decayed.predict(xy[:50])
    m_f, _ = fixed.predict(xy[:50])
    assert np.max(np.abs(m_d - m_f)) > 1e-6
    assert np.all(np.isfinite(m_d))
    with pytest.raises(ValueError, match="ngd_decay_steps"):
        TrainConfig(optimizer="ngd", ngd_decay_steps=0.0).validate()


def test_full_data_elbo_monitor_matches_gpytorch_full_batch_elbo(data):
    xy, z = data
    # float64 training: float32 runs put GPyTorch's float32 jitter (1e-4) on K_ZZ, a slightly
    # different model from the float64 map (jitter 1e-6) that is returned.
    cfg = TrainConfig(**{**FAST, "max_steps": 30, "full_elbo_every": 10}, use_stopping=False, dtype="float64")
    smap = train_map(xy, z, config=cfg, progress=False)
    tr = smap.metadata["elbo_trace"]
    assert tr["full_step"] == [10, 20, 30] and len(tr["full_elbo"]) == 3 == len(tr["full_wall_s"])
    assert all(np.isfinite(tr["full_elbo"])) and tr["full_elbo"][-1] > tr["full_elbo"][0]
    # The monitor is GPyTorch's VariationalELBO on the whole data set in one batch (no minibatch
    # scaling): evaluated on the returned map (converted to metres, which leaves the ELBO
    # unchanged: the same GP with Z and ℓ rescaled), they agree to float64 round-off of a
    # 400-term sum (1e-9 is generous; a wrong KL scaling would be off by ≥ KL/N ~ 1e-2).
    model, lik = smap.model, smap.likelihood
    model.train()
    lik.train()
    X, Y = torch.as_tensor(xy, dtype=torch.float64), torch.as_tensor(z, dtype=torch.float64)
    with torch.no_grad():
        ref = float(gpytorch.mlls.VariationalELBO(lik, model, num_data=len(z))(model(X), Y))
        ours = full_elbo(model, lik, X, Y, chunk=64)  # chunked: 7 uneven chunks
    model.eval()
    lik.eval()
    assert abs(ours - ref) < 1e-9 * max(1.0, abs(ref)), (ours, ref)
    # The recorded value comes from the training model in standardised units, converted to metres
    # (log-Jacobian log(scale_z) per datum). It is the same ELBO up to GPyTorch's K_ZZ jitter
    # (1e-6 in z-score units, 1e-6 / scale_z² in m²: ~1e-5 nats per datum here); a units mistake
    # (a missing log-Jacobian) would be off by log(scale_z) ~ 1.
    assert smap.metadata["target_standardization"]["scale_m"] > 1.5
    assert abs(smap.metadata["final_full_elbo"] - ref) < 1e-4 * max(1.0, abs(ref))
    # Without target standardisation the only conversion is the inputs' (exact): 1e-8 relative.
    cfg_m = dataclasses.replace(cfg, standardize_targets=False)
    smap_m = train_map(xy, z, config=cfg_m, progress=False)
    assert smap_m.metadata["target_standardization"] is None
    model, lik = smap_m.model, smap_m.likelihood
    model.train()
    lik.train()
    with torch.no_grad():
        ref_m = float(gpytorch.mlls.VariationalELBO(lik, model, num_data=len(z))(model(X), Y))
    model.eval()
    lik.eval()
    assert abs(smap_m.metadata["final_full_elbo"] - ref_m) < 1e-8 * max(1.0, abs(ref_m))
    # Off by default, and validated.
    assert train_map(xy, z, config=TrainConfig(**{**FAST, "max_steps": 5}), progress=False).metadata["final_full_elbo"] is None
    with pytest.raises(ValueError, match="full_elbo_every"):
        TrainConfig(full_elbo_every=-1).validate()


def test_full_elbo_target_stops_at_the_first_evaluation_that_reaches_it(data):
    xy, z = data
    cfg = TrainConfig(**{**FAST, "max_steps": 60, "full_elbo_every": 5}, use_stopping=False, dtype="float64")
    ref = train_map(xy, z, config=cfg, progress=False).metadata["elbo_trace"]
    # A target between two monitored values: training must stop exactly at the later one and
    # return that step's map (its full ELBO is the recorded one, to round-off).
    k = 4
    target = 0.5 * (ref["full_elbo"][k - 1] + ref["full_elbo"][k])
    assert ref["full_elbo"][k] > ref["full_elbo"][k - 1]  # still improving at step 25 → a real test
    m = train_map(xy, z, config=TrainConfig(**{**cfg.__dict__, "full_elbo_target": target}), progress=False)
    md = m.metadata
    assert md["stopped_by"] == "target" and md["steps"] == ref["full_step"][k] == 25
    # The stop step is in the minibatch trace although 25 is not a multiple of trace_every = 10.
    assert md["elbo_trace"]["step"][-2:] == [20, 25]
    assert md["final_full_elbo"] == pytest.approx(ref["full_elbo"][k], abs=1e-9)
    with pytest.raises(ValueError, match="full_elbo_every"):
        TrainConfig(full_elbo_target=-1.0).validate()
    with pytest.raises(ValueError, match="finite"):
        TrainConfig(full_elbo_every=5, full_elbo_target=float("nan")).validate()


def test_collapsed_hyper_init_starts_near_the_optimum_and_is_recorded(data):
    xy, z = data
    base = TrainConfig(**{**FAST, "max_steps": 10, "full_elbo_every": 10}, use_stopping=False, dtype="float64")
    scaled = train_map(xy, z, config=base, progress=False)
    col = train_map(xy, z, config=TrainConfig(**{**base.__dict__, "hyper_init": "collapsed", "hyper_init_points": 300}),
                    progress=False)
    hi = col.metadata["hyper_init"]
    assert scaled.metadata["hyper_init"] == {"method": "scaled"}
    assert hi["method"] == "collapsed" and hi["n_points"] == 300 and hi["fallback"] is None and hi["evaluations"] > 1
    # After the same 10 Adam steps the collapsed start is far ahead (measured: full ELBO -3.9
    # vs -9.7 per datum; Adam's q(u) still starts at the prior in both). A margin of 2 per
    # datum leaves room for platform round-off while a no-op fit (equal values) fails.
    assert col.metadata["final_full_elbo"] > scaled.metadata["final_full_elbo"] + 2.0
    # Same seed → same subset and fit → same map.
    again = train_map(xy, z, config=TrainConfig(**{**base.__dict__, "hyper_init": "collapsed", "hyper_init_points": 300}),
                      progress=False)
    assert again.metadata["final_full_elbo"] == col.metadata["final_full_elbo"]
    with pytest.raises(ValueError, match="hyper_init"):
        TrainConfig(hyper_init="exact").validate()
    with pytest.raises(ValueError, match="hyper_init_points"):
        TrainConfig(hyper_init="collapsed", hyper_init_points=0).validate()
    # Default subset: max(2000, 8 S) points, here more than N = 400, so all of them.
    dflt = train_map(xy, z, config=TrainConfig(**{**base.__dict__, "hyper_init": "collapsed", "max_steps": 1}),
                     progress=False)
    assert dflt.metadata["hyper_init"]["n_points"] == len(z)


@pytest.mark.parametrize("error", [NotPSDError("simulated K_ZZ Cholesky failure"), FloatingPointError("simulated")])
def test_float32_breakdown_outside_the_loop_falls_back_too(data, monkeypatch, error):
    # A float32 K_ZZ Cholesky can also fail before the loop (hyperparameter start): the one
    # fallback in train_map must catch it and record it, as table1's own copy used to.
    xy, z = data
    real = train_setup_mod.init_hyperparameters

    def fragile(model, lik, x, y):
        if x.dtype == torch.float32:
            raise error
        return real(model, lik, x, y)

    monkeypatch.setattr(train_setup_mod, "init_hyperparameters", fragile)
    m = train_map(xy, z, config=TrainConfig(dtype="float32", **{**FAST, "max_steps": 3}), progress=False)
    assert m.metadata["dtype"] == "float64" and m.metadata["steps"] == 3
    assert type(error).__name__ in m.metadata["precision_fallback"]
    assert m.metadata["messages"][-1] == m.metadata["precision_fallback"]
    # Without the fallback (or in float64) the original error propagates.
    with pytest.raises(type(error)):
        train_map(xy, z, config=TrainConfig(dtype="float32", float64_fallback=False, **FAST), progress=False)


# ---------------------------------------------------------------------- issue 16
def test_huge_inducing_count_is_refused_before_allocating(data, tmp_path, capsys):
    """issue 16 defect 6: ``train-map --inducing 10000000`` hung at 6-17.7 GB."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 1000, (200_000, 2))
    t0 = time.perf_counter()
    with pytest.raises(ResourceLimitError, match=r"200000 inducing points.*--inducing.*--max-memory"):
        train_map(xy, np.zeros(len(xy)), config=TrainConfig(num_inducing=10_000_000), progress=False)
    assert time.perf_counter() - t0 < 5.0  # refused after validation, before the model exists
    with pytest.raises(ResourceLimitError, match="1.0 KiB"):
        train_map(*data, config=TrainConfig(**FAST), progress=False, max_memory="1K")
    pts = tmp_path / "p.csv"
    save_points_csv(pts, PointSet(data[0], data[1]))
    out = tmp_path / "m.map"
    assert cli(["train-map", str(pts), "--out", str(out), "--inducing", "32", "--max-memory", "1K", "--quiet"]) == 2
    assert "memory limit of 1.0 KiB" in capsys.readouterr().err and not out.exists()


def test_degenerate_and_absurd_training_data_via_cli(tmp_path, capsys):
    """issue 16 defects 7 and 9: one point, one xy, z = 1e300 are one-line errors (exit 2), no map."""
    cases = {"one.xyz": "1 2 -30\n", "same.xyz": "5 5 -30\n" * 50,
             "huge.xyz": "".join(f"{i} {i % 7} 1e300\n" for i in range(30))}
    for name, text in cases.items():
        f = tmp_path / name
        f.write_text(text)
        out = tmp_path / (name + ".map")
        assert cli(["train-map", str(f), "--out", str(out), "--mode", "di", "--quiet"]) == 2, name
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert not out.exists()


@pytest.mark.parametrize(("field", "bad"), [("num_inducing", float("nan")), ("batch_size", "64"), ("max_steps", 2.5),
                                            ("lr", "0.1"), ("lr", 1j), ("ngd_lr", float("inf"))])
def test_train_config_errors_name_the_field(field, bad):
    """issue 16 defect 9/10: a NaN or string setting gave "cannot convert float NaN to integer"."""
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: bad}).validate()


def test_device_cuda_absent_is_one_clear_error_and_auto_is_cpu(tmp_path, data, capsys, monkeypatch):
    """--device: cuda without CUDA is one line naming the flag and the fix (exit 2, no map); auto falls
    back to the CPU and gives the same map, bit for bit, as the default."""
    from maps.compiled import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # also on a machine with a GPU
    xy, z = data
    csv = tmp_path / "cloud.csv"
    save_points_csv(csv, PointSet(xy[:300], z[:300], None, {"source": "test"}))
    base = ["train-map", str(csv), "--inducing", "16", "--steps", "5", "--batch", "100", "--mode", "di", "--quiet"]
    out = tmp_path / "cuda.map"
    assert cli([*base, "--out", str(out), "--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "--device 'cuda'" in err and "CUDA is not available" in err and "--device cpu" in err, err
    assert not out.exists()
    with pytest.raises(ValueError, match="TrainConfig.device 'cuda'"):
        train_map(xy[:300], z[:300], config=TrainConfig(**{**FAST, "max_steps": 2, "device": "cuda"}), progress=False)
    with pytest.raises(ValueError, match="not supported"):
        resolve_device("mps")
    with pytest.raises(ValueError, match="not a device"):
        resolve_device("gpu")
    assert resolve_device("auto") == torch.device("cpu")
    a, b = tmp_path / "auto.map", tmp_path / "cpu.map"
    assert cli([*base, "--out", str(a), "--device", "auto"]) == 0
    assert cli([*base, "--out", str(b)]) == 0
    ma, mb = SVGPMap.load(a), SVGPMap.load(b)
    for ta, tb in zip(ma.model.state_dict().values(), mb.model.state_dict().values()):
        assert torch.equal(ta, tb)


def test_target_standardisation_lets_deep_surveys_learn_their_scales():
    # Soundings 800 m deep with 100 m of relief and 1 m noise. The data-scaled start puts the
    # outputscale at var(z) (41 m std here) and the noise at 1 % of it (4.1 m std); in metres
    # Adam's lr 0.1 on their softplus parameters (~1700 and ~17) is a 1e-4 relative step, so they
    # stay where they started. On z-scores they move, and float32 trains without a breakdown.
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 2000, size=(1500, 2))
    z = -800 + 100 * np.sin(xy[:, 0] / 600) * np.cos(xy[:, 1] / 800) + rng.standard_normal(1500)
    base = dict(num_inducing=48, batch_size=750, max_steps=300, use_stopping=False, optimizer="ngd", ngd_lr=0.5,
                inducing_init="kmeans", dtype="float32", nu=2.5, seed=0)
    os0, noise0 = float(np.var(z)), 0.01 * float(np.var(z))  # maps.svgp_model.init_hyperparameters
    std = train_map(xy, z, config=TrainConfig(**base), progress=False)
    raw = train_map(xy, z, config=TrainConfig(**base, standardize_targets=False), progress=False)
    ts = std.metadata["target_standardization"]
    assert ts["mean_m"] == pytest.approx(float(np.mean(z))) and ts["scale_m"] == pytest.approx(float(np.std(z)))
    assert std.metadata["precision_fallback"] is None and raw.metadata["target_standardization"] is None
    # Standardised: the outputscale leaves its start by > 30 % and the noise falls by > 20 % towards
    # the true 1 m² (measured: 0.40 and 0.62 of their starts at 300 steps; in metres 1.000 and 0.98).
    assert abs(std.outputscale / os0 - 1) > 0.3 and std.noise < 0.8 * noise0
    # In metres the outputscale stays within 1 % of its start (the "stayed at their initial values").
    assert abs(raw.outputscale / os0 - 1) < 0.01
    # The map is in metres: its prior mean is the data's depth, its predictions are depths.
    q = rng.uniform(200, 1800, size=(500, 2))
    mu, _ = std.predict(q)
    truth = -800 + 100 * np.sin(q[:, 0] / 600) * np.cos(q[:, 1] / 800)
    assert np.sqrt(np.mean((mu - truth) ** 2)) < 2.0  # measured 0.6 m; 100 m of relief


def test_calibration_split_holds_out_every_kth_run_of_consecutive_soundings():
    from maps.train import calibration_split

    held, run = calibration_split(103, every=5, chunks=10)
    assert run[0] == 0 and run[-1] == 9 and np.all(np.diff(run) >= 0)  # runs of consecutive soundings
    assert np.bincount(run).min() >= 10 and np.bincount(run).max() <= 11  # sizes differ by at most one
    assert sorted(set(run[held])) == [2, 7]  # every 5th run from K//2: neither end of the survey
    with pytest.raises(ValueError, match="calibration_chunks"):
        calibration_split(15, every=5, chunks=10)
    for bad in (dict(calibration_holdout=1), dict(calibration_chunks=1), dict(calibration_model_error="x")):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad).validate()


def test_calibration_holdout_widens_an_overconfident_band_and_is_stored():
    # Survey-ordered soundings along 40 lines over relief at 6-8 m wavelengths, far below what
    # S = 16 inducing points over 100 m resolve: the raw latent band is too narrow at new points.
    # The self-calibration (every 4th of 40 runs held out) fits a larger variance on the training
    # data alone; on a fresh line between the others the calibrated band covers about 1σ.
    rng = np.random.default_rng(3)
    lines = [np.column_stack([np.linspace(0, 100, 60), np.full(60, y)]) for y in np.linspace(2, 98, 40)]
    xy = np.concatenate(lines)

    def relief(p):
        return -20 + 2 * np.sin(p[:, 0] / 15) + 0.6 * np.sin(p[:, 0] / 1.1 + p[:, 1] / 1.3)

    z = relief(xy) + 0.05 * rng.standard_normal(len(xy))
    base = dict(mode="di", num_inducing=16, batch_size=600, max_steps=150, nu=1.5, seed=0)
    raw = train_map(xy, z, config=TrainConfig(**base), progress=False)
    cal = train_map(xy, z, config=TrainConfig(**base, calibration_holdout=4, calibration_chunks=40,
                                              calibration_noise_var_m2=0.05**2), progress=False)
    new = np.column_stack([rng.uniform(0, 100, 400), rng.uniform(5, 95, 400)])
    truth = relief(new)

    def cov1(smap):
        mu, var = smap.predict(new)
        return float(np.mean(np.abs(mu - truth) <= np.sqrt(var)))

    c = cal.metadata["calibration"]
    assert cal.metadata["self_calibration"]["n_heldout"] == 10 * 60 and c["report"]["retrained_on_all"]
    # The learned noise holds the unresolved 0.6 m relief (variance 0.18 m²); the sensor's 0.05 m
    # replaces it and the calibration adds a model error of about that variance (measured 0.16 m²).
    sc = cal.metadata["self_calibration"]
    assert sc["learned_noise_var_m2"] > 0.05 and cal.noise == pytest.approx(0.05**2)
    assert 0.08 < c["model_error_var_m2"] < 0.3
    # Seabed inside the latent 1σ band at 400 fresh points: measured 0.21 raw, 0.56 calibrated
    # (target 0.683; the held-out runs are whole stretches of line, the fresh points lie nearer data).
    assert cov1(raw) < 0.35 and 0.5 < cov1(cal) < 0.85
    # the same model parameters as the uncalibrated map: the retrain on all soundings is that map
    for ta, tb in zip(raw.model.state_dict().values(), cal.model.state_dict().values()):
        assert torch.equal(ta, tb)


def test_cli_calibration_holdout_writes_a_calibrated_map(tmp_path, data):
    xy, z = data
    csv = tmp_path / "cloud.csv"
    save_points_csv(csv, PointSet(xy, z))
    out = tmp_path / "map.pt"
    rc = cli(["train-map", str(csv), "--out", str(out), "--inducing", "16", "--steps", "20", "--batch", "100",
              "--mode", "di", "--calibration-holdout", "4", "--calibration-chunks", "20",
              "--calibration-noise-var", "0.0025", "--quiet"])
    assert rc == 0
    m = SVGPMap.load(out)
    # 400 points in 20 runs of 20: runs 2, 6, 10, 14, 18 held out; the sensor noise is the map's
    assert m.metadata["self_calibration"]["n_heldout"] == 100 and m.noise == pytest.approx(0.0025)
    assert m.metadata["calibration"]["report"]["retrained_on_all"] is True
    assert m.calibration.variance_scale > 0
