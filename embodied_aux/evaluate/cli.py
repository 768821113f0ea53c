"""``embodied-aux evaluate``: roll a probed policy (or a reference policy) out in the embedded world.

It ends by saying success and SPL with their 95 % CIs and the folder of each evaluation, and warns
in one line when the split holds fewer episodes than ``--episodes`` asked for.

A study's closed-loop jobs are this command (`embodied_aux.study.kinds`): ``evaluate
--config=evaluate.yaml`` whose ``source`` names what a run recorded (``RUN/run.json`` or an
end-to-end ``probe.json``) and ``probe_seed`` which of its probes, so the study plans the job
before the probe's checkpoint exists (`embodied_aux.probe.recorded.probe_checkpoint`).
"""
from __future__ import annotations

import sys
from typing import Sequence

from embodied_aux.options import (OptionParser, add_accelerator, add_config_file, add_progress, add_settings_arguments, add_tasks,
                                  add_wandb, settings_from, tasks_from, torch_device)

__all__ = ["evaluate_main", "evaluate_parser"]


def evaluate_parser() -> OptionParser:
    from embodied_aux.artifacts import PROBE_TASKS
    from embodied_aux.evaluate.settings import EvaluateSettings

    p = OptionParser(prog="embodied-aux evaluate",
                     description="Closed-loop evaluation: run a probe's policy (frozen representation + its trained goal "
                     "encoder, fusion and readout) in the embedded simulator on a split's episodes; success, SPL, steps, "
                     "collisions with 95% CIs over episodes. Writes evaluate.json and evaluate.md.")
    p.add_argument("--ckpt_path", type=str | None, default=None, help="probe checkpoint (a probe run's checkpoints/last.ckpt)")
    p.add_argument("--source", type=str | None, default=None,
                   help="instead of --ckpt_path: what a finished run recorded (a fit run's run.json or a probe's probe.json); "
                        "evaluates the final weights of its probe of --tasks (one task) and --probe_seed")
    p.add_argument("--probe_seed", type=int, default=0, help="with --source: the seed of the probe evaluated")
    p.add_argument("--data.root", type=str, required=True, help="dataset folder made by make-data (its dataset.json's settings)")
    add_tasks(p, PROBE_TASKS, None, help="default: the probe checkpoint's task; a reference policy may run several")
    add_settings_arguments(p, EvaluateSettings)
    add_accelerator(p, help="the probe policy's forward pass")
    p.add_argument("--out", type=str | None, default=None,
                   help="output folder (default: PROBE_RUN/evaluate/SPLIT-MODE, or runs/evaluate/TASK-POLICY-SPLIT); "
                        "with several tasks, OUT/TASK")
    add_wandb(p)
    add_progress(p, help="show a progress bar of the episodes")
    return add_config_file(p)  # a study's closed-loop jobs: --config=RUN_DIR/evaluate.yaml


def evaluate_main(argv: Sequence[str]) -> int:
    """``embodied-aux evaluate (--ckpt_path=CKPT | --source=RUN/run.json --probe_seed=S | --policy=P) --data.root=DIR
    [--tasks=...] [--out=DIR]``."""
    from pathlib import Path

    from embodied_aux.artifacts import PROBE_TASKS
    from embodied_aux.errors import OptionError
    from embodied_aux.evaluate.settings import EvaluateSettings, WandbTarget

    a = evaluate_parser().parse_args(list(argv))
    settings = settings_from(EvaluateSettings, a)
    tasks = tasks_from(a.tasks, PROBE_TASKS) or [None]
    if settings.policy == "probe" and len(tasks) > 1:
        raise OptionError(f"--tasks: a probe checkpoint is one task's policy; give one task (or none), got {', '.join(tasks)}")
    if settings.policy == "probe" and a.ckpt_path is None and a.source is None:  # before torch is imported
        raise OptionError("--ckpt_path: the probe policy needs a probe checkpoint (a probe run's checkpoints/last.ckpt), "
                          "or --source (what a finished run recorded)")
    ckpt_path = a.ckpt_path
    if a.source is not None:
        if ckpt_path is not None or settings.policy != "probe":
            raise OptionError("--source: names the probe to evaluate, so only with --policy=probe and without --ckpt_path")
        if tasks[0] is None:
            raise OptionError("--tasks: --source records a probe per task; name the one to evaluate")
        from embodied_aux.probe.recorded import probe_checkpoint

        ckpt_path = probe_checkpoint(a.source, tasks[0], a.probe_seed)
    from embodied_aux.evaluate.result import markdown_table
    from embodied_aux.evaluate.run import run_evaluate

    results = []
    for task in tasks:
        out = a.out if a.out is None or len(tasks) == 1 else str(Path(a.out) / str(task))
        results.append(run_evaluate(a.data.root, ckpt_path, task, settings, out_dir=out, device=torch_device(a.accelerator),
                                    progress=a.progress, wandb=WandbTarget(a.wandb.mode, a.wandb.project, a.wandb.group, a.wandb.name)))
    print(markdown_table(results), end="")
    print(f"embodied-aux evaluate: {settings.policy} policy on {settings.split} episodes (95 % CIs over episodes):")
    for res in results:
        s = res.summary
        print(f"  {res.task}: success {s['success'].mean:.3f} [{s['success'].low:.3f}, {s['success'].high:.3f}], "
              f"SPL {s['spl'].mean:.3f} [{s['spl'].low:.3f}, {s['spl'].high:.3f}] over {len(res.episodes):,} episodes "
              f"in {res.wall_time_s:.0f} s")
        print(f"    folder: {res.out_dir} (evaluate.json, evaluate.md)")
        if res.wandb_line:
            print(f"    {res.wandb_line}")
    short = [r for r in results if settings.episodes is not None and len(r.episodes) < settings.episodes]
    for res in short:
        print(f"embodied-aux evaluate: warning: --episodes={settings.episodes:,} asked for, but the {res.split} split holds "
              f"{len(res.episodes):,} {res.task} episodes; evaluated those", file=sys.stderr)
    return 0
