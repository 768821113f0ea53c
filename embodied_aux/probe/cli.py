"""``embodied-aux probe`` and ``embodied-aux baselines`` (jsonargparse parsers, one-line errors).

Both end by saying what they made and where: the probe its acc3 and acc3_nontrivial per task with
their 95 % CIs and the folder of each run; the baselines their table and the folder it went to.

``probe`` is also every probing job of a study (`embodied_aux.study.kinds`): a learning-curve
point is ``probe --config=probe.yaml`` (``fit_run``: the checkpoint a finished fit run's main
probe froze), the end-to-end probe ``probe --config=end_to_end.yaml --end_to_end=true``; both with
``--val_split=null`` (no val pass) and ``--out`` naming the `ProbeSummary` file (``probe.json``).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from jsonargparse import ArgumentParser

from embodied_aux.artifacts import PROBE_TASKS, ProbeSummary
from embodied_aux.options import OptionParser, add_accelerator, add_config_file, add_option, add_progress, add_tasks, tasks_from
from embodied_aux.probe.settings import ProbeSettings, add_probe_arguments

if TYPE_CHECKING:
    from embodied_aux.artifacts import PretrainedAgent, ProbeResult

__all__ = ["baselines_main", "baselines_out", "probe_main", "probe_out", "probe_parser", "probe_summary"]


def probe_parser() -> ArgumentParser:
    """``embodied-aux probe``'s options: the checkpoint (or the fit run that names it), the dataset,
    the tasks, the output and one option per `ProbeSettings` field (declared there once)."""
    p = OptionParser(prog="embodied-aux probe", description="Freeze a pretraining checkpoint and train the k-step "
                       "action probe on each downstream task; writes result.json per task and ends with acc3 and "
                       "acc3_nontrivial (95% CIs over test episodes) and the folders.")
    p.add_argument("--ckpt_path", type=str | None, default=None, help="pretraining checkpoint (frozen compressor + GRU)")
    p.add_argument("--fit_run", type=str | None, default=None,
                   help="instead of --ckpt_path: a finished fit run's folder; probes the checkpoint its main probe froze "
                        "(its run.json names it), as a study's learning-curve points do")
    p.add_argument("--data.root", type=str, required=True, help="dataset folder (dataset.json + shards)")
    add_tasks(p, PROBE_TASKS, [PROBE_TASKS[0]], help="downstream tasks, each probed in turn")
    # the loader's workers: unset, chosen as fit chooses them (in-process on two cores or fewer, else one)
    add_probe_arguments(p, skip=("task", "devices", "accelerator"), defaults={"num_workers": None})
    add_accelerator(p, help="the probe Trainer's accelerator (one device)")
    p.add_argument("--out", type=str | None, default=None,
                   help="probe run folder (default: CKPT_DIR/probe/TASK-seedS); with several tasks, OUT/TASK-seedS; "
                        "a path ending in .json names the ProbeSummary of every task (probe.json, as a study's probe jobs "
                        "write it), each task's folder beside it (TASK-seedS)")
    add_progress(p, "--progress_bar", help="show Lightning's progress bar while the probe trains")
    return add_config_file(p)  # a study's probe jobs: --config=RUN_DIR/probe.yaml or end_to_end.yaml


def probe_out(out: str | None, task: str, seed: int, several: bool) -> str | None:
    """The folder of one task's probe: ``--out`` itself for one task, ``OUT/TASK-seedS`` for several
    or beside the summary file ``OUT`` names (``*.json``), None (`embodied_aux.probe.run.default_out_dir`)
    when ``--out`` is not given.

    >>> probe_out("r", "objectnav", 0, False), probe_out("r", "objectnav", 0, True), probe_out("r/probe.json", "objectnav", 1, False)
    ('r', 'r/objectnav-seed0', 'r/objectnav-seed1')
    """
    if out is None:
        return None
    if out.endswith(".json"):
        return str(Path(out).parent / f"{task}-seed{seed}")
    return str(Path(out) / f"{task}-seed{seed}") if several else out


def probe_summary(results: Sequence[ProbeResult], pretrained: PretrainedAgent | None, data_root: str,
                  settings: ProbeSettings) -> ProbeSummary:
    """The `ProbeSummary` of one command's probes (one seed, each task): the frozen checkpoint (None
    end-to-end), the dataset as given and the settings they share."""
    frozen = pretrained is not None and pretrained.path is not None and not settings.end_to_end
    return ProbeSummary(list(results), checkpoint=str(pretrained.path) if frozen else None, data_root=str(data_root),  # type: ignore[union-attr]
                        eval_split=settings.eval_split, k=settings.k, max_frames=settings.max_frames, lr=settings.lr,
                        seeds=[settings.seed], wall_time_s=round(sum(r.wall_time_s for r in results), 3))


def _pretrained(ckpt_path: str | None, fit_run: str | None) -> PretrainedAgent | None:
    """The agent ``--ckpt_path`` or ``--fit_run`` names (one of them at most), None for neither."""
    from embodied_aux.errors import OptionError

    if ckpt_path is not None and fit_run is not None:
        raise OptionError("--fit_run: give a checkpoint (--ckpt_path) or a finished fit run (--fit_run), not both")
    if ckpt_path is None and fit_run is None:
        return None
    from embodied_aux.artifacts import PretrainedAgent

    if ckpt_path is not None:
        return PretrainedAgent.load(ckpt_path, where="--ckpt_path: ")
    from embodied_aux.probe.recorded import fit_run_checkpoint

    return PretrainedAgent.load(fit_run_checkpoint(fit_run).resolve(), where="--fit_run: ")  # type: ignore[arg-type]


def probe_main(argv: Sequence[str]) -> int:
    """``embodied-aux probe (--ckpt_path=CKPT | --fit_run=RUN | --end_to_end=true) --data.root=DIR
    --tasks=[objectnav] [--out DIR | --out FILE.json]``."""
    a = probe_parser().parse_args(list(argv))
    tasks = tasks_from(a.tasks, PROBE_TASKS) or [PROBE_TASKS[0]]
    settings = ProbeSettings.from_namespace(a)
    pretrained = _pretrained(a.ckpt_path, a.fit_run)
    from embodied_aux.probe.run import run_probe

    results = []
    for task in tasks:
        res = run_probe(pretrained, a.data.root, settings.replace(task=task), out_dir=probe_out(a.out, task, settings.seed, len(tasks) > 1),
                        progress_bar=a.progress)
        results.append(res)
    if a.out is not None and a.out.endswith(".json"):
        probe_summary(results, pretrained, a.data.root, settings).to_json(a.out)  # last: a study reads it as "finished"
    source = a.ckpt_path if a.fit_run is None else f"{a.fit_run}'s checkpoint"
    what = "end-to-end probe (every module trained)" if settings.end_to_end else f"frozen probe of {source}"
    print(f"embodied-aux probe: {what}, seed {settings.seed}, on {results[0].eval_split} houses "
          "(95 % CIs over episodes):")
    for res in results:
        print(f"  {res.task}: {res.headline()}; {res.frames:,} frames in {res.wall_time_s:.0f} s")
        print(f"    folder: {res.out_dir} (result.json, checkpoints/last.ckpt)")
    if a.out is not None and a.out.endswith(".json"):
        print(f"  summary: {a.out}")
    return 0


def baselines_parser() -> ArgumentParser:
    p = OptionParser(prog="embodied-aux baselines", description="Statistical baselines of the k-step probe: move_ahead, "
                       "modal|A, modal|T, counted on the exploration trajectories, scored on the evaluation split; "
                       "writes baselines.json and baselines.md/.csv tables into a folder.")
    p.add_argument("--data.root", type=str, required=True)
    add_tasks(p, PROBE_TASKS, PROBE_TASKS, help="downstream tasks scored")
    p.add_argument("--split", type=str, default="test", help="split the baselines are scored on")
    p.add_argument("--count_split", type=str, default="train", help="split whose exploration episodes are counted")
    p.add_argument("--k", type=int, default=3)
    add_option(p, "--out", type=str | None, default=None,
               help="folder for baselines.json, baselines.md and baselines.csv (default: runs/baselines/DATASET); "
                    "a path ending in .json names the JSON file itself (the tables go beside it)")
    add_option(p, "--write", type=bool, default=True, help="--write=false: print the table, write nothing")
    return add_config_file(p)  # a study's baselines job: --config=RUN_DIR/baselines.yaml


def baselines_out(out: str | None, data_root: str) -> Path:
    """Where ``baselines`` writes its JSON: ``OUT/baselines.json``, or ``OUT`` itself when it ends in
    ``.json`` (the study names its file so); by default ``runs/baselines/DATASET/baselines.json``.

    >>> str(baselines_out(None, "data/tiny")), str(baselines_out("x", "d")), str(baselines_out("r/b.json", "d"))
    ('runs/baselines/tiny/baselines.json', 'x/baselines.json', 'r/b.json')
    """
    if out is None:
        return Path("runs") / "baselines" / Path(data_root).resolve().name / "baselines.json"
    return Path(out) if out.endswith(".json") else Path(out) / "baselines.json"


def baselines_main(argv: Sequence[str]) -> int:
    """``embodied-aux baselines --data.root=DIR [--out DIR]``: prints the table, writes it into a folder."""
    a = baselines_parser().parse_args(list(argv))
    tasks = tasks_from(a.tasks, PROBE_TASKS) or list(PROBE_TASKS)
    from embodied_aux.probe.baselines import compute_baselines, save_baselines
    from embodied_aux.probe.table import baseline_rows, results_table, write_results_table

    res = compute_baselines(a.data.root, tasks=tasks, split=a.split, k=a.k, count_split=a.count_split)
    md, _ = results_table(baseline_rows(res), tasks=tasks)
    print(md)
    if not a.write:
        print("embodied-aux baselines: wrote nothing (--write=false)")
        return 0
    out = baselines_out(a.out, a.data.root)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_baselines(res, out)  # baselines.json and the per-episode scores beside it
    md_path, csv_path = write_results_table(baseline_rows(res), out.with_suffix(""), tasks=tasks)
    print(f"embodied-aux baselines: acc3 [95 % CI over {res.split} episodes] above; wrote {out}, {md_path.name}, "
          f"{csv_path.name} and {out.stem}-episodes/ in {out.parent}")
    return 0
