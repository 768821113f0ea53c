"""The study's jobs beside ``fit``, as functions the demo calls in-process and the study runs as subprocesses.

``python -m embodied_aux.study.jobs end-to-end --data.root=DIR --tasks='["objectnav"]' --seed=0 --out=probe.json``
trains the probe from random weights (all modules: the reference study's upper bound) on each task
and writes a `ProbeSummary`; ``python -m embodied_aux.study.jobs probe --fit_run=RUN_DIR ...``
freezes the checkpoint a finished ``fit`` run's own probe used and probes it again at another
budget (a point of a learning curve), also a `ProbeSummary`; ``python -m embodied_aux.study.jobs
evaluate --source=RUN/run.json --task=objectnav --probe_seed=0 --data.root=DIR --out=DIR`` is
``embodied-aux evaluate`` on the probe a finished run recorded (its final weights, found in the
run's ``run.json`` or ``probe.json``, so the study plans it before the checkpoint exists), or with
``--policy`` on a reference policy, and writes an `EvalResult`; the statistical baselines are
``embodied-aux baselines`` (a `BaselineResult`); ``bench`` is the study's bench stage (the bare
training step's frames per CPU-second on the study's settings, `embodied_aux.study.bench`). Options are spelt as every other subcommand spells them (``--data.root``). The
JSON file is written atomically at the end, which is what tells the study the job finished.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Literal, Sequence

from embodied_aux.artifacts import PROBE_TASKS, ProbeResult, ProbeSummary
from embodied_aux.errors import UserError, one_line
from embodied_aux.options import add_config_file
from embodied_aux.probe.settings import ProbeSettings, add_probe_arguments

__all__ = ["decode", "decode_parser", "end_to_end", "end_to_end_parser", "evaluate", "evaluate_parser", "fit_run_checkpoint",
           "job_settings", "main", "probe_checkpoint", "probe_fit_run", "probe_parser", "probe_result"]


def end_to_end(data_root: str, tasks: Sequence[str], settings: ProbeSettings, out: str | Path | None = None,
               probe_dir: str | Path | None = None) -> ProbeSummary:
    """End-to-end probe on every task at one seed (``settings`` for each task in turn, every module
    from random weights), each in ``probe_dir/TASK-seedS`` (default: beside ``out``); the
    `ProbeSummary` is written to ``out`` when given. Evaluated on the test split only, as the
    study's other probes (no val pass: `embodied_aux.study.plan.fit_config`)."""
    from embodied_aux.probe.run import run_probe

    settings = settings.replace(end_to_end=True, val_split=None)
    seed = settings.seed
    base = Path(probe_dir) if probe_dir is not None else Path(out).parent if out is not None else Path("end_to_end")
    results = []
    for task in tasks:
        res = run_probe(None, data_root, settings.replace(task=task), out_dir=base / f"{task}-seed{seed}",
                        progress_bar=False)  # a job's log is a file: a line per probe, no bar
        print(f"end_to_end {task} seed {seed}: acc3 {res.acc3} acc1 {res.acc1}", flush=True)
        results.append(res)
    summary = ProbeSummary(results, data_root=str(data_root), max_frames=settings.max_frames, lr=settings.lr, seeds=[seed],
                           wall_time_s=round(sum(r.wall_time_s for r in results), 3))
    if out is not None:
        summary.to_json(out)
    return summary


def fit_run_checkpoint(fit_run: str | Path) -> Path:
    """The checkpoint a finished ``fit`` run's main probe froze (``run.json``: its probe's
    ``checkpoint``, else ``best_checkpoint``), so every point of a curve probes the same weights."""
    from embodied_aux.study.results import read_run_json

    run_json = Path(fit_run) / "run.json"
    rec = read_run_json(run_json)
    if rec is None or rec.status != "finished":
        raise UserError(f"--fit_run: {run_json} does not say the fit run finished; run it first")
    for path in ((rec.probe.checkpoint if rec.probe is not None else None), rec.best_checkpoint):
        if path and Path(path).is_file():
            return Path(path)
    raise UserError(f"--fit_run: {run_json} names no checkpoint on disk (probe checkpoint "
                    f"{rec.probe.checkpoint if rec.probe else None!r}, best_checkpoint {rec.best_checkpoint!r})")


