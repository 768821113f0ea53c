"""A fake ``embodied-aux`` for testing study configs and the study machinery without training.

``python -m embodied_aux.study.testing fit --config RUN.yaml`` writes a plausible ``run.json`` (numbers
derived from the objective, its arguments and the seed) in the run's ``default_root_dir``; ``probe``,
``baselines`` and ``make-data`` write their files the same way. Set ``runner`` in a study config to
``[python, -m, embodied_aux.study.testing]`` to use it. Environment knobs:

- ``FAKE_FAIL``: comma-separated run names (``LABEL-sSEED``) that exit with status 3.
- ``FAKE_SLEEP``: seconds each command sleeps before writing (to interrupt a study midway).
- ``FAKE_COUNT_FILE``: a file each command appends its name to (to count what ran).
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from embodied_aux.artifacts import STAT_BASELINES, BaselineResult, BaselineScore, ProbeResult, ProbeSummary
from embodied_aux.options import as_name_list


def _score(*parts: object) -> float:
    digest = hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).digest()
    return int.from_bytes(digest[:4], "big") / 2**32


def _opts(command: str, argv: list[str]) -> Any:
    """The options of ``command``, parsed by the real command's own jsonargparse parser (same spelling)."""
    from jsonargparse import ArgumentParser

    if command == "end-to-end":
        from embodied_aux.study.jobs import end_to_end_parser

        return end_to_end_parser().parse_args(argv)
    if command == "baselines":
        from embodied_aux.probe.cli import baselines_parser

        return baselines_parser().parse_args(argv)
    if command == "make-data":
        from embodied_aux.sim.cli import make_data_parser

        return make_data_parser().parse_args(argv)
    p = ArgumentParser(prog=f"fake embodied-aux {command}", exit_on_error=False)
    p.add_argument("--config", type=str, required=True)  # fit: the study passes only its run config
    return p.parse_args(argv)


def _probe(tasks: list[str], seed: int, *key: object) -> ProbeSummary:
    results = []
    for task in tasks:
        acc3 = 0.2 + 0.5 * _score("acc3", task, seed, *key)
        results.append(ProbeResult(task, seed, acc3=acc3, acc1=min(1.0, acc3 + 0.2)))
    return ProbeSummary(results, seeds=[seed])


def _record(name: str) -> None:
    path = os.environ.get("FAKE_COUNT_FILE")
    if path:
        with open(path, "a") as fh:
            fh.write(name + "\n")


def main(argv: list[str]) -> int:
    import yaml

    command = argv[0]
    if command not in ("fit", "end-to-end", "baselines", "make-data"):
        print(f"fake embodied-aux: unknown command {command!r}", file=sys.stderr)
        return 2
    opts = _opts(command, argv[1:])
    time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
    fail = set(filter(None, os.environ.get("FAKE_FAIL", "").split(",")))
    if command == "fit":
        cfg = yaml.safe_load(Path(opts.config).read_text())
        run_dir = Path(cfg["trainer"]["default_root_dir"])
        name = cfg["trainer"]["logger"]["init_args"]["name"]
        _record(name)
        print(f"fake fit {name}")
        if name in fail:
            print("Traceback: fake failure", file=sys.stderr)
            return 3
        seed, loss, args = cfg["seed_everything"], cfg["loss"], cfg.get("loss_args", {})
        key = (loss, args, cfg["data"]["tasks"])
        metrics: dict[str, float] = {"val/loss": 1.0 + _score("loss", seed, *key)}
        if loss in {"imitation", "inv_dyn", "simple_inv_dyn", "hindsight_obs", "hindsight_traj"}:
            metrics["val/action_acc"] = 0.5 + 0.4 * _score("act", seed, *key)
        run = {"status": "finished", "loss_name": loss, "loss_args": args, "seed": seed,
               "best_checkpoint": str(run_dir / "best.ckpt"), "pretrain_metrics": metrics,
               "frames": cfg["budget"]["max_frames"], "wall_time_s": 1.5,
               "action_metric": "action_acc" if "val/action_acc" in metrics else None,
               "probe": _probe(cfg["probe"]["tasks"], seed, *key).to_dict()}
        (run_dir / "run.json").write_text(json.dumps(run, indent=2))
        return 0
    if command == "end-to-end":
        seed, tasks = int(opts.seed), list(opts.tasks)
        _record(f"end_to_end-s{seed}")
        if f"end_to_end-s{seed}" in fail:
            return 3
        _probe(tasks, seed, "e2e").to_json(opts.out)
        return 0
    if command == "baselines":
        _record("baselines")
        tasks = list(opts.tasks)
        results = {t: {b: BaselineScore(acc3=0.05 + 0.1 * _score(b, t), acc1=0.3, steps=10, episodes=1) for b in STAT_BASELINES}
                   for t in tasks}
        BaselineResult(3, "test", {"split": "train", "task": "explore", "episodes": 1, "steps": 10}, results).to_json(opts.out)
        return 0
    if command == "make-data":
        out = Path(opts.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "dataset.json").write_text(json.dumps({"fake": True, "tasks": as_name_list(opts.tasks, "--tasks")}))
        _record("make-data")
        return 0
    print(f"fake embodied-aux: unknown command {command!r}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
