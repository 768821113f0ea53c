"""Turn a `StudyConfig` into jobs: one ``fit`` run per (objective, seed), end-to-end probes, baselines,
with ``probe.budgets`` the learning curves' probes at each budget (`with_budget_jobs`), and with an
``evaluate`` section the closed-loop evaluations of their probes (`embodied_aux.study.evaluations`).

Each job is an ``embodied-aux`` subcommand with its own directory under ``OUT/runs/``; the job knows
how to tell from its directory whether it already finished, which is what makes a study resumable.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from embodied_aux.artifacts import END_TO_END, STAT_BASELINES
from embodied_aux.study.config import StudyConfig
from embodied_aux.study.decode import add_decode_jobs, plan_decode_jobs
from embodied_aux.study.evaluations import add_evaluate_jobs, plan_evaluate_jobs
from embodied_aux.study.job import (
    BASELINES_RUN,
    RESULT_FILES,
    Job,
    JobKind,
    budget_job_name,
    config_hash,
    deep_merge,
    insert_after_sources,
    jobs_prefix,
    read_plan,
    run_name,
    runner_prefix,
    write_plan,
)

__all__ = ["BASELINES_RUN", "RESULT_FILES", "Job", "JobKind", "plan_jobs", "with_budget_jobs", "budget_job_name", "fit_config",
           "run_name", "runner_prefix", "jobs_prefix", "deep_merge", "config_hash", "insert_after_sources", "read_plan",
           "write_plan", "STAT_BASELINES"]


def _logger(cfg: StudyConfig, name: str, run_dir: Path, job_type: str) -> dict[str, Any]:
    return {
        "class_path": "lightning.pytorch.loggers.WandbLogger",
        "init_args": {"project": cfg.wandb.project, "group": cfg.group, "name": name, "save_dir": str(run_dir),
                      "job_type": job_type},
    }


def fit_config(cfg: StudyConfig, index: int, seed: int, run_dir: Path, data_root: Path) -> dict[str, Any]:
    """The ``embodied-aux fit`` config of objective ``index`` at ``seed``: the study's one-run unit."""
    obj = cfg.objectives[index]
    name = run_name(obj.display_label(), seed)
    trainer = deep_merge({"default_root_dir": str(run_dir), "max_epochs": -1, "accelerator": "cpu"}, cfg.trainer)
    trainer["logger"] = _logger(cfg, name, run_dir, "pretrain")
    run: dict[str, Any] = {
        "seed_everything": seed,
        "loss": obj.loss,
        "loss_args": dict(obj.loss_args),
        "model": {"backbone": cfg.backbone, "backbone_args": dict(cfg.backbone_args), "lr": cfg.pretrain.lr},
        "data": {"root": str(data_root), "tasks": list(obj.pretrain_tasks),
                 "max_frames_per_batch": cfg.data.max_frames_per_batch, "num_workers": cfg.data.num_workers},
        "budget": {"max_frames": obj.pretrain_frames if obj.pretrain_frames is not None else cfg.pretrain.max_frames},
        # One probe seed per run, equal to the run's seed: "best of three seeds" is then the best run.
        # No val pass after each probe: the study reports the test split only (its settings are
        # chosen on val by benchmarks/sweep_probe.py), and that pass cost as much as the test's.
        "probe": {"tasks": list(cfg.tasks), "seeds": [seed], "max_frames": cfg.probe.max_frames,
                  "max_frames_per_batch": cfg.probe.max_frames_per_batch, "lr": cfg.probe.lr, "val_split": None},
        "trainer": trainer,
    }
    return deep_merge(run, cfg.fit_overrides)


def _workers_arg(cfg: StudyConfig) -> list[str]:
    """The jobs' ``--data.num_workers`` when the study names a count (none: the job chooses as ``fit`` does)."""
    return [] if cfg.data.num_workers is None else [f"--data.num_workers={cfg.data.num_workers}"]


def _fingerprint(run: dict[str, Any]) -> str:
    """Hash of a run config without the parts that do not change its result (paths, logger)."""
    trimmed = copy.deepcopy(run)
    trainer = trimmed.get("trainer", {})
    for key in ("default_root_dir", "logger"):
        trainer.pop(key, None)
    if isinstance(trimmed.get("data"), dict):
        trimmed["data"].pop("root", None)
        trimmed["data"].pop("num_workers", None)
    if isinstance(trimmed.get("probe"), dict):
        trimmed["probe"].pop("val_split", None)  # an extra evaluation, not a different result
    return config_hash(trimmed)


