"""Collect a study folder's finished runs into `StudyResults`: rows per run and task, what is missing.

Everything is read from the study folder alone, so a report works on a half-finished or copied
study: the config from ``study.yaml``, and every job's name, folder and result file from the plan
(``jobs.json``; `embodied_aux.study.plan.saved_plan` plans a folder written before it existed),
each result read by the owner of its kind (`embodied_aux.study.kinds`).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from embodied_aux.artifacts import END_TO_END
from embodied_aux.study.features import FEATURES
from embodied_aux.study.jobfile import job_wall
from embodied_aux.study.plan import saved_plan
from embodied_aux.study.resultset import Aggregate, StudyResults, study_path
from embodied_aux.study.results import ResultRow

__all__ = ["Aggregate", "StudyResults", "collect"]


def collect(out: Path) -> StudyResults:
    """Read every finished run of the study in ``out`` (its ``study.yaml`` and its plan)."""
    out = Path(out)
    cfg, plan = saved_plan(out)
    res = StudyResults(name=cfg.name, tasks=list(cfg.tasks), seeds=list(cfg.seeds), objectives=list(cfg.objectives), root=out,
                       equivalence_margin=cfg.equivalence_margin, config=cfg, plan=plan)
    objectives = {o.display_label(): o for o in cfg.objectives}

    def note(job: Any) -> None:
        res.note_missing(job.name, job.run_dir(out))

    for job in plan:
        if job.kind == "baselines":
            scores = job.read(out) or {}
            if not scores:
                note(job)
            for name in cfg.baselines:
                for s in scores.get(name, []):
                    if s.task in res.tasks:
                        res.rows.append(ResultRow("baseline", name, "", "", "explore", None, None, s.task, s.acc3, s.acc1,
                                                  None, None, None, None, job.folder, **s.cells, episodes=study_path(s.episodes, out)))
        elif job.kind == "end_to_end" and job.tag("budget") is None:
            seed = int(job.tag("seed"))
            scores_e = job.read(out) or []
            if not scores_e:
                note(job)
            wall = job_wall(job.run_dir(out))
            for s in scores_e:
                if s.task in res.tasks:
                    res.rows.append(ResultRow("end_to_end", END_TO_END, "", "", "", seed,
                                              s.seed if s.seed is not None else seed, s.task, s.acc3, s.acc1,
                                              None, None, None, wall, job.folder, **s.cells, episodes=study_path(s.episodes, out)))
        elif job.kind == "fit" and job.tag("row") in objectives:
            obj, seed = objectives[job.tag("row")], int(job.tag("seed"))
            rec = job.read(out)
            if rec is None or rec.status != "finished":
                note(job)
                continue
            label = obj.display_label()
            if rec.action_metric:
                res.action_labels.add(label)
            for s in rec.scores:
                if s.task not in res.tasks:
                    continue
                res.rows.append(ResultRow(
                    "objective", label, obj.loss, json.dumps(obj.loss_args, sort_keys=True), "+".join(obj.pretrain_tasks),
                    seed, s.seed if s.seed is not None else seed, s.task, s.acc3, s.acc1, rec.pretrain_action_acc,
                    rec.pretrain_val_loss, rec.frames, rec.wall_time_s if rec.wall_time_s is not None else job_wall(job.run_dir(out)),
                    job.folder, **s.cells, episodes=study_path(s.episodes, out)))
    for feature in FEATURES:  # learning curves, closed loop, decoding: their rows and results
        feature.collect(res, out)
    return res