def probe_fit_run(fit_run: str | Path, data_root: str, tasks: Sequence[str], settings: ProbeSettings, out: str | Path) -> ProbeSummary:
    """Frozen probes of a finished fit run's checkpoint on each task at ``settings.max_frames``
    frames (no val pass), each in ``OUT_DIR/TASK-seedS`` (beside ``out``); writes the `ProbeSummary` to ``out``."""
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.probe.run import run_probe

    settings = settings.replace(end_to_end=False, val_split=None)
    seed, max_frames = settings.seed, settings.max_frames
    ckpt = fit_run_checkpoint(fit_run)
    pretrained = PretrainedAgent.load(ckpt.resolve())
    base = Path(out).parent
    results = []
    for task in tasks:
        res = run_probe(pretrained, data_root, settings.replace(task=task), out_dir=base / f"{task}-seed{seed}", progress_bar=False)
        print(f"probe {Path(fit_run).name} {task} seed {seed} at {max_frames} frames: acc3 {res.acc3} acc1 {res.acc1}", flush=True)
        results.append(res)
    summary = ProbeSummary(results, checkpoint=str(pretrained.path), data_root=str(data_root), eval_split=settings.eval_split,
                           k=settings.k, max_frames=max_frames, lr=settings.lr, seeds=[seed],
                           wall_time_s=round(sum(r.wall_time_s for r in results), 3))
    summary.to_json(out)
    return summary


#: What the study's probing jobs fix themselves (each task in turn, frozen or from random weights,
#: no val pass) or leave to `ProbeSettings` (one device, its checkpoint interval, the storage the
#: checkpoint trained on).
_JOB_FIXED = ("task", "end_to_end", "val_split", "devices", "save_every_n_steps", "embed", "weight_decay")


def _add_probe_job_options(p: Any, skip: tuple[str, ...]) -> Any:
    """The options both probing jobs take, in one spelling: the dataset, the tasks, the output, and
    one option per `ProbeSettings` field they read (the declaration's type, default and help; the
    loader's workers chosen as ``fit`` does unless set; the budget always given)."""
    p.add_argument("--data.root", type=str, required=True)
    p.add_argument("--tasks", type=list[str], required=True)
    p.add_argument("--max_frames", type=int, required=True, help="training budget in real frames")
    add_probe_arguments(p, skip=(*_JOB_FIXED, "max_frames", *skip), defaults={"num_workers": None})
    p.add_argument("--out", type=str, required=True, help="the ProbeSummary JSON to write")
    return add_config_file(p)


def probe_parser() -> Any:
    from embodied_aux.options import OptionParser

    p = OptionParser(prog="embodied_aux.study.jobs probe",
                     description="Frozen probes of a finished fit run's checkpoint on each task at one budget.")
    p.add_argument("--fit_run", type=str, required=True, help="the fit run's folder (its run.json names the checkpoint)")
    # the checkpoint fixes the architecture
    return _add_probe_job_options(p, skip=("backbone", "backbone_args", "hidden_size", "prev_action_embed"))


def end_to_end_parser() -> Any:
    from embodied_aux.options import OptionParser

    p = OptionParser(prog="embodied_aux.study.jobs end-to-end",
                     description="End-to-end probes (all modules from random weights) on each task at one seed.")
    return _add_probe_job_options(p, skip=("k", "eval_split", "hidden_size", "prev_action_embed"))


def job_settings(ns: Any) -> ProbeSettings:
    """The `ProbeSettings` a probing job's options say (`probe_parser`, `end_to_end_parser`)."""
    return ProbeSettings.from_namespace(ns)


