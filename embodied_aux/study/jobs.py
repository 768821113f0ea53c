"""The study's two non-``fit`` jobs, run as subprocesses like the fit runs (own folder, own log).

``python -m embodied_aux.study.jobs end-to-end --data_root DIR --tasks '["objectnav"]' --seed 0 --out probe.json``
trains the probe from random weights (all modules: the reference study's upper bound) on each task;
``... baselines --data_root DIR --tasks ... --out baselines.json`` scores move_ahead, modal|A and
modal|T. Both call the probe package's public functions (`run_probe`, `compute_baselines`) and write
one JSON file atomically at the end, which is what tells the study the job finished.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from embodied_aux.errors import UserError


def _write(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True, default=str))
    os.replace(tmp, path)


def end_to_end(data_root: str, tasks: list[str], seed: int, max_frames: int, out: str, backbone: str | None = None,
               backbone_args: dict[str, Any] | None = None, max_frames_per_batch: int = 2048, num_workers: int = 0,
               accelerator: str = "auto", lr: float = 1e-3) -> dict[str, Any]:
    """End-to-end probe on every task at one seed; ``probe.json`` as ``{task: {"seeds": {seed: result}}}``."""
    from embodied_aux.probe.run import run_probe

    out_path = Path(out)
    results: dict[str, Any] = {}
    for task in tasks:
        res = run_probe(None, data_root, task, seed=seed, max_frames=max_frames, end_to_end=True,
                        out_dir=out_path.parent / f"{task}-seed{seed}", backbone=backbone, backbone_args=backbone_args,
                        max_frames_per_batch=max_frames_per_batch, num_workers=num_workers, accelerator=accelerator, lr=lr)
        print(f"end_to_end {task} seed {seed}: acc3 {res.get('acc3')} acc1 {res.get('acc1')}", flush=True)
        results[task] = {"seeds": {str(seed): res}, "acc3_max": res.get("acc3"), "acc3_mean": res.get("acc3")}
    _write(out_path, results)
    return results


def baselines(data_root: str, tasks: list[str], out: str) -> dict[str, Any]:
    """Statistical baselines counted on explore (train) and scored on each task (test)."""
    from embodied_aux.probe.baselines import compute_baselines

    res = compute_baselines(data_root, tasks=tasks)
    _write(Path(out), res)
    return res


def main(argv: list[str]) -> int:
    from jsonargparse import ArgumentParser

    parser = ArgumentParser(prog="embodied_aux.study.jobs", exit_on_error=False)
    sub = parser.add_subcommands()
    e2e = ArgumentParser()
    e2e.add_function_arguments(end_to_end)
    base = ArgumentParser()
    base.add_function_arguments(baselines)
    sub.add_subcommand("end-to-end", e2e)
    sub.add_subcommand("baselines", base)
    try:
        cfg = parser.parse_args(argv)
        name = cfg.subcommand
        kwargs = dict(vars(cfg[name]))
        kwargs.pop("config", None)
        (end_to_end if name == "end-to-end" else baselines)(**kwargs)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
