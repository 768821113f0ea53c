"""Learning curves over probe budgets (the low-data regime) and the sample-efficiency summary.

With ``probe.budgets`` set, every pretrained checkpoint and the end-to-end model are probed at each
budget (`with_budget_jobs`: one probe training run per budget, from the same
frozen checkpoint as the main probe; the main probe at ``probe.max_frames`` is the point at that
budget). A **curve point** of a row on a task is the mean over its seeds of the accuracy on the test
episodes of the probes trained with that many frames, with the 95 % CI of the main table
(`embodied_aux.stats`, definition 7: a two-level bootstrap over the seeds, then the test houses with
all their episodes). Every point of a curve combines the same seeds: those present at all of its
budgets (``probe.budget_seeds`` when set), so the main probe's point of a three-seed study whose
curves have one seed is that seed's.

The **sample-efficiency summary** reads three numbers off each curve, per task and metric, all
against the best statistical baseline ``b`` (the one with the highest accuracy on that task and
metric; the baselines need no training):

- *frames to baseline*: the probe frames at which the curve first reaches ``b``'s accuracy,
  interpolated linearly in log frames between the two budgets around the crossing
  (`frames_to_reach`); ``≤ B`` when the smallest budget B already reaches it, ``not reached`` when no
  budget does.
- *frames to target*: the same for ``T = b + (c - b) / 2``, half-way from ``b`` to the ceiling ``c``
  (``end_to_end`` at its largest budget; without it, the highest point of any row); no target when
  ``c <= b``.
- *resolved from*: the smallest budget at which the row is above ``b`` with a paired CI
  (`embodied_aux.stats`, definition 7: the difference row − baseline on the same test episodes,
  the houses drawn shared, the row's seeds drawn) whose lower end is above 0; ``not resolved`` when
  no budget is.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from embodied_aux.artifacts import END_TO_END
from embodied_aux.atomic import atomic_path
from embodied_aux.errors import UserError
from embodied_aux.stats import Interval, hierarchical_accuracy_ci, hierarchical_difference_ci, house_of
from embodied_aux.study.config import StudyConfig
from embodied_aux.study.job import Job, budget_job_name, owned_job, run_name
from embodied_aux.study.jobfile import job_wall
from embodied_aux.study.kinds import END_TO_END_PROBE, PROBE
from embodied_aux.study.results import ResultRow
from embodied_aux.study.resultset import StudyResults, study_path

__all__ = ["CURVE_COLUMNS", "CURVE_METRICS", "Curves", "CurvePoint", "curve_filename", "curves_section", "frames_to_reach",
           "learning_curves", "plot_learning_curves", "wandb_curves", "write_curves_csv"]

#: the accuracies a learning curve shows
CURVE_METRICS = ("acc3", "acc3_nontrivial")
#: columns of ``curves.csv`` (one line per row, task and budget)
CURVE_COLUMNS = ["row", "kind", "task", "probe_frames", "seeds", *(f"{m}{s}" for m in CURVE_METRICS for s in ("", "_ci_low", "_ci_high"))]
_METRIC_TITLES = {"acc3": "acc3", "acc3_nontrivial": "acc3_nontrivial (target ≠ modal plan)"}

Reach = tuple[str, float | None]  # ("at", F) | ("at_most", smallest budget) | ("not_reached", None)


def curve_filename(task: str) -> str:
    """The learning-curve figure of ``task``, written next to ``figure2.png``."""
    return f"learning_curves_{task}.png"


@dataclass(frozen=True)
class CurvePoint:
    """One row's accuracy on one task at one probe budget: mean over ``seeds`` and its 95 % CI."""

    label: str
    kind: str
    task: str
    frames: int
    metric: str
    seeds: int
    mean: float
    ci: Interval | None


@dataclass
class Curves:
    """A study's learning curves: their points, the baselines' levels and the sample-efficiency summary
    (keys: ``(task, metric)``, or ``(label, task, metric)`` per row)."""

    budgets: list[int]
    main_frames: int | None
    labels: list[str]  # curve rows in display order: objectives, then end_to_end
    points: list[CurvePoint]
    baselines: dict[tuple[str, str], dict[str, float]]  # {baseline: mean accuracy}
    best: dict[tuple[str, str], str | None]  # the best baseline's name
    targets: dict[tuple[str, str], tuple[float, str] | None]  # (T, how it was set)
    to_baseline: dict[tuple[str, str, str], Reach]  # frames to the best baseline's accuracy
    to_target: dict[tuple[str, str, str], Reach]  # frames to T
    resolved: dict[tuple[str, str, str], tuple[int | None, Interval | None] | None]  # (first budget, its difference)

    def curve(self, label: str, task: str, metric: str) -> list[CurvePoint]:
        return [p for p in self.points if p.label == label and p.task == task and p.metric == metric]


