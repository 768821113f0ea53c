"""A fake ``embodied-aux`` for testing study configs and the study machinery without training.

``python -m embodied_aux.study.testing fit --config RUN.yaml`` writes a plausible ``run.json`` (numbers
derived from the objective, its arguments and the seed) in the run's ``default_root_dir``; ``probe``
(``--end_to_end=true``: an end-to-end probe; ``--fit_run``: a learning-curve point, the fit run's main
probe shifted by 0.05 per decade of budget, which fails unless that fit run has finished, as the real
command does), ``baselines``, ``make-data`` and the bench stage's ``bench`` (a rate per setting) write
their files the same way, each parsing its options with the real command's parser. Set ``runner`` in a study config to
``[python, -m, embodied_aux.study.testing]`` to use it. Environment knobs:

- ``FAKE_FAIL``: comma-separated run names (``LABEL-sSEED``, ``LABEL-sSEED-probeB``) that exit with status 3.
- ``FAKE_DIVERGE``: comma-separated fit runs whose loss "became NaN": they write ``run.json`` with status
  ``failed`` and exit 2, as the real ``fit`` does (`embodied_aux.callbacks.stop_if_not_finite`).
- ``FAKE_SLEEP``: seconds each command sleeps before writing (to interrupt a study midway).
- ``FAKE_COUNT_FILE``: a file each command appends its name to (to count what ran).
- ``FAKE_REAL_MAKE_DATA``: set, ``make-data`` is the real command (frames that can be embedded).

``python -m embodied_aux.study.testing evaluate ...`` takes the options of ``embodied-aux evaluate``
(`embodied_aux.evaluate.cli.evaluate_parser`; ``--source`` and ``--probe_seed`` as a study's jobs
give them) and writes an ``evaluate.json`` whose episodes succeed with a probability that rises
with the evaluated probe's recorded acc3 (episode i succeeds when a draw shared by every row, u_i,
is below it), so success ranks rows as acc3 does.

``python -m embodied_aux.study.testing decode ...`` takes the options of ``embodied-aux decode``
(`embodied_aux.decode.cli.decode_parser`; ``--fit_run`` or ``--untrained``) and writes a
``decode.json`` and ``sums.npz`` of 20 test episodes in 10 houses whose figures rise with the fit
run's recorded acc3 (the untrained row sits near 0), so decodability ranks rows as acc3 does.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from embodied_aux.artifacts import PROBE_TASKS, STAT_BASELINES, BaselineResult, BaselineScore, ProbeResult, ProbeSummary
from embodied_aux.options import as_name_list, tasks_from


def _score(*parts: object) -> float:
    digest = hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).digest()
    return int.from_bytes(digest[:4], "big") / 2**32


def _opts(command: str, argv: list[str]) -> Any:
    """The options of ``command``, parsed by the real command's own jsonargparse parser (same spelling)."""
    from jsonargparse import ArgumentParser

    if command == "probe":
        from embodied_aux.probe.cli import probe_parser

        return probe_parser().parse_args(argv)
    if command == "baselines":
        from embodied_aux.probe.cli import baselines_parser

        return baselines_parser().parse_args(argv)
    if command == "make-data":
        from embodied_aux.sim.cli import make_data_parser

        return make_data_parser().parse_args(argv)
    p = ArgumentParser(prog=f"fake embodied-aux {command}", exit_on_error=False)
    p.add_argument("--config", type=str, required=True)  # fit: the study passes only its run config
    return p.parse_args(argv)


def _probe(tasks: list[str], seed: int, *key: object, shift: float = 0.0) -> ProbeSummary:
    results = []
    for task in tasks:
        acc3 = min(1.0, max(0.0, 0.2 + 0.5 * _score("acc3", task, seed, *key) + shift))
        results.append(ProbeResult(task, seed, acc3=acc3, acc1=min(1.0, acc3 + 0.2)))
    return ProbeSummary(results, seeds=[seed])


def _decades(frames: int, main: int) -> float:
    """0.05 accuracy per decade of probe frames away from the main budget: a plausible curve."""
    import math

    return 0.05 * math.log10(frames / main)


def _record(name: str) -> None:
    path = os.environ.get("FAKE_COUNT_FILE")
    if path:
        with open(path, "a") as fh:
            fh.write(name + "\n")