def probe_result(source: str | Path, task: str, seed: int) -> ProbeResult:
    """The (task, seed) probe result a finished run recorded: in ``run.json`` of a ``fit`` run (its
    ``probe`` summary) or in ``probe.json`` of an end-to-end job."""
    from embodied_aux.artifacts import read_json

    path = Path(source)
    if not path.is_file():
        raise UserError(f"--source: {path} does not exist (the run it belongs to has not finished)")
    data = read_json(path)
    if isinstance(data, dict) and data.get("schema") != ProbeSummary.SCHEMA and "probe" in data:  # run.json
        if data.get("probe") is None:
            raise UserError(f"--source: {path} records no probe results (the run was not probed)")
        summary = ProbeSummary.from_dict(data["probe"], where=f"{path} (probe)")
    else:
        summary = ProbeSummary.from_dict(data, where=str(path))
    for r in summary.results:
        if r.task == task and r.seed == seed:
            return r
    have = ", ".join(f"{r.task}/{r.seed}" for r in summary.results) or "none"
    raise UserError(f"--source: {path} has no {task} probe of seed {seed} (it has: {have})")


def probe_checkpoint(source: str | Path, task: str, seed: int) -> str:
    """The final weights (the ones its ``result.json`` reports) of the (task, seed) probe a
    finished run recorded (`probe_result`)."""
    r = probe_result(source, task, seed)
    if not r.checkpoint:
        raise UserError(f"--source: {source}: the {task} probe of seed {seed} records no checkpoint")
    return r.checkpoint


def evaluate(data_root: str, out: str | Path, task: str, settings: Any = None, *, source: str | None = None,
             probe_seed: int = 0, accelerator: str = "cpu", wandb: Any = None) -> Any:
    """Closed-loop evaluation (`EvaluateSettings`, default ones when None) of the probe ``source``
    recorded for (``task``, ``probe_seed``), or of the reference ``settings.policy``;
    ``evaluate.json`` in ``out`` (`embodied_aux.evaluate.run.run_evaluate`)."""
    from embodied_aux.evaluate.run import run_evaluate
    from embodied_aux.evaluate.settings import EvaluateSettings, WandbTarget

    settings = settings if settings is not None else EvaluateSettings()
    if (source is None) == (settings.policy == "probe"):
        raise UserError("--source: needed with --policy=probe (a run's run.json or probe.json), and only then")
    ckpt = probe_checkpoint(source, task, probe_seed) if source is not None else None
    res = run_evaluate(data_root, ckpt, task, settings, out_dir=out, device="cuda" if accelerator in ("gpu", "cuda") else "cpu",
                       progress=False, wandb=wandb if wandb is not None else WandbTarget())
    print(f"evaluate {settings.policy} {task}: success {res.metric('success'):.3f} SPL {res.metric('spl'):.3f} "
          f"over {len(res.episodes)} episodes in {res.wall_time_s:.0f}s", flush=True)
    return res


def evaluate_parser() -> Any:
    from embodied_aux.evaluate.settings import EvaluateSettings
    from embodied_aux.options import OptionParser, add_settings_arguments

    p = OptionParser(prog="embodied_aux.study.jobs evaluate",
                     description="Closed-loop evaluation of a finished run's probe, or of a reference policy.")
    p.add_argument("--data.root", type=str, required=True, help="the frame dataset (its dataset.json's simulator settings)")
    p.add_argument("--task", type=Literal[PROBE_TASKS], required=True)  # type: ignore[valid-type]
    p.add_argument("--source", type=str | None, default=None, help="run.json of a fit run or probe.json of an end-to-end job")
    p.add_argument("--probe_seed", type=int, default=0)
    add_settings_arguments(p, EvaluateSettings)
    p.add_argument("--accelerator", type=str, default="cpu")
    p.add_argument("--wandb.project", type=str, default="embodied-aux")
    p.add_argument("--wandb.group", type=str | None, default=None)
    p.add_argument("--wandb.name", type=str | None, default=None)
    p.add_argument("--out", type=str, required=True, help="folder of evaluate.json")
    return add_config_file(p)


def decode_parser() -> Any:
    """``embodied-aux decode``'s options (``--fit_run``: the checkpoint a finished fit run's probe froze)."""
    from embodied_aux.decode.cli import decode_parser as base

    p = base()
    p.prog = "embodied_aux.study.jobs decode"
    return p


