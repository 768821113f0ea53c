"""A study's results as the stages above collection read them: `StudyResults` (rows per run and
task, what is missing, the features' results) and `Aggregate` (a row's values over its seeds).

`embodied_aux.study.collect` fills them from a study folder; the statistics and the report read
them. Kept below both, so that the features' modules (learning curves, closed loop, decoding,
anchor pairs), which the planner imports, can name them without importing collection.
"""
from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from embodied_aux.artifacts import STAT_BASELINES
from embodied_aux.errors import UserError
from embodied_aux.study.config import EQUIVALENCE_MARGIN, ObjectiveSpec
from embodied_aux.study.results import ResultRow

if TYPE_CHECKING:
    from embodied_aux.study.config import StudyConfig
    from embodied_aux.study.job import PlannedJob

__all__ = ["Aggregate", "StudyResults", "study_path"]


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
    #: the study's config (its ``study.yaml``) and its plan (``jobs.json``), which the features'
    #: readers take their sections and jobs from
    config: StudyConfig | None = None
    plan: list[PlannedJob] = field(default_factory=list)
    #: the decoding probes' results (`embodied_aux.study.decode.DecodeTable`; set by its ``collect_decoding``)
    decoding: Any = None
    _scores: dict[str, Any] = field(default_factory=dict, repr=False)
    _intervals: dict[tuple[str, str, str], Any] = field(default_factory=dict, repr=False)
    _curves: Any = field(default=None, repr=False)  # `embodied_aux.study.curves.learning_curves`, once computed

    def note_missing(self, name: str, run_dir: Path) -> None:
        """Note a planned job without a result in `incomplete` (once: a feature's reader may run again)."""
        from embodied_aux.study.jobfile import job_state

        entry = (name, job_state(run_dir), str(run_dir / "log.txt"))
        if entry not in self.incomplete:
            self.incomplete.append(entry)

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


def study_path(path: str | None, out: Path) -> str:
    """A per-episode scores file relative to the study folder when it lies inside (so a copied study
    still finds it), else as recorded; "" for none."""
    if not path:
        return ""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(out.resolve()))
    except ValueError:
        return str(p)
