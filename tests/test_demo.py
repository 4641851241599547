"""Tests of auvgp_env.experiments.demo (``auvgp demo``), its demo_config, demo_envs and demo_report: the tiny demo end to end through the CLI."""

import math
import re

import pytest

from auvgp_env.cli import build_parser, main
from auvgp_env.experiments.demo import config_from_args
from auvgp_env.experiments.demo_config import PRESETS, DemoConfig, preset
from auvgp_env.experiments.table2 import METHODS


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    rc = main(["demo", "--size", "tiny", "--seed", "3", "--out", str(out), "--no-progress"])
    return rc, out


def _numbers(cell: str) -> list[float]:
    """Every number in a table cell ("1.234", "1.2 ± 0.3", "nan")."""
    return [float(v) for v in re.findall(r"-?(?:\d+\.?\d*(?:e-?\d+)?|nan|inf)", cell)]


def _table_rows(md: str, first_cell: str) -> list[list[str]]:
    """Cells of the Markdown table rows whose first cell is ``first_cell``."""
    rows = []
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if cells[0] == first_cell:
                rows.append(cells)
    return rows


def test_tiny_demo_writes_report_with_finite_tables(tiny_run, capsys):
    rc, out = tiny_run
    assert rc == 0
    report = out / "report.md"
    assert report.is_file()
    md = report.read_text(encoding="utf-8")
    # Table I: one row (yaw noise 1e-3) in the main, the supplementary and the paired-difference
    # table, every cell finite.
    t1 = _table_rows(md, "0.001")
    assert len(t1) == 3
    assert len(t1[0]) == 10  # noise + the paper's 9 columns
    for row in t1:
        for cell in row[1:]:
            vals = _numbers(cell)
            assert vals and all(math.isfinite(v) for v in vals), (row, cell)
    # Table II: every method of auvgp_env.experiments.table2, RMSE_xyz / RMSE_θ / final error finite and non-negative.
    for method in METHODS:
        (row,) = _table_rows(md, method)
        vals = [v for c in row[1:4] for v in _numbers(c)]
        assert len(vals) == 3 and all(math.isfinite(v) and v >= 0 for v in vals), row
        # Consistency: the 95 % coverage is a fraction (n/a for DR), the NEES non-negative.
        cons = [v for c in row[4:6] for v in _numbers(c)]
        assert (row[4] == "n/a" and "DR" in method) or (len(cons) == 2 and 0.0 <= cons[0] <= 1.0 and cons[1] >= 0), row
    # The DR started 20 m off cannot have an RMSE below ~the offset minus the short transect's drift.
    (dr,) = _table_rows(md, "DR")
    assert _numbers(dr[1])[0] > 10.0
    # One row per environment, each with a finite return and position error.
    for env_id in ("auvgp_env/TerrainLocalization-v0", "auvgp_env/FilterTuning-v0", "auvgp_env/ActiveLocalization-v0"):
        (row,) = _table_rows(md, env_id)
        assert int(row[2]) == PRESETS["tiny"].env_steps
        assert math.isfinite(float(row[4])) and float(row[4]) <= 0.0  # rewards are minus errors
        assert math.isfinite(float(row[5]))
    # Stage timings listed, the reductions stated, the exact command quoted.
    assert "## Stage timings" in md and "## Reductions against the paper" in md
    assert "S = 16 inducing points instead of 1000" in md
    assert "--seed 3 --size tiny" in md


def test_tiny_demo_figures_and_files(tiny_run):
    _, out = tiny_run
    md = (out / "report.md").read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    names = {p.split("_yaw")[0] for p in images}
    # GT/DR/UI mean/error, DI+UI means and errors, DI+UI variance, tracks, env frames.
    assert names == {"maps", "means", "variance", "trajectory.png", "environments.png"}
    for p in images:
        assert (out / p).stat().st_size > 10_000, p  # a real PNG with content, linked relative to the report
    for name in ("table1.md", "table1.json", "table2.md", "table2.json", "maps/di_yaw0.001_seed3.map",
                 "maps/ui_yaw0.001_seed3.map"):
        assert (out / name).stat().st_size > 0, name


