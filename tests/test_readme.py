"""Every code block of README.md runs, in order, in one scratch folder, so the docs cannot rot.

``python`` blocks run in a fresh interpreter, ``bash`` blocks in ``bash -euo pipefail`` with this
interpreter's ``bin`` folder (where ``auvgp`` lives) first on ``PATH``; ``bibtex`` blocks are
data and are checked for well-formedness. A block of any other language fails the test, so a new
block cannot silently escape it.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _blocks() -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in FENCE.finditer(README.read_text(encoding="utf-8"))]


def _paper_layout_checkpoint(path: Path) -> None:
    """A checkpoint as the paper's public code writes it (plain state dict, old key names)."""
    from maps.svgp_model import make_model

    torch.manual_seed(0)
    z = torch.rand(20, 2, dtype=torch.float64) * 200.0
    model, likelihood = make_model(z, nu=2.5, ard=True)
    state = {k: v for k, v in model.state_dict().items() if "constraint" not in k}
    state["mean.constant"] = torch.tensor([-35.0], dtype=torch.float64)
    del state["mean.raw_constant"]
    state["likelihood.noise_covar.raw_noise"] = likelihood.noise_covar.raw_noise.detach().clone()
    torch.save(state, path)


def test_readme_has_the_promised_sections():
    text = README.read_text(encoding="utf-8")
    for needle in ("make demo", "make test", "auvgp --help", "Your own data", "Benchmarks", "Citing"):
        assert needle in text, needle
    assert "DEMO_TIMING" not in text and "BENCH_TABLE" not in text, "unfilled placeholder in README"


def test_every_readme_code_block_runs(tmp_path):
    blocks = _blocks()
    assert sum(lang == "python" for lang, _ in blocks) >= 3 and any(lang == "bash" for lang, _ in blocks)
    _paper_layout_checkpoint(tmp_path / "paper_checkpoint.pth")
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = "Agg"
    env["AUVGP_CACHE_DIR"] = str(tmp_path / "cache")
    env["OMP_NUM_THREADS"] = "1"
    for i, (lang, code) in enumerate(blocks):
        if lang == "bibtex":
            assert code.lstrip().startswith("@") and code.count("{") == code.count("}"), f"block {i}"
            continue
        if lang == "text":  # the layout listing: every folder it names exists
            root = README.parent
            for line in code.splitlines():
                folder = line.split()[0]
                assert folder.endswith("/") and (root / folder).is_dir(), f"README block {i}: no folder {folder}"
            continue
        if lang == "python":
            cmd = [sys.executable, "-c", code]
        elif lang == "bash":
            cmd = ["bash", "-euo", "pipefail", "-c", code]
        else:
            pytest.fail(f"README block {i} has language {lang!r}: tag it python, bash, bibtex or text")
        proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"README block {i} ({lang}) failed:\n{code}\n--- stderr ---\n{proc.stderr[-3000:]}"
