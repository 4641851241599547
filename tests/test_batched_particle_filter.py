"""BatchedParticleFilter: row k evolves as its own ParticleFilter would (common and rare paths)."""

from __future__ import annotations

import numpy as np
import pytest

from agents import batched_kernels
from agents.base import swath_subsample
from agents.batched_particle_filter import BatchedParticleFilter
from agents.pf_agent import PFSettings, make_pf_agent
from auvgp_env.envs.assets import get_predictor, get_terrain_cached
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import default_transect

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

# Rows and single filters compute the same sums in another order (batched matmul/einsum and the
# kernels against the single filter's dot): agreement to rounding, amplified at most mildly by
# 30 steps of resampling on identical indices. 1e-9 m (or relative) is far below anything physical
# and far above the 1e-13 differences seen.
TOL = 1e-9
J, E, STEPS = 24, 3, 30


def _setting(likelihood: str = "correlated", **kw: object) -> tuple[object, PFSettings, list]:
    cfg = SharedConfig(n_particles=J, likelihood=likelihood)
    terrain = get_terrain_cached(cfg.terrain, cfg.terrain_seed)
    predictor, _ = get_predictor(cfg, terrain)
    settings = PFSettings(particles=J, beams_per_ping=cfg.beams_per_ping, likelihood=likelihood, **kw)  # type: ignore[arg-type]
    missions = [default_transect(cfg, terrain, np.random.default_rng(100 + k)) for k in range(E)]
    return predictor, settings, missions


def _pair(predictor, settings, missions, seed0=7):
    """Two identical sets of E agents reset alike: one for the batch, one stepped alone."""
    out = []
    for _ in range(2):
        agents = [make_pf_agent(predictor, settings, m.sonar) for m in missions]
        for k, (a, m) in enumerate(zip(agents, missions)):
            pose = m.poses_gt[0].copy()
            pose[:2] += [12.0, -9.0]
            a.reset(pose, seed=seed0 + k)
        out.append(agents)
    return out


def _ping(m, t, B=32):
    sel = swath_subsample(m.n_beams, B)
    b = m.beams[t, sel]
    return b, m.valid[t, sel] & np.all(np.isfinite(b), axis=-1)


def _run(bpf, singles, missions, steps=STEPS, mutate=None, knobs=None):
    """Step the batch and the singles through the same pings; return the max state difference."""
    worst = 0.0
    for t in range(1, steps + 1):
        pings = [_ping(m, t) for m in missions]
        beams = np.stack([p[0] for p in pings])
        valid = np.stack([p[1] for p in pings])
        if mutate is not None:
            beams, valid = mutate(t, beams, valid)
        if knobs is not None:
            kn = knobs(t)
            bpf.set_knobs(**kn)
            for k, a in enumerate(singles):
                for name, v in kn.items():
                    setattr(a.filter, name, float(np.broadcast_to(v, (E,))[k]))
        odo = np.stack([m.odometry[t] for m in missions])
        dt = np.array([m.t[t] - m.t[t - 1] for m in missions])
        da = np.stack([m.depth_attitude[t] for m in missions])
        bpf.predict(odo, dt, da)
        used = bpf.update(beams, valid)
        for k, a in enumerate(singles):
            a.filter.predict(odo[k], float(dt[k]), da[k])
            ok = a.filter.update(beams[k], valid[k])
            assert ok == used[k]
            worst = max(worst, float(np.abs(a.filter.particles - bpf.particles[k]).max()),
                        float(np.abs(a.filter.log_weights - bpf.log_weights[k]).max()))
        est = bpf.estimate
        for k, a in enumerate(singles):
            worst = max(worst, float(np.abs(a.filter.estimate - est[k]).max()))
    for k, a in enumerate(singles):
        d0, d1 = a.filter.diagnostics.as_dict(), bpf.diagnostics.row(k).as_dict()
        for name in d0:
            assert d1[name] == pytest.approx(d0[name], rel=TOL, abs=TOL), name
    return worst


@pytest.mark.parametrize("kernels", [True, False] if batched_kernels.HAVE_NUMBA else [False])
@pytest.mark.parametrize("likelihood", ["correlated", "paper"])
def test_rows_equal_single_filters(kernels, likelihood):
    predictor, settings, missions = _setting(likelihood)
    batch, singles = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    bpf.use_kernels = kernels
    rng = np.random.default_rng(3)
    # Knobs that change every step (a FilterTuning policy): new noise levels force covariance
    # rebuilds, low ESS thresholds and roughening exercise the row-wise resampling.
    knobs = lambda t: {  # noqa: E731
        "process_noise_scale": rng.uniform(0.3, 3.0, E), "measurement_noise_inflation": rng.uniform(0.5, 4.0, E),
        "ess_threshold": rng.uniform(0.3, 1.0, E), "roughening_scale": rng.uniform(0.0, 0.4, E)}
    assert _run(bpf, singles, missions, knobs=knobs) < TOL
    assert bpf.diagnostics.n_resamples.sum() > 0  # the resampling path was taken
    if likelihood == "correlated":
        assert all(a.filter.measurement_model.n_covariance_builds == bpf._n_builds[k] for k, a in enumerate(singles))


