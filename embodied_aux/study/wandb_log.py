"""Log a study's summary table, rows and chart to W&B as one short ``report`` run."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from embodied_aux.study.resultset import StudyResults
from embodied_aux.study.tables import summary_table
from embodied_aux.wandb_mode import choose_wandb_mode, init_run, resolve_wandb_mode

__all__ = ["log_to_wandb", "resolve_wandb_mode"]  # resolve_wandb_mode: re-exported from embodied_aux.wandb_mode


def log_to_wandb(out: Path, res: StudyResults, project: str, group: str, mode: str | None = None,
                 chart_name: str = "figure2.png") -> str | None:
    """Log the summary table, all rows and the chart (and the learning curves: a table of their
    points and a figure per task) as one short ``report`` run in the study's group.

    Returns the run's local directory (None when W&B is disabled).
    """
    import wandb

    mode = choose_wandb_mode(mode, out)
    if mode == "disabled":
        return None
    (out / "wandb").mkdir(parents=True, exist_ok=True)
    run = init_run(dict(project=project, group=group, name=f"{group}-report", job_type="report", dir=str(out),
                        config={"study": res.name, "seeds": res.seeds, "tasks": res.tasks}, reinit="create_new"), mode, out)
    try:
        header, rows = summary_table(res)
        payload: dict[str, Any] = {"study/summary": wandb.Table(columns=header, data=rows)}
        columns = res.csv_columns()
        payload["study/results"] = wandb.Table(columns=columns, data=[[getattr(r, c) for c in columns] for r in res.rows + res.curve_rows])
        chart = out / chart_name
        if chart.exists():
            payload["study/figure2"] = wandb.Image(str(chart), caption="3-step accuracy, mean of seeds, 95 % CI over seeds and test houses; lines: baselines")
        from embodied_aux.study.curves import learning_curves, wandb_curves

        payload.update(wandb_curves(out, res, learning_curves(res)))  # learning curves, with probe.budgets
        run.log(payload)
        return str(run.dir)
    finally:
        run.finish()