def plan_jobs(cfg: StudyConfig, out: Path, data_root: Path, frames_root: Path | None = None) -> list[Job]:
    """All jobs of the study in run order: baselines, then seed by seed (so an interrupted study
    already has a complete picture for its first seeds), end-to-end before the objectives; each
    closed-loop evaluation right after the run it waits for. ``frames_root``: the frame dataset the
    evaluations rebuild their episodes from (default ``data_root``, which may be its feature cache)."""
    import yaml

    runs = out / "runs"
    fit_cmd, job_cmd = runner_prefix(cfg), jobs_prefix(cfg)
    tasks_arg = f"--tasks={json.dumps(list(cfg.tasks))}"
    jobs: list[Job] = []
    if any(b in STAT_BASELINES for b in cfg.baselines):
        run_dir = runs / BASELINES_RUN
        argv = ["baselines", f"--data.root={data_root}", tasks_arg, f"--out={run_dir / 'baselines.json'}"]
        jobs.append(Job(BASELINES_RUN, "baselines", run_dir, fit_cmd + argv, fingerprint=config_hash([cfg.tasks])))
    accelerator = str(cfg.trainer.get("accelerator", "cpu"))
    for seed in cfg.seeds:
        if END_TO_END in cfg.baselines:
            name = run_name(END_TO_END, seed)
            run_dir = runs / name
            argv = ["end-to-end", f"--data.root={data_root}", tasks_arg, f"--seed={seed}",
                    f"--max_frames={cfg.probe.max_frames}", f"--backbone={cfg.backbone}",
                    f"--backbone_args={json.dumps(cfg.backbone_args)}", f"--data.max_frames_per_batch={cfg.probe.max_frames_per_batch}",
                    f"--lr={cfg.probe.end_to_end_rate()}",
                    *_workers_arg(cfg), f"--accelerator={accelerator}", f"--out={run_dir / 'probe.json'}"]
            jobs.append(Job(name, "end_to_end", run_dir, job_cmd + argv,
                            fingerprint=config_hash([cfg.tasks, seed, cfg.probe.max_frames, cfg.probe.max_frames_per_batch, cfg.probe.end_to_end_rate(),
                                                     cfg.backbone, cfg.backbone_args,
                                                     cfg.data.max_frames_per_batch])))
        for i, obj in enumerate(cfg.objectives):
            name = run_name(obj.display_label(), seed)
            run_dir = runs / name
            run = fit_config(cfg, i, seed, run_dir, data_root)
            text = yaml.safe_dump(run, sort_keys=False)
            jobs.append(Job(name, "fit", run_dir, fit_cmd + ["fit", f"--config={run_dir / 'run.yaml'}"],
                            files={"run.yaml": text}, fingerprint=_fingerprint(run)))
    jobs = with_budget_jobs(cfg, jobs, out)
    jobs = add_evaluate_jobs(jobs, plan_evaluate_jobs(cfg, out, frames_root or data_root, jobs))
    return add_decode_jobs(jobs, plan_decode_jobs(cfg, out, data_root, jobs))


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
    import yaml

    runs = out / "runs"
    seeds = cfg.seeds if cfg.probe.budget_seeds is None else [s for s in cfg.seeds if s in cfg.probe.budget_seeds]
    fits = {run_name(o.display_label(), seed): seed for seed in seeds for o in cfg.objectives}
    e2e = {run_name(END_TO_END, seed): seed for seed in seeds}
    planned: list[Job] = []
    for job in jobs:
        planned.append(job)
        if job.kind == "end_to_end" and job.name in e2e:
            planned += [_end_to_end_budget_job(job, b) for b in budgets]
        elif job.kind == "fit" and job.name in fits:
            run = yaml.safe_load(job.files["run.yaml"])
            planned += [_probe_job(cfg, job, fits[job.name], b, run, runs) for b in budgets]
    return planned


def _end_to_end_budget_job(main: Job, budget: int) -> Job:
    """The end-to-end job ``main`` at ``budget`` frames: its command with only ``--max_frames`` and
    ``--out`` changed, so the ceiling line is trained as the main end-to-end probe is."""
    name = budget_job_name(main.name, budget)
    run_dir = main.run_dir.parent / name
    swap = {"--max_frames=": f"--max_frames={budget}", "--out=": f"--out={run_dir / 'probe.json'}"}
    command = [next((v for k, v in swap.items() if arg.startswith(k)), arg) for arg in main.command]
    for key in swap:
        if sum(arg.startswith(key) for arg in main.command) != 1:
            raise RuntimeError(f"{main.name}: expected one {key}... in its command, got {main.command}")
    return Job(name, "end_to_end", run_dir, command, fingerprint=config_hash([main.fingerprint, {"max_frames": budget}]))


def _probe_job(cfg: StudyConfig, fit: Job, seed: int, budget: int, run: dict[str, Any], runs: Path) -> Job:
    """Frozen probes of ``fit``'s checkpoint on every task at ``budget`` frames, after ``fit``, with
    the settings of its main probe (``run``: the fit config, ``fit_overrides`` merged in)."""
    probe = dict(run.get("probe") or {})
    name = budget_job_name(fit.name, budget)
    run_dir = runs / name
    settings = {"tasks": list(probe.get("tasks", cfg.tasks)), "seed": seed, "max_frames": budget,
                "lr": float(probe.get("lr", cfg.probe.lr)),
                "max_frames_per_batch": int(probe.get("max_frames_per_batch", cfg.probe.max_frames_per_batch)),
                "k": int(probe.get("k", 3)), "eval_split": str(probe.get("eval_split", "test"))}
    root = probe.get("data_root") or run["data"]["root"]
    accelerator = str(cfg.trainer.get("accelerator", "cpu"))
    argv = ["probe", f"--fit_run={fit.run_dir}", f"--data.root={root}", f"--tasks={json.dumps(settings['tasks'])}",
            f"--seed={seed}", f"--max_frames={budget}", f"--lr={settings['lr']}",
            f"--data.max_frames_per_batch={settings['max_frames_per_batch']}", f"--k={settings['k']}",
            f"--eval_split={settings['eval_split']}", f"--data.num_workers={int(probe.get('num_workers', 0))}",
            f"--accelerator={accelerator}", f"--out={run_dir / 'probe.json'}"]
    return Job(name, "probe", run_dir, jobs_prefix(cfg) + argv, after=[fit.name],
               fingerprint=config_hash([fit.fingerprint, settings]))