@pytest.mark.parametrize("resampler", ["residual", "systematic", "stratified", "multinomial"])
def test_every_resampler_matches(resampler):
    predictor, settings, missions = _setting(resampler=resampler)
    batch, singles = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    # Resample at every update, with roughening: every step draws from the row's generator.
    assert _run(bpf, singles, missions, steps=10,
                knobs=lambda t: {"ess_threshold": np.ones(E), "roughening_scale": np.full(E, 0.2)}) < TOL
    assert (bpf.diagnostics.n_resamples >= 10).all()


def test_rare_paths_are_delegated_and_still_equal():
    predictor, settings, missions = _setting()
    batch, singles = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])

    def mutate(t, beams, valid):
        beams, valid = beams.copy(), valid.copy()
        if t % 3 == 0:  # NaN and invalid beams in row 0: a beam set of its own
            beams[0, :5] = np.nan
            valid[0, :5] = False
        if t % 5 == 0:  # no valid beam at all in row 1: a predict-only step
            valid[1] = False
        if t in (7, 8):  # an impossible ping in row 2: every particle gated out (a failed update)
            beams[2, :, 2] -= 400.0
        return beams, valid

    assert _run(bpf, singles, missions, mutate=mutate) < TOL
    assert bpf.n_delegated_updates[0] >= 10 and bpf.n_delegated_updates[1] >= 6 and bpf.n_delegated_updates[2] >= 2
    assert bpf.diagnostics.n_failed_updates[2] == 2 and bpf.diagnostics.n_predict_only[1] == 6


def test_progressive_updates_are_batched_and_equal():
    # The paper's independent beams with the cloud 15 m off: the first pings would collapse it.
    predictor, settings, missions = _setting("paper")
    batch, singles = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    assert _run(bpf, singles, missions, steps=8) < TOL
    assert bpf.diagnostics.n_progressive_stages.sum() > 0
    assert bpf.n_delegated_updates.sum() == 0  # the stages ran batched, none went to a single filter


def test_progressive_row_turning_non_finite_is_restored_and_delegated(monkeypatch):
    predictor, settings, missions = _setting("paper")
    batch, singles = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    real = bpf._ping_sums
    calls = []

    def flaky(P, *args):
        out = list(real(P, *args))
        calls.append(P.shape[0])
        if len(calls) == 2:  # the first re-evaluation of a progressive stage: row 0 of it "goes off the map"
            out[-1] = out[-1].copy()
            out[-1][0] = False
        return tuple(out)

    monkeypatch.setattr(bpf, "_ping_sums", flaky)
    assert _run(bpf, singles, missions, steps=3) < TOL  # the restored row redone by its own filter
    assert bpf.n_delegated_updates.sum() == 1

def test_rows_mask_leaves_other_rows_untouched():
    predictor, settings, missions = _setting()
    batch, _ = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    before = bpf.particles.copy()
    rows = np.array([True, False, True])
    b, v = zip(*[_ping(m, 1) for m in missions])
    bpf.predict(np.stack([m.odometry[1] for m in missions]), np.ones(E), None, rows=rows)
    bpf.update(np.stack(b), np.stack(v), rows=rows)
    assert np.array_equal(bpf.particles[1], before[1])
    assert not np.array_equal(bpf.particles[0], before[0])
    assert bpf.diagnostics.n_steps.tolist() == [1, 0, 1]


def test_bad_input_is_a_clear_error():
    predictor, settings, missions = _setting()
    batch, _ = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    with pytest.raises(ValueError, match="ess_threshold must be in"):
        bpf.set_knobs(ess_threshold=np.array([0.5, 0.0, 0.5]))
    with pytest.raises(ValueError, match="unknown knob"):
        bpf.set_knobs(gain=1.0)
    odo = np.zeros((E, 6))
    odo[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"rows \[1\]"):
        bpf.predict(odo, np.ones(E))
    with pytest.raises(ValueError, match="beams must have shape"):
        bpf.update(np.zeros((E, 32)), None)
    other = make_pf_agent(predictor, PFSettings(particles=J + 1), missions[0].sonar)
    with pytest.raises(ValueError, match="same FilterConfig"):
        BatchedParticleFilter([batch[0].filter, other.filter])


def test_sync_writes_a_row_back_into_its_filter():
    predictor, settings, missions = _setting()
    batch, _ = _pair(predictor, settings, missions)
    bpf = BatchedParticleFilter([a.filter for a in batch])
    b, v = zip(*[_ping(m, 1) for m in missions])
    bpf.predict(np.stack([m.odometry[1] for m in missions]), np.ones(E))
    bpf.update(np.stack(b), np.stack(v))
    f = bpf.sync(2)
    assert np.array_equal(f.particles, bpf.particles[2])
    assert f.diagnostics.n_updates == 1 and np.allclose(f.estimate, bpf.estimate[2], atol=1e-12)
