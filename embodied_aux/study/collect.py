"""Collect a study folder's finished runs into `StudyResults`: rows per run and task, what is missing.

Everything is read from the study folder alone (``study.yaml`` plus each run's files), so a report
works on a half-finished or copied study.
"""
from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from embodied_aux.artifacts import END_TO_END, PROBE_TASKS, STAT_BASELINES
from embodied_aux.errors import UserError
from embodied_aux.study.config import EQUIVALENCE_MARGIN, ObjectiveSpec
from embodied_aux.study.jobfile import job_state, job_wall
from embodied_aux.study.results import ResultRow, read_baselines_json, read_probe_json, read_run_json

__all__ = ["Aggregate", "StudyResults", "collect"]



@dataclass
class Aggregate:
    """A row's results on one task over its seeds (``best`` is what the reference study reports)."""

    values: list[float]

    @property
    def best(self) -> float:
        return max(self.values)

    @property
    def worst(self) -> float:
        return min(self.values)

    @property
    def mean(self) -> float:
        return statistics.fmean(self.values)


@dataclass
class StudyResults:
    """All finished results of a study plus what is missing, in the study's row order."""

    name: str
    tasks: list[str]
    seeds: list[int]
    objectives: list[ObjectiveSpec]
    rows: list[ResultRow] = field(default_factory=list)
    incomplete: list[tuple[str, str, str]] = field(default_factory=list)  # run name, status, log path
    #: objective rows whose plugin declares an ``action_metric`` (single-step action prediction, the
    #: reference study's winning group), as recorded in their ``run.json``
    action_labels: set[str] = field(default_factory=set)
    #: the closed-loop evaluations (`embodied_aux.study.evaluations.ClosedLoop`; set by its
    #: ``collect_evaluations``, None before)
    closed_loop: Any = None
    #: the study folder (per-episode score paths in `rows` are relative to it)
    root: Path | None = None
    #: learning curves (``probe.budgets``): the main probe's budget, the curve's budgets (the main one
    #: included; empty without budgets) and the rows of the budget runs, one per run, task and seed
    main_frames: int | None = None
    budgets: list[int] = field(default_factory=list)
    curve_rows: list[ResultRow] = field(default_factory=list)
    #: the smallest acc3 difference the study treats as practically zero (``equivalence_margin`` of
    #: `~embodied_aux.study.config.StudyConfig`; its default for a study.yaml from before it existed)
    equivalence_margin: float = EQUIVALENCE_MARGIN
    _scores: dict[str, Any] = field(default_factory=dict, repr=False)
    _intervals: dict[tuple[str, str, str], Any] = field(default_factory=dict, repr=False)
    _curves: Any = field(default=None, repr=False)  # `embodied_aux.study.curves.learning_curves`, once computed

    def labels(self, kind: str | None = None) -> list[str]:
        """Row labels in display order: objectives, statistical baselines, end-to-end."""
        out: list[str] = []
        for row in self.rows:
            if (kind is None or row.kind == kind) and row.label not in out:
                out.append(row.label)
        order = {o.display_label(): i for i, o in enumerate(self.objectives)}
        kind_rank = {"objective": 0, "baseline": 1, "end_to_end": 2}
        kinds = {r.label: r.kind for r in self.rows}

        def key(label: str) -> tuple[int, int, str]:
            k = kinds[label]
            if k == "baseline":
                return (1, STAT_BASELINES.index(label) if label in STAT_BASELINES else 99, label)
            return (kind_rank.get(k, 3), order.get(label, 999), label)

        return sorted(out, key=key)

    def acc3(self, label: str, task: str) -> Aggregate | None:
        vals = [r.acc3 for r in self.rows if r.label == label and r.task == task and r.acc3 is not None]
        return Aggregate(vals) if vals else None

    def episode_scores(self, label: str, task: str) -> list[Any] | None:
        """The per-episode scores (`EpisodeScores`) of each seed of a row on a task, aligned on the
        same episode order; None when a seed has none (results from before they were saved)."""
        rows = [r for r in self.rows if r.label == label and r.task == task and r.acc3 is not None]
        return self.scores_of(rows, f"{label} on {task}")

    def rows_at(self, label: str, task: str, frames: int) -> list[ResultRow]:
        """A row's results on a task at one probe budget (a learning-curve point), one per seed: the
        main rows at ``probe.max_frames``, the budget runs' (`curve_rows`) at the other budgets."""
        return [r for r in (*self.rows, *self.curve_rows)
                if r.label == label and r.task == task and r.probe_frames == frames and r.acc3 is not None]

    def csv_columns(self) -> list[str]:
        """The columns of ``results.csv``: `CSV_COLUMNS`, less ``probe_frames`` in a study without
        learning curves (whose ``results.csv`` is then as before ``probe.budgets`` existed) and less
        the closed-loop ones in a study that does not evaluate (`closed_loop`; likewise)."""
        from embodied_aux.study.results import CLOSED_LOOP_COLUMNS, CSV_COLUMNS

        columns = list(CSV_COLUMNS) if self.budgets else [c for c in CSV_COLUMNS if c != "probe_frames"]
        if self.closed_loop is None or not self.closed_loop.active:
            columns = [c for c in columns if c not in CLOSED_LOOP_COLUMNS]
        return columns

    def scores_of(self, rows: list[ResultRow], where: str) -> list[Any] | None:
        """The per-episode scores of ``rows`` aligned on the first one's episodes; None when one has none."""
        from embodied_aux.probe.scores import EpisodeScores

        if not rows or any(not r.episodes for r in rows):
            return None
        out = []
        for r in rows:
            path = Path(r.episodes) if self.root is None else self.root / r.episodes
            if str(path) not in self._scores:
                try:
                    self._scores[str(path)] = EpisodeScores.load(path)
                except UserError:
                    return None
            out.append(self._scores[str(path)])
        return [s.aligned(out[0].keys, where=where) for s in out]

    def interval(self, label: str, task: str, metric: str = "acc3") -> Any:
        """Mean over seeds of a row's ``metric`` on a task with its two-level CI: seeds, then houses
        with their episodes (`embodied_aux.stats`, definition 7; a baseline has no seed level).
        None without per-episode scores. Computed once per row, task and metric."""
        from embodied_aux.stats import hierarchical_accuracy_ci, house_of

        key = (label, task, metric)
        if key not in self._intervals:
            scores = self.episode_scores(label, task)
            self._intervals[key] = None if not scores else hierarchical_accuracy_ci(
                [s.correct[metric] for s in scores], [s.scored[metric] for s in scores], [house_of(k) for k in scores[0].keys])
        return self._intervals[key]

    def difference(self, a: str | list[str], b: str | list[str], task: str, metric: str = "acc3") -> Any:
        """Two-level CI of ``acc(a) - acc(b)`` on the same test episodes (`embodied_aux.stats`,
        definition 7: houses shared, seeds drawn per row), a `~embodied_aux.stats.Difference`; a side
        that is a list of rows is their pooled mean over rows and seeds, each row's seeds drawn
        within it. None where a side has no per-episode scores or the sides were scored on
        different episodes."""
        from embodied_aux.stats import hierarchical_difference_ci, house_of

        sides, strata = [], []
        for side in (a, b):
            labels = [side] if isinstance(side, str) else list(side)
            pooled, rows = [], []
            for i, label in enumerate(labels):
                scores = self.episode_scores(label, task)
                if not scores:
                    return None
                pooled += scores
                rows += [i] * len(scores)
            sides.append(pooled)
            strata.append(rows)
        if not sides[0] or not sides[1]:
            return None
        keys = sides[0][0].keys
        try:
            sa, sb = ([s.aligned(keys, where=f"{task}") for s in side] for side in sides)
        except UserError:
            return None
        return hierarchical_difference_ci([s.correct[metric] for s in sa], [s.scored[metric] for s in sa],
                                          [s.correct[metric] for s in sb], [s.scored[metric] for s in sb],
                                          [house_of(k) for k in keys], a_strata=strata[0], b_strata=strata[1])

    def action_acc(self, label: str) -> Aggregate | None:
        """Pretraining single-step action accuracy over the row's seeds (one value per run)."""
        per_run: dict[Any, float] = {}
        for r in self.rows:
            if r.label == label and r.pretrain_action_acc is not None:
                per_run[r.run_dir] = r.pretrain_action_acc
        return Aggregate(list(per_run.values())) if per_run else None

    def kind_of(self, label: str) -> str:
        return next((r.kind for r in self.rows if r.label == label), "")

    def objective(self, loss: str, pretrain: str = "explore", horizon: Any = None) -> str | None:
        """Label of the first objective row with this loss (and horizon) pretrained on ``pretrain``."""
        for o in self.objectives:
            if o.loss == loss and list(o.pretrain_tasks) == [pretrain] and (
                    horizon is None or o.loss_args.get("horizon") == horizon):
                return o.display_label()
        return None


