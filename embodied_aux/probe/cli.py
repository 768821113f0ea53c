"""``embodied-aux probe`` and ``embodied-aux baselines`` (jsonargparse parsers, one-line errors)."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Sequence

from jsonargparse import ArgumentParser

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.options import OptionParser, add_config_file, add_progress
from embodied_aux.probe.settings import ProbeSettings, add_probe_arguments

__all__ = ["baselines_main", "probe_main"]


def _parse(parser: ArgumentParser, argv: Sequence[str]) -> Any:
    return parser.parse_args(list(argv))


def probe_parser() -> ArgumentParser:
    """``embodied-aux probe``'s options: the checkpoint, the dataset, the output folder and one option
    per `ProbeSettings` field (declared there once)."""
    p = OptionParser(prog="embodied-aux probe", description="Freeze a pretraining checkpoint and train the k-step "
                       "action probe on one downstream task; prints and writes result.json.")
    p.add_argument("--ckpt_path", type=str | None, default=None, help="pretraining checkpoint (frozen compressor + GRU)")
    p.add_argument("--data.root", type=str, required=True, help="dataset folder (dataset.json + shards)")
    add_probe_arguments(p, skip=("devices",))
    p.add_argument("--out", type=str | None, default=None, help="probe run folder (default: beside the checkpoint)")
    add_progress(p, "--progress_bar", help="show Lightning's progress bar while the probe trains")
    return p


def probe_main(argv: Sequence[str]) -> int:
    """``embodied-aux probe --ckpt_path=CKPT --data.root=DIR --task=objectnav [--end_to_end] [--out DIR]``."""
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.probe.run import run_probe

    a = _parse(probe_parser(), argv)
    settings = ProbeSettings.from_namespace(a)
    pretrained = None if a.ckpt_path is None else PretrainedAgent.load(a.ckpt_path, where="--ckpt_path: ")
    res = run_probe(pretrained, a.data.root, settings, out_dir=a.out, progress_bar=a.progress)
    print(json.dumps({k: getattr(res, k) for k in ("task", "seed", "end_to_end", "eval_split", "acc3", "acc1", "loss", "frames",
                                                   "steps", "wall_time_s", "out_dir", "checkpoint")}))
    return 0


def baselines_parser() -> ArgumentParser:
    p = OptionParser(prog="embodied-aux baselines", description="Statistical baselines of the k-step probe: move_ahead, "
                       "modal|A, modal|T, counted on the exploration trajectories, scored on the evaluation split.")
    p.add_argument("--data.root", type=str, required=True)
    p.add_argument("--tasks", type=list[str], default=list(PROBE_TASKS))
    p.add_argument("--split", type=str, default="test", help="split the baselines are scored on")
    p.add_argument("--count_split", type=str, default="train", help="split whose exploration episodes are counted")
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--out", type=str | None, default=None, help="write the result as JSON here (and OUT.md/OUT.csv tables)")
    return add_config_file(p)  # a study's baselines job: --config=RUN_DIR/baselines.yaml


def baselines_main(argv: Sequence[str]) -> int:
    """``embodied-aux baselines --data.root=DIR [--out FILE]``: prints a table, optionally writes JSON."""
    from embodied_aux.probe.baselines import compute_baselines, save_baselines
    from embodied_aux.probe.table import baseline_rows, results_table, write_results_table

    a = _parse(baselines_parser(), argv)
    res = compute_baselines(a.data.root, tasks=a.tasks, split=a.split, k=a.k, count_split=a.count_split)
    md, _ = results_table(baseline_rows(res), tasks=a.tasks)
    print(md)
    if a.out:
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        save_baselines(res, out)  # baselines.json and the per-episode scores beside it
        write_results_table(baseline_rows(res), out.with_suffix(""), tasks=a.tasks)
        print(f"wrote {out}", file=sys.stderr)
    return 0
