"""The Figure-2-style chart of a study: downstream 3-step accuracy per row and task."""
from __future__ import annotations

from pathlib import Path

from embodied_aux.study.collect import StudyResults

__all__ = ["TASK_TITLES", "plot_figure2"]

TASK_TITLES = {"objectnav": "ObjectNav", "leave_and_return": "LeaveAndReturn"}



def plot_figure2(res: StudyResults, path: Path) -> Path:
    """Grouped bars of 3-step accuracy, one group per row and one bar per task: bar = best seed,
    whisker = min..max over seeds, dots = each seed (as the reference study's Figure 2, plus spread)."""
    from matplotlib.figure import Figure

    labels = res.labels()
    tasks = res.tasks
    width = 0.8 / max(1, len(tasks))
    colors = ["#3b75af", "#ef8636", "#519e3e", "#c53a32"]
    fig = Figure(figsize=(max(6.0, 0.55 * len(labels) + 2.5), 4.2), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    for ti, task in enumerate(tasks):
        xs, best, lo, hi, dots_x, dots_y = [], [], [], [], [], []
        for li, label in enumerate(labels):
            agg = res.acc3(label, task)
            if agg is None:
                continue
            x = li - 0.4 + width * (ti + 0.5)
            xs.append(x)
            best.append(agg.best)
            lo.append(agg.best - agg.worst)
            hi.append(0.0)
            dots_x += [x] * len(agg.values)
            dots_y += agg.values
        ax.bar(xs, best, width=width * 0.95, color=colors[ti % len(colors)], label=TASK_TITLES.get(task, task))
        if any(v > 0 for v in lo):
            ax.errorbar(xs, best, yerr=[lo, hi], fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
        ax.scatter(dots_x, dots_y, s=7, color="black", zorder=3, linewidths=0)
    for li, label in enumerate(labels):  # shade baselines / end-to-end so the objectives stand out
        if res.kind_of(label) != "objective":
            ax.axvspan(li - 0.5, li + 0.5, color="0.93", zorder=0)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=55, ha="right", fontsize=8)
    ax.set_xlim(-0.6, len(labels) - 0.4)
    ax.set_ylabel("3-step accuracy (best of seeds)")
    ax.set_ylim(0, 1)
    n = len(res.seeds)
    ax.set_title(f"{res.name}: downstream 3-step accuracy, best of {n} seed{'s' if n != 1 else ''} (whisker: range)", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