def _objectives_from(data: dict[str, Any]) -> list[ObjectiveSpec]:
    out = []
    for o in data.get("objectives") or []:
        out.append(ObjectiveSpec(loss=o["loss"], loss_args=dict(o.get("loss_args") or {}),
                                 pretrain_tasks=list(o.get("pretrain_tasks") or ["explore"]), label=o.get("label") or "",
                                 pretrain_frames=o.get("pretrain_frames")))
    return out


def collect(out: Path) -> StudyResults:
    """Read every finished run of the study in ``out`` (described by ``out/study.yaml``)."""
    import yaml

    spec_path = out / "study.yaml"
    if not spec_path.exists():
        raise UserError(f"{out}: no study.yaml here; is this a study folder (the --out of 'embodied-aux study')?")
    data = yaml.safe_load(spec_path.read_text()) or {}
    objectives = _objectives_from(data)
    tasks = list(data.get("tasks") or PROBE_TASKS)
    seeds = [int(s) for s in data.get("seeds") or [0]]
    baselines = list(data.get("baselines") or [])
    margin = data.get("equivalence_margin")
    res = StudyResults(name=str(data.get("name", out.name)), tasks=tasks, seeds=seeds, objectives=objectives, root=out,
                       equivalence_margin=EQUIVALENCE_MARGIN if margin is None else float(margin))
    runs = out / "runs"

    def note(run_dir: Path) -> None:
        res.incomplete.append((run_dir.name, job_state(run_dir), str(run_dir / "log.txt")))

    if any(b in STAT_BASELINES for b in baselines):
        bdir = runs / "baselines"
        try:
            scores = read_baselines_json(bdir / "baselines.json")
        except UserError:
            scores = {}
        if not scores:
            note(bdir)
        for name in baselines:
            for s in scores.get(name, []):
                if s.task in tasks:
                    res.rows.append(ResultRow("baseline", name, "", "", "explore", None, None, s.task, s.acc3, s.acc1,
                                              None, None, None, None, str(bdir.relative_to(out)), **s.cells,
                                              episodes=_rel(s.episodes, out)))
    for seed in seeds:
        if END_TO_END in baselines:
            edir = runs / f"end_to_end-s{seed}"
            try:
                scores_e = read_probe_json(edir / "probe.json")
            except UserError:
                scores_e = []
            if not scores_e:
                note(edir)
            wall = job_wall(edir)
            for s in scores_e:
                if s.task in tasks:
                    res.rows.append(ResultRow("end_to_end", END_TO_END, "", "", "", seed,
                                              s.seed if s.seed is not None else seed, s.task, s.acc3, s.acc1,
                                              None, None, None, wall, str(edir.relative_to(out)), **s.cells,
                                              episodes=_rel(s.episodes, out)))
        for obj in objectives:
            label = obj.display_label()
            rdir = runs / f"{label}-s{seed}"
            try:
                rec = read_run_json(rdir / "run.json")
            except UserError:
                rec = None
            if rec is None or rec.status != "finished":
                note(rdir)
                continue
            if rec.action_metric:
                res.action_labels.add(label)
            for s in rec.scores:
                if s.task not in tasks:
                    continue
                res.rows.append(ResultRow(
                    "objective", label, obj.loss, json.dumps(obj.loss_args, sort_keys=True), "+".join(obj.pretrain_tasks),
                    seed, s.seed if s.seed is not None else seed, s.task, s.acc3, s.acc1, rec.pretrain_action_acc,
                    rec.pretrain_val_loss, rec.frames, rec.wall_time_s if rec.wall_time_s is not None else job_wall(rdir),
                    str(rdir.relative_to(out)), **s.cells, episodes=_rel(s.episodes, out)))
    _collect_curves(res, out, data, note)
    return res


