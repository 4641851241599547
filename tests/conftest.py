"""Shared test configuration: headless plotting, a bounded hypothesis budget, SB3 logs kept in pytest's tmp."""

import os
import shutil
import tempfile

import matplotlib
import torch
from hypothesis import HealthCheck, settings

os.environ.setdefault("MPLBACKEND", "Agg")
matplotlib.use("Agg")
# Small models on a 2-core machine: one torch thread is 3-10x faster than two fighting
# over the cores with the test runner, and it makes float reductions reproducible.
torch.set_num_threads(1)

# CI runs on 2 cores: keep property tests small but meaningful, and deterministic.
settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci")

# Tests that drive SB3 themselves (as a user would: PPO(...).learn) get SB3's default logger, which makes
# an empty tempdir/SB3-<time> folder per learn(); one folder of this session takes them all instead.
# (tests/test_rl_runner.py clears this variable to check that our own runner writes none.)
_SB3_DIR = None
if "SB3_LOGDIR" not in os.environ:
    _SB3_DIR = tempfile.mkdtemp(prefix="auvgp-tests-sb3-")
    os.environ["SB3_LOGDIR"] = _SB3_DIR


def pytest_sessionfinish(session, exitstatus):
    if _SB3_DIR is not None:
        shutil.rmtree(_SB3_DIR, ignore_errors=True)
