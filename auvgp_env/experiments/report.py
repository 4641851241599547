"""A small Markdown report writer (used by ``auvgp demo``) and the table-cell formats of Tables I and II.

A report is an ordered list of sections, each a heading plus blocks of Markdown (paragraphs,
tables, images). Images are linked by paths relative to the report file, so the output folder
can be moved or zipped as a whole and still render (GitHub, VS Code, pandoc).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from auvgp_env.fileio import write_text

__all__ = ["format_value", "format_mean_ci", "markdown_table", "Report"]


def format_value(v: Any, digits: int = 3) -> str:
    """One table cell: floats with ``digits`` decimals (``nan``/``inf`` spelled out), the rest ``str``."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return f"{v:.{digits}f}"
    return str(v)


def format_mean_ci(mean: float, half: float, digits: int) -> str:
    """``"mean ± half"`` with ``digits`` decimals; ``nan`` for a non-finite mean, the mean alone without a CI."""
    if not math.isfinite(mean):
        return "nan"
    if not math.isfinite(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 3,
                   align_right: Sequence[bool] | None = None) -> str:
    """A GitHub-flavoured Markdown table; every row must have ``len(headers)`` cells.

    ``align_right[i]`` right-aligns column ``i`` (default: numeric columns of the first row).
    A ``|`` inside a cell is escaped so it cannot break the layout.
    """
    n = len(headers)
    if n == 0:
        raise ValueError("a Markdown table needs at least one column")
    for i, r in enumerate(rows):
        if len(r) != n:
            raise ValueError(f"table row {i} has {len(r)} cells, expected {n} (headers {list(headers)})")
    if align_right is None:
        first = rows[0] if rows else [""] * n
        align_right = [isinstance(c, (int, float)) and not isinstance(c, bool) for c in first]

    def cell(v: Any) -> str:
        return format_value(v, digits).replace("|", "\\|")

    lines = ["| " + " | ".join(cell(h) for h in headers) + " |",
             "|" + "|".join("---:" if a else "---" for a in align_right) + "|"]
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


@dataclass
class Report:
    """An ordered Markdown document written to ``path`` by :meth:`save`.

    Attributes:
        title: the level-1 heading.
        sections: ``(heading, [markdown blocks])`` in order.
    """

    title: str
    sections: list[tuple[str, list[str]]] = field(default_factory=list)

    def section(self, heading: str) -> list[str]:
        """Start a level-2 section; returns its block list (append Markdown strings to it)."""
        blocks: list[str] = []
        self.sections.append((heading, blocks))
        return blocks

    @staticmethod
    def image(path: str | os.PathLike[str], report_dir: str | os.PathLike[str], caption: str) -> str:
        """Markdown image of ``path`` linked relative to ``report_dir`` (forward slashes on every OS)."""
        rel = os.path.relpath(Path(path).resolve(), Path(report_dir).resolve())
        return f"![{caption}]({Path(rel).as_posix()})\n\n*{caption}*"

    def to_markdown(self) -> str:
        """The whole document."""
        parts = [f"# {self.title}", ""]
        for heading, blocks in self.sections:
            parts += [f"## {heading}", ""]
            for b in blocks:
                parts += [b.rstrip("\n"), ""]
        return "\n".join(parts).rstrip("\n") + "\n"

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the document (UTF-8) atomically into an existing folder, replacing an older one; its path."""
        p = Path(path)
        write_text(p, self.to_markdown(), force=True, what="report")
        return p