def _value(row: Any, metric: str) -> float | None:
    return row.acc3 if metric == "acc3" else getattr(row, metric)


def _curve_rows(res: StudyResults, label: str, task: str, frames: int) -> list[Any]:
    """``label``'s results on ``task`` at ``frames``, of the seeds its curve has at every budget."""
    by_budget = [{r.seed for r in res.rows_at(label, task, b)} for b in res.budgets]
    present = [seeds for seeds in by_budget if seeds]
    common = set.intersection(*present) if present else set()
    return [r for r in res.rows_at(label, task, frames) if r.seed in common]


def _points(res: StudyResults, label: str, task: str, metric: str) -> list[CurvePoint]:
    out = []
    for frames in res.budgets:
        rows = _curve_rows(res, label, task, frames)
        vals = [v for r in rows if (v := _value(r, metric)) is not None]
        if not vals:
            continue
        scores = res.scores_of(rows, f"{label} on {task} at {frames} probe frames")
        ci = hierarchical_accuracy_ci([s.correct[metric] for s in scores], [s.scored[metric] for s in scores],
                                      [house_of(k) for k in scores[0].keys]) if scores else None
        out.append(CurvePoint(label, rows[0].kind, task, frames, metric, len(vals), sum(vals) / len(vals), ci))
    return out


def frames_to_reach(curve: list[tuple[int, float]], target: float) -> Reach:
    """Probe frames at which ``curve`` ((frames, accuracy), by frames) first reaches ``target``,
    interpolated linearly in log frames between the last point below it and the first at or above:
    ``("at", F)``; ``("at_most", smallest budget)`` when the first point already reaches it;
    ``("not_reached", None)``.

    >>> frames_to_reach([(1000, 0.2), (100000, 0.4)], 0.3)
    ('at', 10000.0)
    >>> frames_to_reach([(1000, 0.5)], 0.3), frames_to_reach([(1000, 0.1), (10000, 0.2)], 0.3)
    (('at_most', 1000.0), ('not_reached', None))
    """
    prev: tuple[int, float] | None = None
    for frames, acc in curve:
        if acc >= target:
            if prev is None:
                return "at_most", float(frames)
            (f0, a0), lf1 = prev, math.log10(frames)
            lf0 = math.log10(f0)
            return "at", float(round(10 ** (lf0 + (target - a0) / (acc - a0) * (lf1 - lf0)), 6))
        prev = (frames, acc)
    return "not_reached", None


def _resolved(res: StudyResults, label: str, task: str, metric: str, baseline: str | None) -> tuple[int | None, Interval | None] | None:
    """Smallest budget at which ``label`` − ``baseline`` on ``metric`` has a paired CI above 0
    (``(None, None)``: at none); None when no budget has per-episode scores to compare."""
    if baseline is None:
        return None
    base = res.episode_scores(baseline, task)
    if not base:
        return None
    compared = False
    for frames in res.budgets:
        scores = res.scores_of(_curve_rows(res, label, task, frames), f"{label} on {task} at {frames} probe frames")
        if not scores:
            continue
        try:
            b = base[0].aligned(scores[0].keys, where=f"{baseline} on {task}")
        except UserError:
            continue
        compared = True
        diff = hierarchical_difference_ci([s.correct[metric] for s in scores], [s.scored[metric] for s in scores],
                                          b.correct[metric], b.scored[metric], [house_of(k) for k in scores[0].keys])
        if diff is not None and diff.low > 0:
            return frames, diff
    return (None, None) if compared else None