def decode(argv: Sequence[str]) -> Any:
    """Decoding probes of a finished fit run's checkpoint (``--fit_run``), or of the untrained
    architecture (``--untrained=true``); ``decode.json`` in ``--out`` (`embodied_aux.decode.run.run_decode`)."""
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.decode.cli import settings_of
    from embodied_aux.decode.run import run_decode
    from embodied_aux.wandb_mode import WandbTarget

    a = decode_parser().parse_args(list(argv))
    if (a.fit_run is None) == (not a.untrained) or a.ckpt_path is not None:
        raise UserError("--fit_run: give a finished fit run, or --untrained=true (not both, and no --ckpt_path)")
    settings = settings_of(a)
    pretrained = None if a.fit_run is None else PretrainedAgent.load(fit_run_checkpoint(a.fit_run).resolve(), where="--fit_run: ")
    res = run_decode(pretrained, a.data.root, a.out, settings, backbone=a.backbone, backbone_args=a.backbone_args,
                     hidden_size=a.hidden_size, prev_action_embed=a.prev_action_embed, embed=a.embed,
                     wandb=WandbTarget(a.wandb.mode, a.wandb.project, a.wandb.group, a.wandb.name), log=print,
                     episode_cache=a.episode_cache)
    print(f"decode {Path(a.out).name}: {len(res.scores)} figures in {res.wall_time_s:.0f}s", flush=True)
    return res


_USAGE = ("usage: python -m embodied_aux.study.jobs end-to-end --data.root=DIR --tasks=[...] --max_frames=N --out=FILE\n"
          "       python -m embodied_aux.study.jobs probe --fit_run=DIR --data.root=DIR --tasks=[...] --max_frames=N --out=FILE\n"
          "       python -m embodied_aux.study.jobs evaluate --data.root=DIR --task=TASK (--source=RUN.json | --policy=P) --out=DIR\n"
          "       python -m embodied_aux.study.jobs bench --data.root=DIR --settings=[...] --out=FILE\n"
          "       python -m embodied_aux.study.jobs decode --data.root=DIR (--fit_run=DIR | --untrained=true) --out=DIR")


def main(argv: list[str]) -> int:
    """Run one job; a user mistake (a bad option included) is one line, ``PROG: error: ...``, exit 2,
    as the ``embodied-aux`` subcommands report theirs."""
    if not argv or argv[0] not in ("end-to-end", "probe", "evaluate", "bench", "decode"):
        print(_USAGE, file=sys.stderr)
        return 2
    try:
        if argv[0] == "bench":  # the study's bench stage (`embodied_aux.study.bench`)
            from embodied_aux.study.bench import main as bench_main

            return bench_main(argv[1:])
        if argv[0] == "decode":
            decode(argv[1:])
            return 0
        if argv[0] == "probe":
            a = probe_parser().parse_args(argv[1:])
            probe_fit_run(a.fit_run, a.data.root, a.tasks, job_settings(a), a.out)
            return 0
        if argv[0] == "evaluate":
            from embodied_aux.evaluate.settings import EvaluateSettings, WandbTarget
            from embodied_aux.options import settings_from

            e = evaluate_parser().parse_args(argv[1:])
            evaluate(e.data.root, e.out, e.task, settings_from(EvaluateSettings, e), source=e.source, probe_seed=e.probe_seed,
                     accelerator=e.accelerator, wandb=WandbTarget(project=e.wandb.project, group=e.wandb.group, name=e.wandb.name))
            return 0
        a = end_to_end_parser().parse_args(argv[1:])
        end_to_end(a.data.root, a.tasks, job_settings(a), a.out)
    except UserError as exc:
        print(f"embodied_aux.study.jobs {argv[0]}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    from embodied_aux.cpu_memory import configure_cpu_memory

    configure_cpu_memory()  # as the embodied-aux command does; a SLURM job may not inherit it
    raise SystemExit(main(sys.argv[1:]))
