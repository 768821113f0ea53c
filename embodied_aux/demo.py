"""``make demo``: the main job on the embedded default, end to end, resumable.

1. build the ``small`` dataset with the embedded simulator (skipped shards that already exist),
   and embed it once with the frozen backbone (float16 features cached next to the data, reused
   by later runs; ``--embed=false`` trains on the frames instead);
2. pretrain ``imitation`` on its exploration trajectories (``fit``, W&B offline by default), after
   which `FreezeAndProbe` freezes compressor and GRU and trains the 3-step probe on ObjectNav and
   LeaveAndReturn;
3. train the end-to-end upper bound and count the statistical baselines;
4. print the 3-step accuracy table (``acc3``) and the one of ``acc3_nontrivial`` (steps whose plan
   is not the training split's modal plan), each cell with its 95 % CI over test episodes, and
   write them as Markdown and CSV (``results.*``, ``results-acc3_nontrivial.*``);
5. roll the pretrained probes and the end-to-end probes out closed loop on the first
   ``--evaluate.episodes`` test episodes per task (``embodied-aux evaluate``, docs/evaluate.md),
   beside the reference policies on the same episodes, and print the success and SPL tables
   (``results-success.*``, ``results-spl.*``; 0 episodes: skipped).

Each step is skipped when its output is already complete, so an interrupted demo picks up where
it stopped.

    python -m embodied_aux.demo [--out=demo] [--data.preset=small] [--loss=imitation]
        [--budget.max_frames=300000] [--probe.max_frames=100000] [--probe.seeds=[0]] [--embed=false]
        [--evaluate.episodes=200]

Options are spelt as ``fit`` spells them (jsonargparse). Each step calls what the study runs: the
``make-data`` function, ``fit`` through the same LightningCLI, the study's end-to-end job
(`embodied_aux.study.jobs.end_to_end`) and `compute_baselines` (``embodied-aux baselines``).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Sequence

from embodied_aux.artifacts import PROBE_TASKS, ProbeResult, ProbeSummary
from embodied_aux.errors import UserError
from embodied_aux.study.results import RunRecord

TASKS = PROBE_TASKS


def _log(msg: str) -> None:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def build_data(out: Path, preset: str, workers: int) -> Path:
    from embodied_aux.sim.cli import make_data_main

    data = out / "data"
    _log(f"dataset: make-data --preset {preset} --out {data}")
    make_data_main(["--preset", preset, "--out", str(data), "--workers", str(workers)])
    return data


def pretrain(out: Path, data: Path, loss: str, pretrain_frames: int, probe_frames: int, seeds: Sequence[int]) -> RunRecord:
    """``embodied-aux fit`` (with freeze-and-probe), in process: the command each study run is."""
    from embodied_aux.study.results import read_run_json
    from embodied_aux.training_cli import run_lightning_cli

    run = out / f"run-{loss}"
    summary_path = run / "run.json"
    done = read_run_json(summary_path)
    if done is not None and done.status == "finished":
        _log(f"pretraining: {summary_path} is finished, skipping")
    else:
        _log(f"pretraining: fit --loss={loss} ({pretrain_frames:,} frames), then freeze and probe ({probe_frames:,} frames per task)")
        run_lightning_cli([
            "fit", f"--data.root={data}", f"--trainer.default_root_dir={run}", f"--loss={loss}",
            f"--budget.max_frames={pretrain_frames}", "--trainer.max_epochs=-1",
            "--trainer.val_check_interval=null", "--trainer.check_val_every_n_epoch=1",
            f"--probe.tasks=[{','.join(TASKS)}]", f"--probe.seeds=[{','.join(map(str, seeds))}]",
            f"--probe.max_frames={probe_frames}", "--trainer.logger.init_args.name=" + f"demo-{loss}",
        ])
    record = read_run_json(summary_path)
    assert record is not None  # fit wrote it
    return record


def end_to_end(out: Path, data: Path, probe_frames: int, seeds: Sequence[int]) -> list[ProbeResult]:
    """The study's end-to-end job (`embodied_aux.study.jobs.end_to_end`), once per seed."""
    from embodied_aux.study.jobs import end_to_end as end_to_end_job

    results: list[ProbeResult] = []
    for seed in seeds:
        _log(f"end-to-end upper bound: {', '.join(TASKS)}, seed {seed} ({probe_frames:,} frames)")
        summary = end_to_end_job(str(data), TASKS, seed, probe_frames, out / "end_to_end" / f"probe-seed{seed}.json")
        results.extend(summary.results)
    return results


REFERENCE_POLICIES = ("expert", "random", "move_ahead")


