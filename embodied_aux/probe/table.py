"""The results table: k-step accuracy per task for pretrained objectives, baselines and end-to-end.

Rows are plain ``{row name: {task: acc3 or None}}``; helpers turn a `BaselineResult`, `ProbeResult`s
and a `ProbeSummary` into rows, so the demo and the study build the same table.
"""
from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Mapping, Sequence

from embodied_aux.artifacts import PROBE_TASKS, STAT_BASELINES, BaselineResult, ProbeSummary

Rows = Mapping[str, Mapping[str, "float | None"]]

__all__ = ["baseline_rows", "probe_row", "results_table", "write_results_table"]


def baseline_rows(baselines: BaselineResult, metric: str = "acc3") -> dict[str, dict[str, float]]:
    """Rows ``move_ahead``, ``modal|A``, ``modal|T`` from a `BaselineResult`."""
    return {name: {task: float(getattr(baselines.score(task, name), metric)) for task in baselines.tasks} for name in STAT_BASELINES}


def probe_row(summary: ProbeSummary, metric: str = "acc3") -> dict[str, float]:
    """One row from a `ProbeSummary`: the best over seeds per task."""
    return {task: best for task in summary.tasks if (best := summary.best(task, metric)) is not None}


def results_table(rows: Rows, tasks: Sequence[str] = PROBE_TASKS, metric: str = "acc3") -> tuple[str, str]:
    """(Markdown, CSV) of ``metric`` per task; a missing value is blank in CSV and ``-`` in Markdown.

    >>> md, csv_text = results_table({"imitation": {"objectnav": 0.5, "leave_and_return": 0.25}, "move_ahead": {"objectnav": 0.1}})
    >>> print(md)
    | model | objectnav acc3 | leave_and_return acc3 |
    |---|---|---|
    | imitation | 0.500 | 0.250 |
    | move_ahead | 0.100 | - |
    >>> results_table({"modal|A": {"objectnav": 0.2}}, ["objectnav"])[0].splitlines()[-1]  # '|' escaped for Markdown
    '| modal\\\\|A | 0.200 |'
    >>> csv_text.splitlines()[2]
    'move_ahead,0.1000,'
    """
    header = ["model", *[f"{t} {metric}" for t in tasks]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["model", *[f"{t}_{metric}" for t in tasks]])
    for name, row in rows.items():
        vals = [row.get(t) for t in tasks]
        lines.append("| " + " | ".join([name.replace("|", "\\|"), *("-" if v is None else f"{v:.3f}" for v in vals)]) + " |")
        writer.writerow([name, *("" if v is None else f"{v:.4f}" for v in vals)])
    return "\n".join(lines), buf.getvalue()


def write_results_table(rows: Rows, out: str | os.PathLike[str], tasks: Sequence[str] = PROBE_TASKS,
                        metric: str = "acc3") -> tuple[Path, Path]:
    """Write ``OUT.md`` and ``OUT.csv`` (``out`` without suffix, or with either); returns both paths."""
    base = Path(out)
    if base.suffix in (".md", ".csv"):
        base = base.with_suffix("")
    base.parent.mkdir(parents=True, exist_ok=True)
    md, csv_text = results_table(rows, tasks, metric)
    md_path, csv_path = base.with_suffix(".md"), base.with_suffix(".csv")
    md_path.write_text(md + "\n")
    csv_path.write_text(csv_text)
    return md_path, csv_path