def learning_curves(res: StudyResults) -> Curves | None:
    """Every curve point and the sample-efficiency summary of a study; None without ``probe.budgets``.

    Computed once per `StudyResults` (the report and W&B share it: the bootstraps are the cost)."""
    if not res.budgets:
        return None
    if res._curves is not None:
        return res._curves  # type: ignore[no-any-return]
    present = {r.label for r in (*res.rows, *res.curve_rows) if r.kind != "baseline"}
    labels = [lab for lab in (*(o.display_label() for o in res.objectives), END_TO_END) if lab in present]
    curves = Curves(list(res.budgets), res.main_frames, labels, [], {}, {}, {}, {}, {}, {})
    for task in res.tasks:
        for metric in CURVE_METRICS:
            key = (task, metric)
            level: dict[str, float] = {}
            for b in res.labels("baseline"):
                vals = [v for r in res.rows if r.label == b and r.task == task and (v := _value(r, metric)) is not None]
                if vals:
                    level[b] = sum(vals) / len(vals)
            curves.baselines[key] = level
            by_label = {lab: _points(res, lab, task, metric) for lab in labels}
            curves.points += [p for c in by_label.values() for p in c]
            best = max(level, key=level.__getitem__) if level else None
            curves.best[key] = best
            e2e = by_label.get(END_TO_END, [])
            if e2e:
                ceiling, how = e2e[-1].mean, f"{END_TO_END} at {_frames(e2e[-1].frames)} frames"
            else:
                tops = [p for c in by_label.values() for p in c]
                top = max(tops, key=lambda p: p.mean) if tops else None
                ceiling, how = (top.mean, f"the highest point, {top.label} at {_frames(top.frames)}") if top else (None, "")
            if best is None or ceiling is None or ceiling <= level[best]:
                curves.targets[key] = None
            else:
                curves.targets[key] = (level[best] + (ceiling - level[best]) / 2,
                                       f"half-way from {best} ({level[best]:.3f}) to {how} ({ceiling:.3f})")
            for lab, c in by_label.items():
                pts = [(p.frames, p.mean) for p in c]
                if best is not None:
                    curves.to_baseline[(lab, task, metric)] = frames_to_reach(pts, level[best])
                t = curves.targets[key]
                if t is not None:
                    curves.to_target[(lab, task, metric)] = frames_to_reach(pts, t[0])
                curves.resolved[(lab, task, metric)] = _resolved(res, lab, task, metric, best)  # None: nothing to compare
    res._curves = curves
    return curves


# ------------------------------------------------------------------------------------------------ output


def _frames(n: float) -> str:
    """``10K``, ``12.5K``, ``1M``: budgets as people say them.

    >>> _frames(10000), _frames(12500), _frames(300), _frames(2_000_000), _frames(31622.8)
    ('10K', '12.5K', '300', '2M', '31.6K')
    """
    for scale, unit in ((1e6, "M"), (1e3, "K")):
        if n >= scale:
            return f"{n / scale:.3g}{unit}"
    return f"{n:.3g}"


def _cell(p: CurvePoint | None) -> str:
    if p is None:
        return "—"
    return f"{p.mean:.3f}" + ("" if p.ci is None else f" [{p.ci.low:.3f}, {p.ci.high:.3f}]")


def _reach_cell(r: Reach | None) -> str:
    if r is None:
        return "—"
    how, frames = r
    return {"at": _frames(frames or 0), "at_most": f"≤ {_frames(frames or 0)}"}.get(how, "not reached")


def _resolved_cell(r: tuple[int | None, Interval | None] | None) -> str:
    if r is None:
        return "— (no per-episode scores)"
    if r[0] is None:
        return "not resolved"
    return f"{_frames(r[0])} ({r[1].value:+.3f} [{r[1].low:+.3f}, {r[1].high:+.3f}])" if r[1] else _frames(r[0])


