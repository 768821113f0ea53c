"""Build a study's report: ``results.csv``, the Figure-2-style chart and ``report.md`` (and the W&B summary).

The parts live by concern: `~embodied_aux.study.reference` (the reference study's numbers),
`~embodied_aux.study.collect` (reading runs), `~embodied_aux.study.tables`,
`~embodied_aux.study.findings`, `~embodied_aux.study.chart` and `~embodied_aux.study.wandb_log`.
This module puts them together and re-exports the names callers use.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from embodied_aux.study.chart import plot_figure2
from embodied_aux.study.collect import Aggregate, StudyResults, collect
from embodied_aux.study.curves import curves_section, learning_curves, plot_learning_curves, write_curves_csv
from embodied_aux.study.findings import controls, findings
from embodied_aux.study.reference import REFERENCE, REFERENCE_LABEL, TABLE1_OBJECTIVES, load_reference
from embodied_aux.study.results import write_csv
from embodied_aux.study.tables import md_summary, md_table, table1, table2
from embodied_aux.study.wandb_log import log_to_wandb, resolve_wandb_mode

__all__ = ["REFERENCE", "REFERENCE_LABEL", "StudyResults", "Aggregate", "collect", "build_report", "log_to_wandb",
           "resolve_wandb_mode", "TABLE1_OBJECTIVES", "load_reference"]



def build_report(out: Path, ref: dict[str, Any] | None = None, chart_name: str = "figure2.png") -> StudyResults:
    """Write ``results.csv``, the chart and ``report.md`` into ``out`` from its finished runs (and,
    with ``probe.budgets``, ``curves.csv`` and a learning-curve figure per task)."""
    ref = ref or REFERENCE
    res = collect(out)
    write_csv(res.rows + res.curve_rows, out / "results.csv", res.csv_columns())
    chart = out / chart_name
    if res.rows:
        plot_figure2(res, chart)
    curves = learning_curves(res)  # None without probe.budgets
    if curves is not None:
        write_curves_csv(curves, out / "curves.csv")
        plot_learning_curves(res, curves, out)
    n = len(res.seeds)
    done = len({r.run_dir for r in res.rows})
    ctl = controls(res)
    lines = [
        f"# Study `{res.name}`",
        "",
        f"Seeds: {', '.join(map(str, res.seeds))}; probe tasks: {', '.join(res.tasks)}; "
        f"{done} finished runs/baselines. Raw numbers: [`results.csv`](results.csv) (one row per run and task).",
        "",
        f"The **{REFERENCE_LABEL}** column holds the published numbers of {ref.get('source', 'the reference study')} "
        "They are theirs, not ours: different houses, renderer, backbone and budgets.",
        "",
        "## Figure 2: downstream 3-step accuracy",
        "",
        f"One panel per task, its y-axis spanning the data. Bar: mean of {n} seed{'s' if n != 1 else ''}; whisker: its 95 % "
        "bootstrap CI over test episodes (episodes resampled jointly for all seeds; min..max over seeds for rows without "
        "per-episode scores); dots: each seed. Lines: the statistical baselines. Grey background: the end-to-end upper bound. "
        "The table gives best of seeds (as the reference study reports), mean with its CI, and `acc3_nontrivial` (acc3 on "
        "steps whose target is not the training split's modal plan) with its CI; `results.csv` holds every accuracy, "
        "its CI and the breakdown by plan class per run, task and seed.",
        "",
        f"![Figure 2]({chart_name})" if res.rows else "_No finished runs yet._",
        "",
        md_summary(res) if res.rows else "",
        "",
        *curves_section(res, curves),
        "## Table 1: pretraining single-step action accuracy",
        "",
        "Accuracy of the objective's own single-step action prediction on held-out pretraining (explore) trajectories.",
        "",
        table1(res, ref),
        "",
        "## Table 2: loss variants against their originals (downstream 3-step accuracy, best of seeds)",
        "",
        table2(res, ref),
        "",
        "## Controls: does the study resolve anything?",
        "",
        "Before its findings mean anything, a study must separate its controls: the end-to-end ceiling and imitation "
        "(explore) each from the best statistical baseline, and imitation on exploration from imitation on random walks. "
        "Paired bootstrap over test episodes as below, on acc3 and on `acc3_nontrivial`; `unresolved` means the budgets "
        "or test sets are too small to tell.",
        "",
        md_table(["comparison", "task", "metric", "verdict: difference [95 % CI]"], [list(r) for r in ctl])
        if ctl else "_No control rows finished yet._",
        "",
        "## The reference study's findings, checked mechanically",
        "",
        "Each verdict is decided by a difference of 3-step accuracy on the same test episodes (paired bootstrap over "
        "episodes, 95 %, seeds averaged): `agrees` / `disagrees` when its CI excludes 0 on the side the finding "
        "predicts / the other side, `unresolved` when it contains 0. The evidence gives each deciding difference "
        "`value [low, high]`.",
        "",
        md_table(["finding (reference study)", "ours", "evidence"], [[a, b, c] for a, b, c in findings(res, ref)]),
        "",
    ]
    if res.incomplete:
        lines += ["## Runs without results", "",
                  md_table(["run", "status", "log"], [[a, b, f"`{Path(c).relative_to(out) if Path(c).is_relative_to(out) else c}`"]
                                                       for a, b, c in res.incomplete]), ""]
    text = "\n".join(lines).rstrip() + "\n"
    tmp = out / "report.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "report.md")
    return res
