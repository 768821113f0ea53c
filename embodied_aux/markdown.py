"""Table formatting, the bottom of every report: a Markdown table with ``|`` inside a cell escaped.

The study's report, its features' sections (closed loop, learning curves, decoding) and the
decoding job's own ``decode.md`` draw their tables here, one way.
"""
from __future__ import annotations

from typing import Any, Iterable

__all__ = ["md_table"]


def md_table(header: list[str], rows: Iterable[list[Any]]) -> str:
    """The Markdown table of ``header`` and ``rows`` (cells as ``str``; "modal|A" stays one cell).

    >>> print(md_table(["row", "acc3"], [["modal|A", "0.5"]]))
    | row | acc3 |
    |---|---|
    | modal\\|A | 0.5 |
    """
    def cell(text: Any) -> str:  # "modal|A" would otherwise split the cell
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return "\n".join(lines)