def curves_section(res: StudyResults, curves: Curves | None) -> list[str]:
    """The report's learning-curve section (Markdown lines); empty without ``probe.budgets``."""
    from embodied_aux.study.chart import TASK_TITLES
    from embodied_aux.markdown import md_table

    if curves is None:
        return []
    main = f"`probe.max_frames` = {_frames(curves.main_frames)}" if curves.main_frames else "`probe.max_frames`"
    lines = [
        "## Learning curves: the low-data regime",
        "",
        f"Every pretrained checkpoint and the end-to-end model probed at each budget of `probe.budgets` "
        f"({', '.join(_frames(b) for b in curves.budgets)} frames per task and seed): one probe training run per budget, "
        f"from the checkpoint the main probe froze, with its learning rate, batch size and seed; the point at {main} is "
        "the main probe (Figure 2). A point is the mean over the seeds the row has at every budget (`probe.budget_seeds` "
        "when set) of the accuracy on the test episodes, its band (and the bracket in the tables) the 95 % two-level "
        "bootstrap CI over those seeds and the test houses with all their episodes. "
        "Horizontal lines: the statistical baselines, which need no training. `curves.csv` holds every point; "
        "`results.csv` the probe runs behind them (column `probe_frames`).",
        "",
    ]
    for task in res.tasks:
        title = TASK_TITLES.get(task, task)
        lines += [f"### {title}", "", f"![Learning curves: {title}]({curve_filename(task)})", ""]
        for metric in CURVE_METRICS:
            if not any(p.task == task and p.metric == metric for p in curves.points):
                lines += [f"`{metric}`: not recorded by any run.", ""]
                continue
            rows = []
            for lab in curves.labels:
                by = {p.frames: p for p in curves.curve(lab, task, metric)}
                rows.append([lab, *(_cell(by.get(b)) for b in curves.budgets)])
            lines += [f"`{metric}` by probe frames:", "", md_table(["row", *(_frames(b) for b in curves.budgets)], rows), ""]
    lines += [
        "### Sample efficiency",
        "",
        "Three readings of each curve against the best statistical baseline B of the task and metric. **Frames to B**: "
        "the probe frames at which the row's mean first reaches B's accuracy, interpolated linearly in log frames between "
        "the budgets around the crossing; `≤ F` when the smallest budget F already reaches it, `not reached` when no "
        "budget does. **Frames to T**: the same for the target T half-way from B to the ceiling (end_to_end at its "
        "largest budget; without end_to_end, the highest point of any row). **Resolved from**: the smallest budget at "
        "which the row is above B with a paired 95 % CI (the difference row − B on the same test episodes, seeds "
        "averaged) whose lower end is above 0; the difference and its CI in brackets.",
        "",
    ]
    for task in res.tasks:
        for metric in CURVE_METRICS:
            key = (task, metric)
            best, t = curves.best.get(key), curves.targets.get(key)
            title = f"{TASK_TITLES.get(task, task)}, `{metric}`"
            if best is None or not any(p.task == task and p.metric == metric for p in curves.points):
                lines += [f"{title}: " + ("no statistical baseline to compare with." if best is None else "not recorded by any run."), ""]
                continue
            b = curves.baselines[key][best]
            lines += [f"{title}: B = {best} ({b:.3f}); " + (f"T = {t[0]:.3f} ({t[1]})." if t else "no T (no row above B)."), ""]
            header = ["row", f"frames to B ({b:.3f})", "frames to T" + (f" ({t[0]:.3f})" if t else ""), "resolved from"]
            rows = [[lab, _reach_cell(curves.to_baseline.get((lab, task, metric))),
                     _reach_cell(curves.to_target.get((lab, task, metric))) if t else "—",
                     _resolved_cell(curves.resolved.get((lab, task, metric)))] for lab in curves.labels]
            lines += [md_table(header, rows), ""]
    return lines


def curve_table(curves: Curves) -> list[list[Any]]:
    """The points as `CURVE_COLUMNS` lines (``curves.csv``, the W&B table)."""
    out: list[list[Any]] = []
    tasks = list(dict.fromkeys(p.task for p in curves.points))
    keys = sorted({(p.label, p.task, p.frames) for p in curves.points},
                  key=lambda k: (curves.labels.index(k[0]), tasks.index(k[1]), k[2]))
    by = {(p.label, p.task, p.frames, p.metric): p for p in curves.points}
    for label, task, frames in keys:
        first = next(p for m in CURVE_METRICS if (p := by.get((label, task, frames, m))) is not None)
        line: list[Any] = [label, first.kind, task, frames, first.seeds]
        for m in CURVE_METRICS:
            p = by.get((label, task, frames, m))
            line += [p.mean if p else None, p.ci.low if p and p.ci else None, p.ci.high if p and p.ci else None]
        out.append(line)
    return out


def write_curves_csv(curves: Curves, path: Path) -> Path:
    """``curves.csv``: one line per row, task and probe budget (atomically)."""
    with atomic_path(path, what="learning curves") as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CURVE_COLUMNS)
        for line in curve_table(curves):
            w.writerow(["" if v is None else f"{v:.6g}" if isinstance(v, float) else v for v in line])
    return path


