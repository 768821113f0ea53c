"""The Figure-2-style chart of a study: downstream 3-step accuracy per row, one panel per task.

Readable at the accuracies a study produces (rows within a few points of each other): each task's
panel has its own y-axis spanning its data (bars start at the panel's floor, not at 0), the
statistical baselines are horizontal reference lines instead of bars, bars are the mean over
probe seeds with whiskers for its 95 % two-level bootstrap CI over seeds and test houses (`StudyResults.interval`;
min..max over seeds where a row has no per-episode scores), and dots are the seeds.
"""
from __future__ import annotations

from pathlib import Path

from embodied_aux.artifacts import PROBE_TASKS, STAT_BASELINES
from embodied_aux.study.resultset import StudyResults

__all__ = ["BASELINE_STYLES", "TASK_TITLES", "plot_figure2"]

#: Titles of the probe tasks (`PROBE_TASKS`), in the paper's spelling.
TASK_TITLES = dict(zip(PROBE_TASKS, ("ObjectNav", "LeaveAndReturn"), strict=True))
#: Line style of each statistical baseline's level (`STAT_BASELINES`), here and in the learning curves.
BASELINE_STYLES = dict(zip(STAT_BASELINES, (":", "-.", "--"), strict=True))


def plot_figure2(res: StudyResults, path: Path) -> Path:
    """Bars (mean of seeds, whisker 95 % CI, dots per seed) for objectives and end-to-end, baselines
    as reference lines, one panel per task; every row and task appears."""
    from matplotlib.figure import Figure

    bars = [lab for lab in res.labels() if res.kind_of(lab) != "baseline"]
    lines = [lab for lab in res.labels() if res.kind_of(lab) == "baseline"]
    tasks = res.tasks
    colors = ["#3b75af", "#ef8636", "#519e3e", "#c53a32"]
    fig = Figure(figsize=(max(7.0, 0.45 * len(bars) + 4.5), 2.9 * max(1, len(tasks)) + 1.0), dpi=120)
    axes = fig.subplots(max(1, len(tasks)), 1, squeeze=False)[:, 0]
    n = len(res.seeds)
    for ti, (ax, task) in enumerate(zip(axes, tasks)):
        xs, means, lo, hi, dots_x, dots_y, span = [], [], [], [], [], [], []
        for li, label in enumerate(bars):
            agg = res.acc3(label, task)
            if agg is None:
                continue
            ci = res.interval(label, task)
            low, high = (ci.low, ci.high) if ci is not None else (agg.worst, agg.best)
            xs.append(li)
            means.append(agg.mean)
            lo.append(max(0.0, agg.mean - low))
            hi.append(max(0.0, high - agg.mean))
            dots_x += [li] * len(agg.values)
            dots_y += agg.values
            span += [low, high, *agg.values]
        base_vals = []
        for label in lines:
            agg = res.acc3(label, task)
            if agg is not None:
                base_vals.append((label, agg.mean))
                span.append(agg.mean)
        if not span:
            ax.set_title(f"{TASK_TITLES.get(task, task)}: no results", fontsize=9)
            continue
        pad = max(0.01, 0.08 * (max(span) - min(span)))
        floor, top = max(0.0, min(span) - pad), min(1.0, max(span) + pad)
        color = colors[ti % len(colors)]
        for x, label in zip(xs, (bars[x] for x in xs)):  # end-to-end (and any non-objective row) shaded
            if res.kind_of(label) != "objective":
                ax.axvspan(x - 0.5, x + 0.5, color="0.93", zorder=0)
        ax.bar(xs, [m - floor for m in means], bottom=floor, width=0.7, color=color, zorder=2)
        ax.errorbar(xs, means, yerr=[lo, hi], fmt="none", ecolor="black", elinewidth=0.9, capsize=2.5, zorder=3)
        ax.scatter(dots_x, dots_y, s=8, color="black", zorder=4, linewidths=0)
        for label, value in base_vals:
            ax.axhline(value, color="0.25", linestyle=BASELINE_STYLES.get(label, "--"), linewidth=1.0, zorder=1,
                       label=f"{label} {value:.3f}")
        ax.set_ylim(floor, top)
        ax.set_xlim(-0.6, len(bars) - 0.4)
        ax.set_xticks(range(len(bars)))
        ax.set_xticklabels(bars if ti == len(tasks) - 1 else [], rotation=55, ha="right", fontsize=8)
        ax.set_ylabel("3-step accuracy", fontsize=8)
        ax.set_title(f"{TASK_TITLES.get(task, task)}", fontsize=9)
        if base_vals:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="baselines", title_fontsize=7)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{res.name}: downstream 3-step accuracy, mean of {n} seed{'s' if n != 1 else ''}\n"
                 "whisker: 95 % CI over seeds and test houses; dots: seeds; lines: statistical baselines", fontsize=9)
    fig.tight_layout()
    from embodied_aux.atomic import atomic_path

    with atomic_path(path, what="chart") as tmp:
        fig.savefig(tmp, format="png")
    return path