def _collect_curves(res: StudyResults, out: Path, data: dict[str, Any], note: Any) -> None:
    """The learning curves' budget runs (``LABEL-sSEED-probeB``, ``end_to_end-sSEED-probeB``) into
    `StudyResults.curve_rows`; the main rows get their budget, ``probe.max_frames``."""
    from embodied_aux.study.job import budget_job_name

    probe = data.get("probe") or {}
    res.main_frames = int(probe["max_frames"]) if probe.get("max_frames") is not None else None
    for r in res.rows:
        if r.kind != "baseline":
            r.probe_frames = res.main_frames
    budgets = [int(b) for b in probe.get("budgets") or []]
    if not budgets:
        return
    res.budgets = sorted({*budgets, *([res.main_frames] if res.main_frames is not None else [])})
    runs = out / "runs"
    for seed in res.seeds:
        for budget in res.budgets:
            if budget == res.main_frames:
                continue
            sources: list[tuple[str, ObjectiveSpec | None]] = []
            if END_TO_END in (data.get("baselines") or []):
                sources.append((f"{END_TO_END}-s{seed}", None))
            sources += [(f"{o.display_label()}-s{seed}", o) for o in res.objectives]
            for source, obj in sources:
                bdir = runs / budget_job_name(source, budget)
                try:
                    scores = read_probe_json(bdir / "probe.json")
                except UserError:
                    scores = []
                if not scores:
                    note(bdir)
                    continue
                try:
                    rec = read_run_json(runs / source / "run.json") if obj is not None else None
                except UserError:
                    rec = None
                wall = job_wall(bdir)
                for s in scores:
                    if s.task not in res.tasks:
                        continue
                    fields_: dict[str, Any] = {"kind": "end_to_end", "label": END_TO_END, "loss": "", "loss_args": "",
                                               "pretrain_tasks": "", "pretrain_action_acc": None, "pretrain_val_loss": None,
                                               "frames": None}
                    if obj is not None:
                        fields_ = {"kind": "objective", "label": obj.display_label(), "loss": obj.loss,
                                   "loss_args": json.dumps(obj.loss_args, sort_keys=True), "pretrain_tasks": "+".join(obj.pretrain_tasks),
                                   "pretrain_action_acc": rec.pretrain_action_acc if rec else None,
                                   "pretrain_val_loss": rec.pretrain_val_loss if rec else None, "frames": rec.frames if rec else None}
                    res.curve_rows.append(ResultRow(
                        **fields_, seed=seed, probe_seed=s.seed if s.seed is not None else seed, task=s.task, acc3=s.acc3,
                        acc1=s.acc1, wall_time_s=wall, run_dir=str(bdir.relative_to(out)), **s.cells,
                        episodes=_rel(s.episodes, out), probe_frames=budget))


def _rel(path: str | None, out: Path) -> str:
    """A per-episode scores file relative to the study folder when it lies inside (so a copied study
    still finds it), else as recorded; "" for none."""
    if not path:
        return ""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(out.resolve()))
    except ValueError:
        return str(p)