def _evaluate(argv: list[str]) -> int:
    """The closed-loop job, faked (module docstring); fails like the real one without its source."""
    from embodied_aux.errors import UserError
    from embodied_aux.evaluate.cli import evaluate_parser
    from embodied_aux.evaluate.result import EpisodeOutcome, EvalResult
    from embodied_aux.probe.recorded import probe_result

    opts = evaluate_parser().parse_args(argv)
    task = (tasks_from(opts.tasks, PROBE_TASKS) or [None])[0]  # a study's job evaluates one task
    name = opts.wandb.name or Path(opts.out).name
    _record(name)
    if name in set(filter(None, os.environ.get("FAKE_FAIL", "").split(","))):
        return 3
    if opts.policy == "probe":
        try:
            acc3 = probe_result(opts.source, task, opts.probe_seed).acc3 or 0.0
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        p = min(1.0, max(0.0, 2.0 * (acc3 - 0.25)))
    else:
        p = 1.0 if opts.policy == "expert" else 0.0
    outcomes = []
    for i in range(opts.episodes if opts.episodes is not None else 20):
        ok = _score("episode", task, i) < p
        steps = 10 + i % 7
        outcomes.append(EpisodeOutcome(f"h{i:06d}-e0000-{task}", i, 0, ok, (0.5 + 0.5 * _score("spl", i)) if ok else 0.0,
                                       steps if ok else opts.max_steps, 0, steps, 10, "done" if ok else "max_steps"))
    EvalResult.from_outcomes(outcomes, task=task, split=opts.split, policy=opts.policy, mode=opts.mode,
                             max_steps=opts.max_steps, ckpt_path=None, data_root=opts.data.root).to_json(Path(opts.out) / "evaluate.json")
    return 0


def _bench(argv: list[str]) -> int:
    """The study's bench stage, faked: a rate per setting derived from its key (no training)."""
    from embodied_aux.study.bench import BenchRate, StepSetting, StudyBench, bench_parser

    opts = bench_parser().parse_args(argv)
    bench = StudyBench(int(os.environ.get("OMP_NUM_THREADS") or 1), data_root=opts.data.root, backbone="fake")
    for d in opts.settings:
        s = StepSetting.from_dict(d)
        cpu = 0.5 + _score("bench", s.key)
        bench.rates[s.key] = BenchRate(s, 1000, 3, cpu, cpu / 2)
    bench.to_json(Path(opts.out))
    return 0


def _fake_sums(target: Any, level: float, n: int, *key: object) -> dict[str, Any]:
    """Per-episode sums of every metric of ``target`` whose figure is about ``level`` (`embodied_aux.decode.scores`)."""
    import numpy as np

    out = {}
    for metric in ("r2", "error") if target.kind == "regression" else ("balanced_accuracy",) if target.kind == "classification" \
            else ("iou", "balanced_accuracy"):
        rows = []
        for i in range(n):
            v = min(0.99, max(0.0, level + 0.1 * (_score(metric, i, *key) - 0.5)))
            if metric == "r2":
                rows.append([(1 - v) * 10.0, 10.0])
            elif metric == "error":
                rows.append([(1.5 - v) * 8, 8.0])
            elif metric == "iou":
                rows.append([v * 20.0, 20.0])
            else:
                k = 2 if target.kind == "map" else target.classes
                rows.append([v * 4.0] * k + [4.0] * k)
        out[metric] = np.asarray(rows)
    return out