def plot_learning_curves(res: StudyResults, curves: Curves, out: Path) -> list[Path]:
    """One figure per task (`curve_filename`): acc3 and acc3_nontrivial against probe frames on a log
    axis, a line per objective and end_to_end with its 95 % CI band, the baselines as horizontal lines."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure
    from matplotlib.ticker import FixedLocator, NullLocator

    from embodied_aux.study.chart import BASELINE_STYLES, TASK_TITLES

    palette = colormaps["tab20"] if len(curves.labels) > 10 else colormaps["tab10"]
    colors = {lab: palette(i % palette.N) for i, lab in enumerate(lab for lab in curves.labels if lab != END_TO_END)}
    written = []
    n = len(res.seeds)
    for task in res.tasks:
        fig = Figure(figsize=(11.5, 4.4), dpi=120)
        axes = fig.subplots(1, len(CURVE_METRICS), squeeze=False)[0]
        for ax, metric in zip(axes, CURVE_METRICS):
            span: list[float] = []
            for lab in curves.labels:
                pts = curves.curve(lab, task, metric)
                if not pts:
                    continue
                xs, ys = [p.frames for p in pts], [p.mean for p in pts]
                e2e = lab == END_TO_END
                color = "black" if e2e else colors[lab]
                ax.plot(xs, ys, marker="o", markersize=3.5, linewidth=2.0 if e2e else 1.3, linestyle="--" if e2e else "-",
                        color=color, label=lab, zorder=3)
                band = [(p.frames, p.ci.low, p.ci.high) for p in pts if p.ci is not None]
                if band:
                    bx, lo, hi = zip(*band)
                    ax.fill_between(bx, lo, hi, color=color, alpha=0.12, linewidth=0, zorder=2)
                    span += [*lo, *hi]
                span += ys  # type: ignore[arg-type]
            for b, value in curves.baselines.get((task, metric), {}).items():
                ax.axhline(value, color="0.35", linestyle=BASELINE_STYLES.get(b, "--"), linewidth=1.0, zorder=1, label=b)
                span.append(value)
            ax.set_xscale("log")
            ax.xaxis.set_major_locator(FixedLocator(curves.budgets))
            ax.xaxis.set_minor_locator(NullLocator())
            ax.set_xticklabels([_frames(b) for b in curves.budgets], fontsize=8)
            if len(curves.budgets) > 1:
                lo_x, hi_x = curves.budgets[0], curves.budgets[-1]
                ax.set_xlim(lo_x / 1.25, hi_x * 1.25)
            if span:
                pad = max(0.01, 0.08 * (max(span) - min(span)))
                ax.set_ylim(max(0.0, min(span) - pad), min(1.0, max(span) + pad))
            ax.set_xlabel("probe frames per task and seed (log scale)", fontsize=8)
            ax.set_ylabel(metric, fontsize=8)
            ax.set_title(_METRIC_TITLES[metric], fontsize=9)
            if not any(p.task == task and p.metric == metric for p in curves.points):
                ax.text(0.5, 0.5, "not recorded by any run", transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.4")
            ax.tick_params(axis="y", labelsize=8)
            ax.grid(alpha=0.3)
        handles, names = axes[0].get_legend_handles_labels()
        fig.legend(handles, names, fontsize=7, loc="center left", bbox_to_anchor=(0.80, 0.5), frameon=False)
        fig.suptitle(f"{res.name}: {TASK_TITLES.get(task, task)}, learning curves over probe budgets, mean of {n} "
                     f"seed{'s' if n != 1 else ''}; band: 95 % CI over seeds and test houses; horizontal lines: baselines", fontsize=9)
        fig.tight_layout(rect=(0, 0, 0.80, 0.94))
        path = out / curve_filename(task)
        with atomic_path(path, what="learning-curve chart") as tmp:
            fig.savefig(tmp, format="png")
        written.append(path)
    return written


def wandb_curves(out: Path, res: StudyResults, curves: Curves | None) -> dict[str, Any]:
    """The curves for the W&B report run: ``study/curves`` (a table of every point, which W&B's line
    plots read) and ``study/learning_curves/TASK`` (the figures); empty without budgets."""
    import wandb

    if curves is None:
        return {}
    payload: dict[str, Any] = {"study/curves": wandb.Table(columns=CURVE_COLUMNS, data=curve_table(curves))}
    for task in res.tasks:
        path = out / curve_filename(task)
        if path.exists():
            payload[f"study/learning_curves/{task}"] = wandb.Image(
                str(path), caption=f"{task}: acc3 and acc3_nontrivial against probe frames, 95 % CI bands; lines: baselines")
    return payload


# ------------------------------------------------------------------------------------------------ planning


def with_budget_jobs(cfg: StudyConfig, jobs: list[Job], out: Path) -> list[Job]:
    """``jobs`` with the learning curves' probe jobs (``probe.budgets``) inserted after the job each
    one probes; the jobs already there are returned as they were (a running study that gains
    budgets only gains jobs).

    For every budget other than ``probe.max_frames`` (whose point is the main probe, run inside the
    ``fit`` run or the end-to-end job): a ``probe`` job per ``fit`` job, which freezes the checkpoint
    that run's main probe used and probes every task at that budget with the main probe's settings
    (read from the fit config, so ``fit_overrides`` apply) and runs only after the fit finished
    (`Job.after`); and an ``end_to_end`` job per seed at that budget (the main one's command with
    another ``--max_frames``). Only the seeds of ``probe.budget_seeds`` get them.
    """
    budgets = [b for b in cfg.probe.curve_budgets() if b != cfg.probe.max_frames]
    if not budgets:
        return jobs
    runs = out / "runs"
    seeds = cfg.seeds if cfg.probe.budget_seeds is None else [s for s in cfg.seeds if s in cfg.probe.budget_seeds]
    fits = {run_name(o.display_label(), seed): seed for seed in seeds for o in cfg.objectives}
    e2e = {run_name(END_TO_END, seed): seed for seed in seeds}
    planned: list[Job] = []
    for job in jobs:
        planned.append(job)
        if job.kind == "end_to_end" and job.name in e2e:
            planned += [_end_to_end_budget_job(cfg, job, e2e[job.name], b) for b in budgets]
        elif job.kind == "fit" and job.name in fits:
            planned += [_probe_job(cfg, job, fits[job.name], b, runs) for b in budgets]
    return planned


def _end_to_end_budget_job(cfg: StudyConfig, main: Job, seed: int, budget: int) -> Job:
    """The end-to-end job ``main`` at ``budget`` frames: its config with only ``max_frames`` and
    ``out`` changed, so the ceiling line is trained as the main end-to-end probe is."""
    name = budget_job_name(main.name, budget)
    run_dir = main.run_dir.parent / name
    config = {**main.config, "max_frames": budget, "out": str(run_dir / END_TO_END_PROBE.result_file)}
    return owned_job(END_TO_END_PROBE, cfg, name, run_dir, config, legacy=END_TO_END_PROBE.legacy_fingerprint(cfg, seed, budget),
                     tags={"row": END_TO_END, "seed": seed, "budget": budget, "source": main.name})


def _probe_job(cfg: StudyConfig, fit: Job, seed: int, budget: int, runs: Path) -> Job:
    """Frozen probes of ``fit``'s checkpoint on every task at ``budget`` frames, after ``fit``, with
    the settings of its main probe (its fit config, ``fit_overrides`` merged in)."""
    name = budget_job_name(fit.name, budget)
    run_dir = runs / name
    config = PROBE.config(cfg, fit.run_dir, fit.config, seed, budget, run_dir)
    return owned_job(PROBE, cfg, name, run_dir, config, after=(fit.name,), upstream=(fit.fingerprint,),
                     legacy=PROBE.legacy_fingerprint(config, fit.fingerprint),
                     tags={"row": fit.tags.get("row"), "seed": seed, "budget": budget, "source": fit.name})


# ------------------------------------------------------------------------------------------------ reading


def collect_curves(res: StudyResults, out: Path) -> None:
    """The learning curves' budget runs (the plan's jobs with a ``budget``) into
    `StudyResults.curve_rows`, seed by seed and budget by budget; the main rows get their budget,
    ``probe.max_frames``."""
    cfg = res.config
    res.main_frames = cfg.probe.max_frames
    for r in res.rows:
        if r.kind != "baseline":
            r.probe_frames = res.main_frames
    if not cfg.probe.budgets:
        return
    res.budgets = sorted({*cfg.probe.budgets, res.main_frames})
    by_name = {j.name: j for j in res.plan}
    objectives = {o.display_label(): o for o in res.objectives}
    order = {s: i for i, s in enumerate(res.seeds)}
    points = [j for j in res.plan if j.kind in ("probe", "end_to_end") and j.tag("budget") is not None]
    points.sort(key=lambda j: (order.get(j.tag("seed"), len(order)), int(j.tag("budget"))))  # stable: sources in plan order
    for job in points:
        seed, budget = int(job.tag("seed")), int(job.tag("budget"))
        scores = job.read(out) or []
        if not scores:
            res.note_missing(job.name, job.run_dir(out))
            continue
        obj = objectives.get(job.tag("row")) if job.kind == "probe" else None
        source = by_name.get(job.tag("source"))
        rec = source.read(out) if obj is not None and source is not None else None
        wall = job_wall(job.run_dir(out))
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
                acc1=s.acc1, wall_time_s=wall, run_dir=job.folder, **s.cells,
                episodes=study_path(s.episodes, out), probe_frames=budget))
