"""Read finished runs into flat result rows and write ``results.csv``.

``probe.json`` is a `ProbeSummary`, ``baselines.json`` a `BaselineResult` (``embodied_aux.artifacts``),
and ``run.json`` (written by ``fit``) carries the `ProbeSummary` under ``probe``. Each is read in its
one shape; a file of another schema or version is a one-line `UserError` naming it.
"""
from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Iterable, Sequence

from embodied_aux.artifacts import ACCURACIES, BaselineResult, ProbeSummary, read_json
from embodied_aux.atomic import atomic_path
from embodied_aux.errors import UserError

__all__ = ["ACCURACY_CELLS", "OTHER_ACCURACIES", "RunRecord", "ResultRow", "TaskScore", "accuracy_cells", "read_run_json", "read_probe_json", "read_baselines_json",
           "write_csv", "read_csv", "CSV_COLUMNS", "CLOSED_LOOP_COLUMNS"]


#: the accuracies a row reports beside acc3/acc1, each with ``_ci_low``/``_ci_high`` (`embodied_aux.probe.scores`)
OTHER_ACCURACIES: tuple[str, ...] = tuple(a for a in ACCURACIES if a not in ("acc3", "acc1"))


def accuracy_cells(src: Any) -> dict[str, float | None]:
    """``{name, name_ci_low, name_ci_high}`` for every accuracy except acc3/acc1's values, from a
    `ProbeResult` or `BaselineScore` (None where it was not measured)."""
    out: dict[str, float | None] = {}
    for name in ACCURACIES:
        if name not in ("acc3", "acc1"):
            out[name] = src.metric(name)
        ci = src.interval(name)
        out[f"{name}_ci_low"], out[f"{name}_ci_high"] = (None, None) if ci is None else ci
    return out


@dataclass(frozen=True)
class TaskScore:
    """One probe result: task, probe seed (None for a baseline), accuracies, per-episode scores file."""

    task: str
    seed: int | None
    acc3: float | None
    acc1: float | None
    cells: dict[str, float | None] = field(default_factory=dict)  # `accuracy_cells`
    episodes: str | None = None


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
    probe: ProbeSummary | None = None
    best_checkpoint: str | None = None
    action_metric: str | None = None  # the objective's own single-step action accuracy metric, if it has one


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


def _scores(summary: ProbeSummary) -> list[TaskScore]:
    return [TaskScore(r.task, r.seed, r.acc3, r.acc1, accuracy_cells(r), r.episodes) for r in summary.results]


def read_probe_json(path: Path) -> list[TaskScore]:
    """Per (task, seed) scores of a ``probe.json`` (empty while the file does not exist)."""
    if not path.exists():
        return []
    return _scores(ProbeSummary.from_json(path))


def read_run_json(path: Path) -> RunRecord | None:
    """The ``run.json`` of a fit run, or None when it does not exist yet.

    ``pretrain_action_acc`` is the validation value of the objective's own ``action_metric``
    (recorded in ``run.json``; None for objectives that predict no action).
    """
    if not path.exists():
        return None
    data = read_json(path)
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a JSON object")
    metrics = data.get("pretrain_metrics") or {}
    metric = data.get("action_metric")
    probe = None if data.get("probe") is None else ProbeSummary.from_dict(data["probe"], where=f"{path} (probe)")
    return RunRecord(
        status=str(data.get("status", "")),
        loss_name=str(data.get("loss_name", "")),
        loss_args=dict(data.get("loss_args") or {}),
        seed=_int(data.get("seed")),
        pretrain_action_acc=_num(metrics.get(f"val/{metric}")) if metric else None,
        pretrain_val_loss=_num(metrics.get("val/loss")),
        frames=_int(data.get("frames")),
        wall_time_s=_num(data.get("wall_time_s")),
        scores=_scores(probe) if probe is not None else [],
        probe=probe,
        best_checkpoint=data.get("best_checkpoint"),
        action_metric=metric or None,
    )


def read_baselines_json(path: Path) -> dict[str, list[TaskScore]]:
    """``{baseline: [TaskScore per task]}`` from a ``baselines.json`` (empty while it does not exist)."""
    if not path.exists():
        return {}
    res = BaselineResult.from_json(path)
    out: dict[str, list[TaskScore]] = {}
    for task, per in res.results.items():
        for name, score in per.items():
            out.setdefault(name, []).append(TaskScore(task, None, score.acc3, score.acc1, accuracy_cells(score), score.episode_scores))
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
    # 95 % bootstrap CIs over test episodes, and the accuracies beside acc3 (embodied_aux.probe.scores)
    acc3_ci_low: float | None = None
    acc3_ci_high: float | None = None
    acc1_ci_low: float | None = None
    acc1_ci_high: float | None = None
    acc3_nontrivial: float | None = None
    acc3_nontrivial_ci_low: float | None = None
    acc3_nontrivial_ci_high: float | None = None
    acc3_forward: float | None = None
    acc3_forward_ci_low: float | None = None
    acc3_forward_ci_high: float | None = None
    acc3_turn: float | None = None
    acc3_turn_ci_low: float | None = None
    acc3_turn_ci_high: float | None = None
    acc3_back: float | None = None
    acc3_back_ci_low: float | None = None
    acc3_back_ci_high: float | None = None
    acc3_done: float | None = None
    acc3_done_ci_low: float | None = None
    acc3_done_ci_high: float | None = None
    # closed loop (a study with an ``evaluate`` section): mean over episodes with its 95 % CI over
    # episodes, of this run's probe rolled out as a policy (`embodied_aux.study.evaluations`)
    success: float | None = None
    success_ci_low: float | None = None
    success_ci_high: float | None = None
    spl: float | None = None
    spl_ci_low: float | None = None
    spl_ci_high: float | None = None
    episodes: str = ""  # the per-episode scores file (paired comparisons), "" where none was saved
    # probe training budget (frames per task and seed) of this result: probe.max_frames for the main
    # probe, a probe.budgets entry for a learning-curve point; empty for the statistical baselines
    probe_frames: int | None = None


CSV_COLUMNS = [f.name for f in fields(ResultRow)]
#: the closed-loop columns, written only by a study that evaluates closed loop
CLOSED_LOOP_COLUMNS: tuple[str, ...] = tuple(f"{m}{end}" for m in ("success", "spl") for end in ("", "_ci_low", "_ci_high"))
#: every accuracy column of `ResultRow` other than acc3/acc1 themselves (values and CI ends)
ACCURACY_CELLS: tuple[str, ...] = tuple(c for c in CSV_COLUMNS if c.startswith(("acc3_", "acc1_")))


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def write_csv(rows: Iterable[ResultRow], path: Path, columns: Sequence[str] = CSV_COLUMNS) -> None:
    """Write rows atomically (a reader never sees half a file); ``columns``: which of `CSV_COLUMNS`."""
    with atomic_path(path, what="results table") as tmp, tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(v) for k, v in asdict(row).items()})


def read_csv(path: Path) -> list[ResultRow]:
    """Rows back from ``results.csv`` (empty cells become None)."""
    ints = {"seed", "probe_seed", "frames", "probe_frames"}
    floats = {"acc3", "acc1", "pretrain_action_acc", "pretrain_val_loss", "wall_time_s", *ACCURACY_CELLS}
    floats |= set(CLOSED_LOOP_COLUMNS)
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