def _decode(argv: list[str]) -> int:
    """The decoding job, faked (module docstring); fails like the real one without its fit run."""
    from embodied_aux.decode.result import DecodeResult, EpisodeSums, sums_key
    from embodied_aux.decode.scores import STATISTICS
    from embodied_aux.decode.cli import decode_parser
    from embodied_aux.decode.targets import targets_for

    opts = decode_parser().parse_args(argv)
    name = opts.wandb.name or Path(opts.out).name
    _record(name)
    if name in set(filter(None, os.environ.get("FAKE_FAIL", "").split(","))):
        return 3
    acc3: dict[str, float] = {}
    if opts.fit_run is not None:
        run_json = Path(opts.fit_run) / "run.json"
        if not run_json.is_file() or json.loads(run_json.read_text()).get("status") != "finished":
            print(f"fake decode: {run_json} is not a finished fit run", file=sys.stderr)
            return 3
        probe = ProbeSummary.from_dict(json.loads(run_json.read_text())["probe"])
        acc3 = {r.task: r.acc3 or 0.0 for r in probe.results}
    n = 20
    keys, sums, scores = {}, {}, []
    for task in opts.tasks:
        keys[task] = [f"test-00000{i % 2}.tar/h{i // 2:06d}-e{i % 2:04d}-{task}" for i in range(n)]
        for t in targets_for(task):
            base = 0.05 if opts.untrained else min(0.95, 0.1 + 1.5 * acc3.get(task, 0.3) * (0.5 + _score(t.name)))
            for rep, level in (("belief", base), ("memoryless", base / 2), ("shuffled", 0.02), ("constant", 0.0)):
                dec = "constant" if rep == "constant" else "linear"
                for metric, arr in _fake_sums(t, level, n, task, t.name, rep, opts.seed, str(opts.fit_run)).items():
                    sums[sums_key(task, rep, dec, t.name, metric)] = arr
                    scores.append({"task": task, "target": t.name, "kind": t.kind, "metric": metric, "unit": t.unit,
                                   "representation": rep, "decoder": dec, "value": float(STATISTICS[metric](arr.sum(0))), "ci": None})
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    EpisodeSums(keys, sums).save(out / "sums.npz")
    DecodeResult(tasks=list(opts.tasks), seed=int(opts.seed), untrained=bool(opts.untrained), representations=["belief", "memoryless",
                 "shuffled", "constant"], decoders=["linear"], scores=scores, sums="sums.npz",
                 out_dir=str(out)).to_json(out / "decode.json")
    return 0


def main(argv: list[str]) -> int:
    if argv and argv[0] == "bench":  # the study's bench stage (`_bench`)
        return _bench(argv[1:])
    if argv and argv[0] == "decode":  # the study's decoding job (`_decode`)
        time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
        return _decode(argv[1:])
    if argv and argv[0] == "evaluate":  # the study's closed-loop job (`_evaluate`)
        time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
        return _evaluate(argv[1:])
    import yaml

    command = argv[0]
    if command not in ("fit", "probe", "baselines", "make-data"):
        print(f"fake embodied-aux: unknown command {command!r}", file=sys.stderr)
        return 2
    if command == "make-data" and os.environ.get("FAKE_REAL_MAKE_DATA"):
        from embodied_aux.cli import main as real_main

        real_main(argv)  # exits with make-data's status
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
        if name in set(filter(None, os.environ.get("FAKE_DIVERGE", "").split(","))):
            error = f"loss {loss!r}: the training loss is nan at step 3 (epoch 0); training stopped"
            (run_dir / "run.json").write_text(json.dumps({"status": "failed", "loss_name": loss, "loss_args": args, "seed": seed,
                                                          "pretrain_metrics": {"val/loss": None}, "steps": 3, "error": error}))
            print(f"embodied-aux fit: error: {error}", file=sys.stderr)
            return 2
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
    if command == "probe" and opts.end_to_end:
        seed, tasks = int(opts.seed), tasks_from(opts.tasks, PROBE_TASKS) or []
        name = Path(opts.out).parent.name  # end_to_end-sSEED, or end_to_end-sSEED-probeB for a curve point
        _record(name)
        if name in fail:
            return 3
        _probe(tasks, seed, "e2e", shift=_decades(int(opts.max_frames), 100_000)).to_json(opts.out)
        return 0
    if command == "probe":
        fit_run = Path(opts.fit_run)
        name = Path(opts.out).parent.name
        _record(name)
        if name in fail:
            return 3
        run_json = fit_run / "run.json"
        if not run_json.is_file() or json.loads(run_json.read_text()).get("status") != "finished":
            print(f"fake probe: {run_json} is not a finished fit run", file=sys.stderr)
            return 3
        fit = yaml.safe_load((fit_run / "run.yaml").read_text())
        key = (fit["loss"], fit.get("loss_args", {}), fit["data"]["tasks"])
        shift = _decades(int(opts.max_frames), int(fit["probe"]["max_frames"]))
        _probe(tasks_from(opts.tasks, PROBE_TASKS) or [], int(opts.seed), *key, shift=shift).to_json(opts.out)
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
        from embodied_aux.data.schema import ACTION_NAMES, FORMAT_VERSION

        # no shards, but a dataset.json every reader accepts (a resumed study checks its tasks)
        (out / "dataset.json").write_text(json.dumps({"format_version": FORMAT_VERSION, "action_names": list(ACTION_NAMES),
                                                      "tasks": as_name_list(opts.tasks, "--tasks")}))
        _record("make-data")
        return 0
    print(f"fake embodied-aux: unknown command {command!r}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
