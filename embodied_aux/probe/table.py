"""The results table: k-step accuracy per task for pretrained objectives, baselines and end-to-end.

Rows are plain ``{row name: {task: value}}``, a value being an accuracy, an `Interval` (the
accuracy with its 95 % CI over test episodes) or None; helpers turn a `BaselineResult`, `ProbeResult`s
and a `ProbeSummary` into rows, so the demo and the study build the same table.
"""
from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Mapping, Sequence

from embodied_aux.artifacts import PROBE_TASKS, STAT_BASELINES, BaselineResult, ProbeSummary
from embodied_aux.atomic import atomic_write_text
from embodied_aux.stats import Interval

Cell = "float | Interval | None"
Rows = Mapping[str, Mapping[str, Cell]]

__all__ = ["baseline_rows", "probe_row", "results_table", "write_results_table"]


def baseline_rows(baselines: BaselineResult, metric: str = "acc3") -> dict[str, dict[str, Cell]]:
    """Rows ``move_ahead``, ``modal|A``, ``modal|T`` from a `BaselineResult`, each cell with its CI when it has one."""
    out: dict[str, dict[str, Cell]] = {}
    for name in STAT_BASELINES:
        out[name] = {}
        for task in baselines.tasks:
            score = baselines.score(task, name)
            value, ci = score.metric(metric), score.interval(metric)
            out[name][task] = None if value is None else Interval(value, *ci) if ci else value
    return out


def probe_row(summary: ProbeSummary, metric: str = "acc3") -> dict[str, Cell]:
    """One row from a `ProbeSummary`: the best over seeds per task, with the 95 % CI of that best
    over test episodes (seeds resampled jointly, `embodied_aux.stats` definition 3) where every
    seed saved its per-episode scores."""
    from embodied_aux.probe.scores import EpisodeScores
    from embodied_aux.stats import accuracy_ci

    row: dict[str, Cell] = {}
    for task in summary.tasks:
        best = summary.best(task, metric)
        if best is None:
            continue
        results = summary.of(task)
        if len(results) == 1 and (ci := results[0].interval(metric)):
            row[task] = Interval(best, *ci)
            continue
        if all(r.episodes and Path(r.episodes).is_file() for r in results):
            scores = [EpisodeScores.load(r.episodes) for r in results]  # type: ignore[arg-type]
            scores = [s.aligned(scores[0].keys, where=f"{task} probes") for s in scores]
            interval = accuracy_ci([s.correct[metric] for s in scores], [s.scored[metric] for s in scores], combine="max")
            row[task] = interval if interval is not None else best
        else:
            row[task] = best
    return row


def _value(cell: Cell) -> float | None:
    return cell.value if isinstance(cell, Interval) else cell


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
    >>> md, csv_text = results_table({"imitation": {"objectnav": Interval(0.5, 0.45, 0.55)}}, ["objectnav"])
    >>> md.splitlines()[-1], csv_text.splitlines()
    ('| imitation | 0.500 [0.450, 0.550] |', ['model,objectnav_acc3,objectnav_acc3_ci_low,objectnav_acc3_ci_high', 'imitation,0.5000,0.4500,0.5500'])
    """
    with_ci = any(isinstance(row.get(t), Interval) for row in rows.values() for t in tasks)
    header = ["model", *[f"{t} {metric}" + (" [95% CI]" if with_ci else "") for t in tasks]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["model", *[c for t in tasks for c in ([f"{t}_{metric}", f"{t}_{metric}_ci_low", f"{t}_{metric}_ci_high"]
                                                            if with_ci else [f"{t}_{metric}"])]])

    def md(cell: Cell) -> str:
        if cell is None:
            return "-"
        return f"{cell:.3f}" if isinstance(cell, Interval) else f"{cell:.3f}"

    def cells(cell: Cell) -> list[str]:
        v = _value(cell)
        out = ["" if v is None else f"{v:.4f}"]
        if with_ci:
            out += [f"{cell.low:.4f}", f"{cell.high:.4f}"] if isinstance(cell, Interval) else ["", ""]
        return out

    for name, row in rows.items():
        vals = [row.get(t) for t in tasks]
        lines.append("| " + " | ".join([name.replace("|", "\\|"), *(md(v) for v in vals)]) + " |")
        writer.writerow([name, *(c for v in vals for c in cells(v))])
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
    atomic_write_text(md_path, md + "\n")
    atomic_write_text(csv_path, csv_text)
    return md_path, csv_path