def closed_loop(out: Path, data: Path, probes: dict[str, list[ProbeResult]], episodes: int) -> dict[str, dict[str, Any]]:
    """``embodied-aux evaluate`` of each row's probes (their final weights) and of the reference
    policies on the first ``episodes`` test episodes per task; ``{metric: {row: {task: Interval}}}``
    for success and SPL, a row's seeds combined by their mean on the same episodes (an evaluation
    already in ``out/evaluate`` is reused)."""
    import numpy as np

    from embodied_aux.evaluate.result import EvalResult
    from embodied_aux.evaluate.run import run_evaluate
    from embodied_aux.stats import mean_ci

    def evaluate(name: str, ckpt: str | None, task: str, policy: str = "probe") -> EvalResult:
        folder = out / "evaluate" / name
        if (folder / "evaluate.json").is_file():
            done = EvalResult.from_json(folder / "evaluate.json")
            if len(done.episodes) == episodes:
                return done
        _log(f"closed loop: {name} on {episodes} test episodes")
        return run_evaluate(data, ckpt, task, policy=policy, episodes=episodes, out_dir=folder)

    runs: dict[str, dict[str, list[EvalResult]]] = {}
    for row, results in probes.items():
        for r in results:
            runs.setdefault(row, {}).setdefault(r.task, []).append(
                evaluate(f"{row.split()[0]}-seed{r.seed}-{r.task}", r.checkpoint, r.task))
    for policy in REFERENCE_POLICIES:
        runs[policy] = {task: [evaluate(f"{policy}-{task}", None, task, policy)] for task in TASKS}
    return {m: {row: {task: mean_ci(np.array([[float(getattr(o, m)) for o in e.episodes] for e in evs]))
                      for task, evs in per.items()} for row, per in runs.items()} for m in ("success", "spl")}


def parser() -> Any:
    from jsonargparse import ArgumentParser

    p = ArgumentParser(prog="python -m embodied_aux.demo", description=__doc__.splitlines()[0], exit_on_error=False)
    p.add_argument("--out", type=str, default="demo", help="output folder")
    p.add_argument("--data.preset", type=str, default="small", help="make-data preset")
    p.add_argument("--data.workers", type=int, default=2, help="make-data worker processes")
    p.add_argument("--loss", type=str, default="imitation", help="pretraining objective")
    p.add_argument("--budget.max_frames", type=int, default=300_000, help="pretraining frames")
    p.add_argument("--probe.max_frames", type=int, default=100_000, help="frames per probe (and end-to-end run)")
    p.add_argument("--probe.seeds", type=list[int], default=[0], help="probe seeds")
    p.add_argument("--embed", type=bool, default=True, help="train and probe from the backbone's cached float16 features")
    p.add_argument("--evaluate.episodes", type=int, default=200,
                   help="closed-loop test episodes per task and probe (0: no closed-loop evaluation)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        a = parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    except Exception as exc:  # jsonargparse's ArgumentError: a bad option
        if type(exc).__name__ != "ArgumentError":
            raise
        print(f"demo: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    args = SimpleNamespace(out=a.out, preset=a.data.preset, workers=a.data.workers, loss=a.loss,
                           pretrain_frames=a.budget.max_frames, probe_frames=a.probe.max_frames, seeds=list(a.probe.seeds),
                           embed=a.embed, episodes=a.evaluate.episodes)
    if args.episodes < 0:
        print(f"demo: error: --evaluate.episodes: must be >= 0, got {args.episodes}", file=sys.stderr)
        return 2
    out = Path(args.out)
    started = time.time()
    try:
        from embodied_aux.probe.baselines import compute_baselines
        from embodied_aux.probe.table import baseline_rows, probe_row, write_results_table

        from embodied_aux.backbones.cache import resolve_data_root

        data = build_data(out, args.preset, args.workers)
        train_data = resolve_data_root(data, "random_conv", {}, embed=args.embed)  # the features of the fit's backbone
        run = pretrain(out, train_data, args.loss, args.pretrain_frames, args.probe_frames, args.seeds)
        e2e = end_to_end(out, train_data, args.probe_frames, args.seeds)
        _log("statistical baselines (counted on exploration train episodes, scored on test houses)")
        baselines = compute_baselines(str(data), TASKS, split="test")
        probes = {f"{args.loss} (pretrained, frozen)": list(run.probe.results) if run.probe is not None else [],
                  "end_to_end (upper bound)": e2e}
        closed = closed_loop(out, data, probes, args.episodes) if args.episodes else {}
    except UserError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 2
    paths = []
    for metric, what in (("acc3", "3-step accuracy"),
                         ("acc3_nontrivial", "3-step accuracy on steps whose plan is not the training split's modal plan")):
        rows: dict[str, Any] = {}
        if run.probe is not None:
            rows[f"{args.loss} (pretrained, frozen)"] = probe_row(run.probe, metric)
        rows.update(baseline_rows(baselines, metric))
        rows["end_to_end (upper bound)"] = probe_row(ProbeSummary(e2e), metric)
        md_path, csv_path = write_results_table(rows, out / ("results" if metric == "acc3" else f"results-{metric}"), TASKS, metric)
        paths += [md_path, csv_path]
        print()
        print(f"{what} on held-out test houses ({args.preset} dataset, best of seeds {args.seeds}; "
              "95 % CI from a bootstrap over test episodes):")
        print(md_path.read_text())
    for metric, what in (("success", "closed-loop success"), ("spl", "closed-loop SPL (success weighted by path length)")):
        if metric not in closed:
            continue
        md_path, csv_path = write_results_table(closed[metric], out / f"results-{metric}", TASKS, metric)
        paths += [md_path, csv_path]
        print()
        print(f"{what} on the first {args.episodes} test episodes per task (mean of seeds {args.seeds}; "
              "95 % CI from a bootstrap over those episodes; docs/evaluate.md):")
        print(md_path.read_text())
    print(f"tables:      {'  '.join(map(str, paths))}")
    print(f"checkpoint:  {run.best_checkpoint}")
    wandb_runs = sorted((out / f"run-{args.loss}" / "wandb").glob("*run-*"))
    if wandb_runs:
        print(f"W&B run:     {wandb_runs[-1]}  (offline runs upload with: wandb sync {wandb_runs[-1]})")
    print(f"total time:  {time.time() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
