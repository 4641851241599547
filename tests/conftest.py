"""Shared test configuration: headless plotting, a bounded hypothesis budget, SB3 logs kept in pytest's tmp."""

import os
import shutil
import tempfile

import matplotlib
import torch
from hypothesis import HealthCheck, settings

os.environ.setdefault("MPLBACKEND", "Agg")
matplotlib.use("Agg")

# The portability check (`make test-portable`, run by `make test`): the tests marked `portability`
# compare two arithmetic paths (bit for bit where the code promises it, docs/architecture.md, else
# within a stated tolerance). Rerun with torch and BLAS on 2 threads (OMP_NUM_THREADS from the
# Makefile) and every chunk size of the library forced small and odd, a comparison that holds only
# by one CPU's rounding fails on any machine, not only on another vendor's.
PORTABILITY = os.environ.get("AUVGP_TEST_PORTABILITY", "") == "1"
# Small models on a 2-core machine: one torch thread is 3-10x faster than two fighting
# over the cores with the test runner (pytest-xdist runs one worker per core).
torch.set_num_threads(2 if PORTABILITY else 1)
if PORTABILITY:
    import auvgp_env.sim.raycast as _raycast
    import auvgp_env.sim.sonar as _sonar
    import maps.compiled as _compiled
    import maps.map_products as _map_products
    import maps.metrics as _metrics
    import maps.svgp_map as _svgp_map

    # Odd sizes that split every test's batches unevenly (the defaults are powers of two).
    _compiled.CPU_CHUNK = 7
    _metrics.MATCHED_CHUNK = 5
    _map_products.CHUNK = 11
    _svgp_map.REFERENCE_CHUNK = 13
    _sonar.RAYS_PER_CHUNK = 1001
    # RayCaster.raycast picks its path (dense or marcher) per chunk, so a ping's rays equal the batched
    # ping cast's only while a ping fits in one chunk (RayCaster.raycast_pings); pings here have <= 400 beams.
    _raycast.RAY_CHUNK = 1009
    _raycast.MARCH_CHUNK = 257

# CI runs on 2 cores: keep property tests small but meaningful, and deterministic.
settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci")

# Tests that drive SB3 themselves (as a user would: PPO(...).learn) get SB3's default logger, which makes
# an empty tempdir/SB3-<time> folder per learn(); one folder of this session takes them all instead.
# (tests/test_rl_runner.py clears this variable to check that our own runner writes none.)
# The controller sets both before pytest-xdist starts its workers, which inherit them.
_OWNED: list[str] = []
if "SB3_LOGDIR" not in os.environ:
    os.environ["SB3_LOGDIR"] = tempfile.mkdtemp(prefix="auvgp-tests-sb3-")
    _OWNED.append(os.environ["SB3_LOGDIR"])
# The raster and split-map cache of the session: the suite never reads or fills the user's
# ~/.cache/auvgp_env (a raster cached there by another version of a test would be read back).
if "AUVGP_CACHE_DIR" not in os.environ:
    os.environ["AUVGP_CACHE_DIR"] = tempfile.mkdtemp(prefix="auvgp-tests-cache-")
    _OWNED.append(os.environ["AUVGP_CACHE_DIR"])


def pytest_sessionfinish(session, exitstatus):
    for d in _OWNED:
        shutil.rmtree(d, ignore_errors=True)
