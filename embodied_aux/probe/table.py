"""The results table: k-step accuracy per task for pretrained objectives, baselines and end-to-end.

Rows are plain ``{row name: {task: acc3 or None}}``; helpers turn `compute_baselines`, `run_probe`
and ``probe.json`` outputs into rows, so the demo and the study build the same table.
"""
from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from embodied_aux.probe.baselines import BASELINES
from embodied_aux.probe.tasks import PROBE_TASKS

Rows = Mapping[str, Mapping[str, "float | None"]]

__all__ = ["baseline_rows", "probe_json_row", "probe_results_row", "results_table", "write_results_table"]


def baseline_rows(baselines: Mapping[str, Any], metric: str = "acc3") -> dict[str, dict[str, float]]:
    """Rows ``move_ahead``, ``modal|A``, ``modal|T`` from a `compute_baselines` result."""
    res = baselines["results"]
    return {name: {task: float(res[task][name][metric]) for task in res} for name in BASELINES}


def probe_results_row(results: Sequence[Mapping[str, Any]], metric: str = "acc3") -> dict[str, float]:
    """One row from `run_probe` results (any tasks, any seeds): the max over seeds per task."""
    row: dict[str, float] = {}
    for r in results:
        row[r["task"]] = max(row.get(r["task"], float("-inf")), float(r[metric]))
    return row


def probe_json_row(summary: Mapping[str, Any], metric: str = "acc3") -> dict[str, float]:
    """One row from a ``probe.json`` (`FreezeAndProbe`): the max over seeds per task."""
    return {task: float(t["max"][metric]) for task, t in summary["tasks"].items()}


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
