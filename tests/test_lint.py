"""The project's lint contracts: the layers contract holds on the real tree, and it *fails* when an
upward import is added (checked on a temporary copy, so the check itself cannot silently pass).

ruff and mypy run from ``make lint`` (part of ``make test``); this file guards the import-linter
configuration, which is the one check whose breakage would otherwise go unnoticed: a contract whose
layer names no longer match any package passes vacuously.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")

pytestmark = pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is installed by the dev extra")


def _copy_tree(dst: Path) -> Path:
    """A copy of the three packages and pyproject.toml (no tests, docs or venv)."""
    for pkg in ("auvgp_env", "maps", "agents"):
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__", "data"))
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


def _lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    # PYTHONPATH=cwd: grimp imports the root packages to find them, so the copy must shadow the install.
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=cwd, capture_output=True, text=True,
                          env={"PYTHONPATH": str(cwd), "PATH": "/usr/bin:/bin"}, timeout=300)


def test_contracts_hold_on_the_tree():
    proc = _lint(ROOT)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "BROKEN" not in proc.stdout
    assert proc.stdout.count("KEPT") >= 2


@pytest.mark.parametrize("module, upward", [
    # the simulator reaching up to the maps, the maps to the filter, the filter to the envs
    ("auvgp_env/sim/terrain.py", "import maps.svgp_map"),
    ("maps/stopping.py", "import agents.particle_filter"),
    ("agents/resampling.py", "import auvgp_env.envs.base"),
    # a function-local import is an arrow too
    ("auvgp_env/uncertainty/ekf.py", "def _f():\n    import auvgp_env.experiments.demo"),
])
def test_an_upward_import_breaks_the_layers_contract(tmp_path, module, upward):
    tree = _copy_tree(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n\n{upward}\n")
    proc = _lint(tree)
    assert proc.returncode != 0, proc.stdout[-3000:]
    assert "BROKEN" in proc.stdout
    importer = module.removesuffix(".py").replace("/", ".")
    assert importer in proc.stdout, proc.stdout[-3000:]


def test_registration_may_not_import_a_layer(tmp_path):
    tree = _copy_tree(tmp_path)
    reg = tree / "auvgp_env/envs/registration.py"
    reg.write_text(reg.read_text() + "\nimport maps.train\n")
    proc = _lint(tree)
    assert proc.returncode != 0 and "Registration stays light" in proc.stdout, proc.stdout[-3000:]
