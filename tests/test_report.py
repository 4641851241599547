"""Tests of auvgp_env.experiments.report: Markdown tables, cell formats and the report writer."""

import math

import pytest

from auvgp_env.experiments.report import Report, format_mean_ci, format_value, markdown_table


def test_markdown_table_and_report(tmp_path):
    t = markdown_table(["a", "b|c", "n"], [["x|y", 1.23456, float("nan")], ["z", 2.0, float("inf")]], digits=2)
    lines = t.splitlines()
    assert lines[0] == "| a | b\\|c | n |"  # a pipe inside a cell is escaped
    assert lines[1] == "|---|---:|---:|"  # numeric columns right-aligned
    assert lines[2] == "| x\\|y | 1.23 | nan |" and lines[3] == "| z | 2.00 | inf |"
    with pytest.raises(ValueError, match="row 0 has 2 cells, expected 3"):
        markdown_table(["a", "b", "c"], [[1, 2]])
    assert format_value(True) == "yes" and format_value(-math.inf) == "-inf" and format_value(3) == "3"
    rep = Report("T")
    rep.section("S").append(Report.image(tmp_path / "figs" / "f.png", tmp_path, "cap"))
    p = rep.save(tmp_path / "r.md")
    assert p.read_text() == "# T\n\n## S\n\n![cap](figs/f.png)\n\n*cap*\n"


def test_format_mean_ci():
    assert format_mean_ci(1.23456, 0.5, 2) == "1.23 ± 0.50"
    assert format_mean_ci(1.23456, float("nan"), 3) == "1.235"  # one value: no CI
    assert format_mean_ci(float("nan"), 0.1, 3) == "nan"