def test_second_run_same_seed_same_tables_and_printed(tiny_run, tmp_path, capsys):
    """Deterministic under a seed: a second run (no envs) reproduces both tables exactly; the CLI prints them."""
    _, out = tiny_run
    capsys.readouterr()
    rc = main(["demo", "--size", "tiny", "--seed", "3", "--out", str(tmp_path), "--no-progress", "--no-envs"])
    assert rc == 0
    text = capsys.readouterr().out
    assert (tmp_path / "table1.md").read_text() == (out / "table1.md").read_text()
    assert (tmp_path / "table2.md").read_text() == (out / "table2.md").read_text()
    assert "Table I:" in text and "Table II:" in text
    assert f"report: {tmp_path / 'report.md'}" in text
    assert "[demo] 5/5" in text and "Gymnasium" not in text  # --no-envs drops the stage
    assert not (tmp_path / "environments.png").exists()


def test_cli_overrides_reach_the_config():
    parser = build_parser(load="demo")
    args = parser.parse_args(["demo", "--size", "tiny", "--steps", "10", "--beams", "4", "--threads", "2"])
    cfg, cmd = config_from_args(args)
    assert (cfg.max_steps, cfg.n_beams, cfg.pf_beams, cfg.threads) == (10, 4, 4, 2)
    assert cfg.num_inducing == PRESETS["tiny"].num_inducing and cfg.size == "tiny+custom"
    assert cmd == "auvgp demo --out demo_out --seed 0 --size tiny --steps 10 --beams 4 --threads 2"
    cfg, _ = config_from_args(parser.parse_args(["demo"]))
    assert cfg == PRESETS["small"]  # no option given: exactly the default preset


def test_help_lists_every_option_with_default_and_unit(capsys):
    parser = build_parser(load="demo")
    with pytest.raises(SystemExit):
        parser.parse_args(["demo", "--help"])
    text = capsys.readouterr().out
    for opt in ("--out", "--seed", "--size", "--inducing", "--steps", "--beams", "--pf-seeds", "--env-steps",
                "--threads", "--no-envs", "--progress"):
        assert opt in text, opt
    flat = " ".join(text.split())
    assert "(default: demo_out)" in flat and "(default: small)" in flat
    assert "(tiny 16, small 256, full 1000)" in flat  # preset values instead of "None"
    assert flat.count("(count") >= 6


def test_presets_and_overrides():
    assert preset("small") == PRESETS["small"]
    assert preset("full").terrain_size_m is None  # every preset validates; full uses the whole 1 km² terrain
    c = preset("tiny", num_inducing=8, max_steps=None)
    assert c.num_inducing == 8 and c.max_steps == PRESETS["tiny"].max_steps and c.size == "tiny+custom"
    assert preset("tiny", num_inducing=PRESETS["tiny"].num_inducing).size == "tiny"  # no actual change
    with pytest.raises(ValueError, match="unknown demo size"):
        preset("huge")
    with pytest.raises(ValueError, match="num_inducing must be >= 1"):
        preset("tiny", num_inducing=0)
    with pytest.raises(ValueError, match="measurement_noise"):
        DemoConfig(measurement_noise=(0.5, -1.0)).validate()
    with pytest.raises(ValueError, match="env_steps"):
        DemoConfig(env_steps=-1).validate()
    # The presets are ordered by cost: small is the paper's reduced setting, full its own.
    assert PRESETS["tiny"].num_inducing < PRESETS["small"].num_inducing < PRESETS["full"].num_inducing == 1000
    assert PRESETS["full"].batch_size == 4000 and PRESETS["full"].optimizer == "adam"


def test_bad_cli_input_is_one_clear_line(tmp_path, capsys):
    rc = main(["demo", "--size", "tiny", "--steps", "0", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "auvgp demo: error: max_steps must be >= 1" in err
    rc = main(["demo", "--size", "tiny", "--threads", "0", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2 and "--threads must be >= 1" in capsys.readouterr().err
