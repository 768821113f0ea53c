"""Read finished runs into flat result rows and write ``results.csv``.

The formats of ``run.json`` (written by ``fit``), ``probe.json`` (freeze-and-probe, end-to-end) and
``baselines.json`` belong to other modules; every assumption about their field names lives in the
three ``read_*`` functions and ``_task_scores`` below, so a format change is a change here only.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Iterable

__all__ = ["RunRecord", "ResultRow", "TaskScore", "read_run_json", "read_probe_json", "read_baselines_json",
           "write_csv", "read_csv", "CSV_COLUMNS"]

_TASK_NAMES = ("objectnav", "leave_and_return")


@dataclass(frozen=True)
class TaskScore:
    """One probe result: task, probe seed (None when the file gives only an aggregate), accuracies."""

    task: str
    seed: int | None
    acc3: float | None
    acc1: float | None


@dataclass
class RunRecord:
    """What the study needs from one finished ``fit`` run (``run.json``)."""

    status: str
    loss_name: str = ""
    loss_args: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    pretrain_action_acc: float | None = None
    pretrain_val_loss: float | None = None
    frames: int | None = None
    wall_time_s: float | None = None
    scores: list[TaskScore] = field(default_factory=list)


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or value is None:
        return None
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(out) else out


def _int(value: Any) -> int | None:
    out = _num(value)
    return None if out is None else int(out)


def _first(d: dict[str, Any], *keys: str) -> Any:
    for key in keys:
        if key in d and d[key] is not None:
            return d[key]
    return None


def _acc(d: dict[str, Any], k: int) -> float | None:
    return _num(_first(d, f"acc{k}", f"acc_{k}", f"val/acc{k}", f"{k}step_acc", f"acc{k}_max"))


def _task_scores(task: str, entry: Any) -> list[TaskScore]:
    """Per-seed scores of one task from a probe file's entry (seed dict, seed list or aggregate)."""
    if not isinstance(entry, dict):
        return []
    per_seed = _first(entry, "seeds", "per_seed", "runs")
    out: list[TaskScore] = []
    if isinstance(per_seed, dict):
        for seed, d in per_seed.items():
            if isinstance(d, dict):
                out.append(TaskScore(task, _int(seed), _acc(d, 3), _acc(d, 1)))
    elif isinstance(per_seed, list):
        for d in per_seed:
            if isinstance(d, dict):
                out.append(TaskScore(task, _int(d.get("seed")), _acc(d, 3), _acc(d, 1)))
    if not out and (_acc(entry, 3) is not None):
        out.append(TaskScore(task, _int(entry.get("seed")), _acc(entry, 3), _acc(entry, 1)))
    return out


def _probe_scores(probe: Any) -> list[TaskScore]:
    if isinstance(probe, list):  # a list of run_probe results, each naming its task and seed
        return [TaskScore(str(d["task"]), _int(d.get("seed")), _acc(d, 3), _acc(d, 1))
                for d in probe if isinstance(d, dict) and d.get("task") in _TASK_NAMES and _acc(d, 3) is not None]
    if not isinstance(probe, dict):
        return []
    for wrapper in ("results", "tasks"):
        if isinstance(probe.get(wrapper), (dict, list)) and not (set(probe) & set(_TASK_NAMES)):
            return _probe_scores(probe[wrapper])
    out: list[TaskScore] = []
    for task, entry in probe.items():
        if task in _TASK_NAMES:
            out.extend(_task_scores(task, entry))
        elif isinstance(task, str) and task.partition("/")[0] in _TASK_NAMES and isinstance(entry, dict):
            # FreezeAndProbe.results: {"TASK/SEED": run_probe result}
            name, _, seed = task.partition("/")
            if _acc(entry, 3) is not None:
                out.append(TaskScore(name, _int(seed), _acc(entry, 3), _acc(entry, 1)))
    return out


def _load(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable JSON ({exc})") from None


def read_probe_json(path: Path) -> list[TaskScore]:
    """Scores in a ``probe.json`` (empty when the file is missing or holds none)."""
    return _probe_scores(_load(path))


def read_run_json(path: Path) -> RunRecord | None:
    """The ``run.json`` of a fit run, or None when it does not exist yet."""
    data = _load(path)
    if not isinstance(data, dict):
        return None
    metrics = data.get("pretrain_metrics") or {}
    metric = data.get("action_metric") or "action_acc"
    action = _first(metrics, f"val/{metric}", metric, "val/action_acc", "action_acc")
    return RunRecord(
        status=str(data.get("status", "")),
        loss_name=str(data.get("loss_name", "")),
        loss_args=dict(data.get("loss_args") or {}),
        seed=_int(data.get("seed")),
        pretrain_action_acc=_num(action),
        pretrain_val_loss=_num(_first(metrics, "val/loss", "loss")),
        frames=_int(data.get("frames")),
        wall_time_s=_num(data.get("wall_time_s")),
        scores=_probe_scores(data.get("probe")),
    )


def read_baselines_json(path: Path) -> dict[str, list[TaskScore]]:
    """``{baseline: [TaskScore per task]}`` from ``baselines.json``, nested either way round."""
    data = _load(path)
    if not isinstance(data, dict):
        return {}
    for wrapper in ("results", "baselines"):  # compute_baselines nests under "results"
        if isinstance(data.get(wrapper), dict):
            data = data[wrapper]
            break
    out: dict[str, list[TaskScore]] = {}
    for outer, inner in data.items():
        if not isinstance(inner, dict):
            continue
        if outer in _TASK_NAMES:  # {task: {baseline: scores}}
            for name, d in inner.items():
                if isinstance(d, dict):
                    out.setdefault(name, []).append(TaskScore(outer, None, _acc(d, 3), _acc(d, 1)))
        else:  # {baseline: {task: scores}}
            for task, d in inner.items():
                if task in _TASK_NAMES and isinstance(d, dict):
                    out.setdefault(outer, []).append(TaskScore(task, None, _acc(d, 3), _acc(d, 1)))
    return out


@dataclass
class ResultRow:
    """One line of ``results.csv``: one run (or baseline) on one task."""

    kind: str  # objective | baseline | end_to_end
    label: str
    loss: str
    loss_args: str  # JSON
    pretrain_tasks: str  # "+"-joined
    seed: int | None
    probe_seed: int | None
    task: str
    acc3: float | None
    acc1: float | None
    pretrain_action_acc: float | None
    pretrain_val_loss: float | None
    frames: int | None
    wall_time_s: float | None
    run_dir: str


CSV_COLUMNS = [f.name for f in fields(ResultRow)]


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def write_csv(rows: Iterable[ResultRow], path: Path) -> None:
    """Write rows atomically (a reader never sees half a file)."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(v) for k, v in asdict(row).items()})
    tmp.replace(path)


def read_csv(path: Path) -> list[ResultRow]:
    """Rows back from ``results.csv`` (empty cells become None)."""
    ints = {"seed", "probe_seed", "frames"}
    floats = {"acc3", "acc1", "pretrain_action_acc", "pretrain_val_loss", "wall_time_s"}
    rows: list[ResultRow] = []
    with path.open(newline="") as fh:
        for raw in csv.DictReader(fh):
            vals: dict[str, Any] = {}
            for key in CSV_COLUMNS:
                cell = raw.get(key, "")
                if key in ints:
                    vals[key] = _int(cell) if cell != "" else None
                elif key in floats:
                    vals[key] = _num(cell) if cell != "" else None
                else:
                    vals[key] = cell
            rows.append(ResultRow(**vals))
    return rows
