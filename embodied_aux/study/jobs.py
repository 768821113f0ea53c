"""The study's jobs beside ``fit``, as functions the demo calls in-process and the study runs as subprocesses.

``python -m embodied_aux.study.jobs end-to-end --data.root=DIR --tasks='["objectnav"]' --seed=0 --out=probe.json``
trains the probe from random weights (all modules: the reference study's upper bound) on each task
and writes a `ProbeSummary`; the statistical baselines are ``embodied-aux baselines`` (a
`BaselineResult`). Options are spelt as every other subcommand spells them (``--data.root``). The
JSON file is written atomically at the end, which is what tells the study the job finished.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

from embodied_aux.artifacts import ProbeSummary
from embodied_aux.errors import UserError
from embodied_aux.probe.defaults import DEFAULT_LR, DEFAULT_MAX_FRAMES_PER_BATCH

__all__ = ["end_to_end", "end_to_end_parser", "main"]


def end_to_end(data_root: str, tasks: Sequence[str], seed: int, max_frames: int, out: str | Path | None = None,
               backbone: str | None = None, backbone_args: dict[str, Any] | None = None,
               max_frames_per_batch: int = DEFAULT_MAX_FRAMES_PER_BATCH, num_workers: int = 0, accelerator: str = "auto",
               lr: float = DEFAULT_LR, probe_dir: str | Path | None = None) -> ProbeSummary:
    """End-to-end probe on every task at one seed, each in ``probe_dir/TASK-seedS`` (default: beside
    ``out``); the `ProbeSummary` is written to ``out`` when given."""
    from embodied_aux.probe.run import run_probe

    base = Path(probe_dir) if probe_dir is not None else Path(out).parent if out is not None else Path("end_to_end")
    results = []
    for task in tasks:
        res = run_probe(None, data_root, task, seed=seed, max_frames=max_frames, end_to_end=True,
                        out_dir=base / f"{task}-seed{seed}", backbone=backbone, backbone_args=backbone_args,
                        max_frames_per_batch=max_frames_per_batch, num_workers=num_workers, accelerator=accelerator, lr=lr)
        print(f"end_to_end {task} seed {seed}: acc3 {res.acc3} acc1 {res.acc1}", flush=True)
        results.append(res)
    summary = ProbeSummary(results, data_root=str(data_root), max_frames=max_frames, lr=lr, seeds=[seed],
                           wall_time_s=round(sum(r.wall_time_s for r in results), 3))
    if out is not None:
        summary.to_json(out)
    return summary


def end_to_end_parser() -> Any:
    from jsonargparse import ArgumentParser

    p = ArgumentParser(prog="embodied_aux.study.jobs end-to-end", exit_on_error=False, allow_abbrev=False,
                       description="End-to-end probes (all modules from random weights) on each task at one seed.")
    p.add_argument("--data.root", type=str, required=True)
    p.add_argument("--data.max_frames_per_batch", type=int, default=DEFAULT_MAX_FRAMES_PER_BATCH)
    p.add_argument("--data.num_workers", type=int, default=0)
    p.add_argument("--tasks", type=list[str], required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max_frames", type=int, required=True)
    p.add_argument("--lr", type=float, default=DEFAULT_LR)
    p.add_argument("--backbone", type=str | None, default=None)
    p.add_argument("--backbone_args", type=dict[str, Any] | None, default=None)
    p.add_argument("--accelerator", type=str, default="auto")
    p.add_argument("--out", type=str, required=True, help="the ProbeSummary JSON to write")
    return p


def main(argv: list[str]) -> int:
    if not argv or argv[0] != "end-to-end":
        print("usage: python -m embodied_aux.study.jobs end-to-end --data.root=DIR --tasks=[...] --max_frames=N --out=FILE",
              file=sys.stderr)
        return 2
    try:
        a = end_to_end_parser().parse_args(argv[1:])
        end_to_end(a.data.root, a.tasks, a.seed, a.max_frames, a.out, backbone=a.backbone, backbone_args=a.backbone_args,
                   max_frames_per_batch=a.data.max_frames_per_batch, num_workers=a.data.num_workers,
                   accelerator=a.accelerator, lr=a.lr)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # jsonargparse's bad option
        if type(exc).__name__ != "ArgumentError":
            raise
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
