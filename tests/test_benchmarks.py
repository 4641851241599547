"""Every benchmark script runs (``--quick``) and ends with one JSON line, so none can rot.

The figures themselves are not asserted here: speed goals are checked by the benchmarks'
own full runs (``docs/benchmarks.md``), never by timed tests on a shared machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = sorted((Path(__file__).resolve().parents[1] / "benchmarks").glob("bench_*.py"))
EXTRA = {"bench_propagate.py": ["--no-se3"], "bench_env.py": ["--no-profile"]}


def test_every_benchmark_is_collected():
    assert len(BENCH) >= 7, [b.name for b in BENCH]
    # Issue 12's map-sample consistency benchmark (its --quick run trains the demo's tiny map: ~15 s).
    assert "bench_consistency.py" in {b.name for b in BENCH}


@pytest.mark.parametrize("script", BENCH, ids=[b.stem for b in BENCH])
def test_benchmark_quick_run_ends_with_json(script, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", AUVGP_CACHE_DIR=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, str(script), "--quick", *EXTRA.get(script.name, [])],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    last = proc.stdout.strip().splitlines()[-1]
    figures = json.loads(last)
    assert isinstance(figures, dict) and figures, last
