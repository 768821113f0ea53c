"""Turn a `StudyConfig` into jobs: one ``fit`` run per (objective, seed), end-to-end probes, baselines,
with ``probe.budgets`` the learning curves' probes at each budget (`with_budget_jobs`), and with an
``evaluate`` section the closed-loop evaluations of their probes (`embodied_aux.study.evaluations`).

Each job is an ``embodied-aux`` subcommand with its own directory under ``OUT/runs/`` and its own
config file there, built by the owner of its kind (`embodied_aux.study.kinds`); the job knows how
to tell from its directory whether it already finished, which is what makes a study resumable.
`saved_plan` is the plan a reader takes a study folder's jobs from: ``jobs.json``, or, for a
folder planned before it was written, the plan of its ``study.yaml``, written there.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from embodied_aux.artifacts import END_TO_END, STAT_BASELINES
from embodied_aux.study.config import StudyConfig, load_saved_config
from embodied_aux.study.curves import with_budget_jobs
from embodied_aux.study.features import FEATURES
from embodied_aux.study.job import (
    BASELINES_RUN,
    RESULT_FILES,
    Job,
    JobKind,
    PlannedJob,
    budget_job_name,
    config_hash,
    deep_merge,
    insert_after_sources,
    owned_job,
    planned,
    read_plan,
    run_name,
    runner_prefix,
    write_plan,
)
from embodied_aux.study.kinds import BASELINES, END_TO_END_PROBE, FIT

__all__ = ["BASELINES_RUN", "RESULT_FILES", "Job", "JobKind", "plan_jobs", "with_budget_jobs", "budget_job_name", "fit_config",
           "run_name", "runner_prefix", "deep_merge", "config_hash", "insert_after_sources", "read_plan",
           "saved_plan", "write_plan", "STAT_BASELINES"]


def fit_config(cfg: StudyConfig, index: int, seed: int, run_dir: Path, data_root: Path) -> dict[str, Any]:
    """The ``embodied-aux fit`` config of objective ``index`` at ``seed``: the study's one-run unit."""
    return FIT.config(cfg, index, seed, run_dir, data_root)


def plan_jobs(cfg: StudyConfig, out: Path, data_root: Path, frames_root: Path | None = None) -> list[Job]:
    """All jobs of the study in run order: baselines, then seed by seed (so an interrupted study
    already has a complete picture for its first seeds), end-to-end before the objectives; each
    closed-loop evaluation right after the run it waits for. ``frames_root``: the frame dataset the
    evaluations rebuild their episodes from (default ``data_root``, which may be its feature cache)."""
    runs = out / "runs"
    jobs: list[Job] = []
    if any(b in STAT_BASELINES for b in cfg.baselines):
        run_dir = runs / BASELINES_RUN
        jobs.append(owned_job(BASELINES, cfg, BASELINES_RUN, run_dir, BASELINES.config(cfg, run_dir, data_root),
                              legacy=BASELINES.legacy_fingerprint(cfg)))
    for seed in cfg.seeds:
        if END_TO_END in cfg.baselines:
            name = run_name(END_TO_END, seed)
            run_dir = runs / name
            jobs.append(owned_job(END_TO_END_PROBE, cfg, name, run_dir, END_TO_END_PROBE.config(cfg, seed, run_dir, data_root),
                                  legacy=END_TO_END_PROBE.legacy_fingerprint(cfg, seed), tags={"row": END_TO_END, "seed": seed}))
        for i, obj in enumerate(cfg.objectives):
            name = run_name(obj.display_label(), seed)
            run_dir = runs / name
            jobs.append(owned_job(FIT, cfg, name, run_dir, FIT.config(cfg, i, seed, run_dir, data_root),
                                  tags={"row": obj.display_label(), "seed": seed}))
    for feature in FEATURES:  # learning curves, closed loop, decoding: each adds its jobs
        jobs = feature.plan(cfg, out, jobs, data_root, frames_root or data_root)
    return jobs


def saved_plan(out: Path) -> tuple[StudyConfig, list[PlannedJob]]:
    """The config of the study in ``out`` (its ``study.yaml``) and its plan: ``jobs.json``, or, where
    that is missing, older or planned from another ``study.yaml`` (a study folder written before the
    plan was a file), the plan of that config, written to ``jobs.json`` (kept in memory when the
    folder is read-only) and read like any other."""
    out = Path(out)
    cfg, data_root, frames_root = load_saved_config(out)
    jobs = read_plan(out)
    if jobs is not None:
        return cfg, jobs
    fresh = plan_jobs(cfg, out, data_root, frames_root=frames_root)
    try:
        write_plan(out, fresh)
    except OSError:
        pass
    return cfg, planned(fresh, out)
