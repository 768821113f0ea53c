"""``embodied-aux study`` (run a sweep, resumably) and ``embodied-aux report DIR`` (rebuild its report).

::

    embodied-aux study --config configs/study/smoke.yaml --out runs/smoke
    embodied-aux study --config configs/study/small.yaml --seeds=[0] --parallel 2
    embodied-aux study --config configs/study/small.yaml --launcher=slurm --slurm.partition=gpu --slurm.gpus_per_node=1
    embodied-aux report runs/smoke
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

from embodied_aux.atomic import atomic_write_text
from embodied_aux.data.schema import TASKS
from embodied_aux.errors import UserError
from embodied_aux.procs import alive
from embodied_aux.study.config import StudyConfig, load_saved_config, validate_config
from embodied_aux.study.launchers import run_logged
from embodied_aux.study.runner import describe, shown_path

__all__ = ["study_main", "report_main", "make_data_argv", "parse_study_args", "run_parsed_study", "run_study",
           "with_absolute_paths"]


def _study_parser(prog: str = "embodied-aux study") -> Any:
    from jsonargparse import ActionConfigFile

    from embodied_aux.options import OptionParser

    parser = OptionParser(prog=prog, description="Pretrain and probe every objective x seed of a study config; resumable.")
    parser.add_argument("--config", action=ActionConfigFile, help="study YAML (configs/study/*.yaml)")
    parser.add_class_arguments(StudyConfig, None, as_group=False)
    parser.list_aliases["--task"] = "--tasks"  # as every subcommand spells it: --task=objectnav, --tasks=a,b
    parser.add_argument("--dry_run", type=bool, default=False, help="write study.yaml and run configs, run nothing")
    parser.add_argument("--no_report", type=bool, default=False, help="skip results.csv/report.md/W&B at the end")
    parser.add_argument("--verbose", type=bool, default=False,
                        help="print each job's command line on the console too (the study log always has them)")
    # a study folder's study.yaml records the folders it resolved (`_study_dump`); given back as --config, they are
    # ignored: the study resolves them again from data.root and out
    for key in _RESOLVED:
        parser.add_argument(f"--{key}", type=Optional[str], default=None, help="recorded in study.yaml; ignored when read back")
    return parser


_RESOLVED = ("resolved_data_root", "resolved_run_root")


def parse_study_args(argv: list[str], prog: str = "embodied-aux study") -> tuple[StudyConfig, dict[str, Any]]:
    """Parse ``embodied-aux study`` arguments into a `StudyConfig` (types checked) and the extra flags."""
    parser = _study_parser(prog)
    ns = parser.parse_args(argv)  # a mistake: one OptionError line, as every subcommand's
    extras = {"dry_run": bool(ns.pop("dry_run")), "no_report": bool(ns.pop("no_report")), "verbose": bool(ns.pop("verbose"))}
    ns.pop("config", None)
    for key in _RESOLVED:
        ns.pop(key, None)
    init = parser.instantiate(ns)
    fields = {f.name for f in dataclasses.fields(StudyConfig)}
    cfg = StudyConfig(**{k: getattr(init, k) for k in fields})
    return cfg, extras


def _known_losses() -> set[str]:
    from embodied_aux.losses.registry import discover_losses

    return set(discover_losses())


class _StudyLock:
    """One live study per folder: two writing the same run directories would corrupt both."""

    def __init__(self, out: Path) -> None:
        self.path = out / ".study.lock"

    def __enter__(self) -> "_StudyLock":
        if self.path.exists():
            try:
                pid = int(self.path.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and alive(pid):
                raise UserError(f"{self.path.parent}: another study is running here (pid {pid}); wait for it or stop it")
        atomic_write_text(self.path, str(os.getpid()), what="study lock")
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.path.unlink()
        except OSError:
            pass


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises `KeyboardInterrupt` while the study runs (main thread only), so that every stage
    (data generation, embedding, the jobs) stops its children and the study exits 130 with its
    resume line, as on Ctrl-C. The runner installs its own handler around the jobs."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def make_data_argv(cfg: StudyConfig, root: Path) -> list[str]:
    """The ``make-data`` command that builds the study's dataset: every task a row pretrains or is
    probed on, in the simulator's order (so a study of the default tasks makes the default dataset)."""
    wanted = {t for o in cfg.objectives for t in o.pretrain_tasks} | set(cfg.tasks) | {"explore"}
    tasks = [t for t in TASKS if t in wanted]
    return ["make-data", f"--preset={cfg.data.preset}", f"--out={root}", f"--tasks=[{','.join(tasks)}]"]


def check_data_tasks(cfg: StudyConfig, root: Path) -> None:
    """A dataset the study reuses must hold every task a row pretrains or is probed on: a row whose
    trajectories are missing would only fail when its turn comes, hours into the study."""
    from embodied_aux.data.shards import read_dataset_info

    have = list(read_dataset_info(root).get("tasks") or [])
    need: dict[str, list[str]] = {}
    for o in cfg.objectives:
        for t in o.pretrain_tasks:
            need.setdefault(t, []).append(o.display_label())
    for t in cfg.tasks:
        need.setdefault(t, []).append("the probes")
    missing = [t for t in TASKS if t in need and t not in have]
    if missing:
        who = "; ".join(f"{t} ({', '.join(need[t])})" for t in missing)
        hint = ("move it away and the study generates one with every task (data.preset), or "
                if cfg.data.preset else "") + "remake it with 'embodied-aux make-data --tasks=[...]'"
        raise UserError(f"data.root: {root} has no {', '.join(missing)} trajectories, which the study needs: {who}; "
                        f"it holds {', '.join(have) or 'no task'}; {hint}")


def _ensure_data(cfg: StudyConfig, out: Path, prefix: list[str], log: Callable[[str], None],
                 detail: Callable[[str], None] | None = None) -> Path:
    """The dataset folder; generated with ``make-data --preset`` when missing and a preset is set
    (its command line to ``detail``, the study log)."""
    root = Path(cfg.data.root) if cfg.data.root else out / "data"
    if (root / "dataset.json").exists():
        check_data_tasks(cfg, root)
        return root.resolve()
    if cfg.data.preset is None:
        raise UserError(f"data.root: {root} has no dataset.json; point --data.root at a dataset or set --data.preset")
    root.parent.mkdir(parents=True, exist_ok=True)
    log_path = out / "make-data.log"
    argv = make_data_argv(cfg, root)
    log(f"data: generating the {cfg.data.preset!r} dataset into {shown_path(root)} (log {shown_path(log_path)})")
    (detail or log)(f"data: {' '.join(prefix + argv)}")
    t0 = time.monotonic()
    code = run_logged(prefix + argv, log_path, log, echo="make-data")
    if code != 0 or not (root / "dataset.json").exists():
        tail = log_path.read_text(errors="replace").strip().splitlines()[-1:] if log_path.exists() else []
        raise UserError(f"data.preset: make-data failed (exit {code}); see {log_path}" + (f": {tail[0][:200]}" if tail else ""))
    log(f"data: done in {time.monotonic() - t0:.0f}s")
    return root.resolve()


def _feature_root(cfg: StudyConfig, data_root: Path, dry_run: bool, log: Callable[[str], None]) -> Path:
    """What every run reads: the cached features of the study's backbone (embedded once, here, before
    any run starts, so parallel runs never race to build it), or the data itself."""
    if not cfg.embed:
        return data_root
    from embodied_aux.backbones.cache import feature_cache_path, resolve_data_root  # imports torch: only when needed

    if not dry_run:
        return resolve_data_root(data_root, cfg.backbone, cfg.backbone_args, embed=True, log=log)
    if not (data_root / "dataset.json").is_file() or cfg.backbone == "precomputed":
        return data_root
    from embodied_aux.data.shards import read_dataset_info

    if read_dataset_info(data_root).get("storage", "frames") != "frames":
        return data_root
    return feature_cache_path(data_root, cfg.backbone, cfg.backbone_args)


def _study_dump(cfg: StudyConfig, data_root: Path | None, run_root: Path | None = None) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    d["resolved_data_root"] = str(data_root) if data_root else None
    d["resolved_run_root"] = str(run_root or data_root) if data_root else None
    d["objectives"] = [{**o, "label": cfg.objectives[i].display_label()} for i, o in enumerate(d["objectives"])]
    for section in ("evaluate", "decode"):  # a study without the section records what it did before the section existed
        if d.get(section) is None:
            d.pop(section, None)
    return d


def with_absolute_paths(cfg: StudyConfig, cwd: Path | None = None) -> StudyConfig:
    """``cfg`` with its own folders (``out``, ``data.root``, ``slurm.folder``) made absolute against ``cwd``.

    Why: the study resolves them once, when it starts, so every path it hands a job (run folders,
    configs, result files, the dataset) names the same file whatever the job's working directory.
    Every other relative path of the config (a weights file in ``backbone_args``, a ``runner``
    script) keeps its meaning because the jobs run from the directory the study was started in
    (`embodied_aux.study.launchers.make_launcher`).
    """
    base = Path.cwd() if cwd is None else cwd

    def absolute(path: str | None) -> str | None:
        return None if path is None else str(Path(os.path.abspath(base / Path(path).expanduser())))

    return dataclasses.replace(cfg, out=str(absolute(cfg.out)),
                               data=dataclasses.replace(cfg.data, root=absolute(cfg.data.root)),
                               slurm=dataclasses.replace(cfg.slurm, folder=absolute(cfg.slurm.folder)))


def run_study(cfg: StudyConfig, dry_run: bool = False, report: bool = True, log: Callable[[str], None] | None = None,
              verbose: bool = False) -> int:
    """Run (or resume) a study and write its report; 0 when every run finished, 1 when some failed.

    Relative folders of ``cfg`` are read against the current directory, once (`with_absolute_paths`);
    the jobs run from that directory too. ``log`` gets the console's lines (default: printed); the
    study log (``OUT/study.log``) gets them too, and the command lines, which ``verbose`` also
    sends to ``log``.
    """
    import yaml

    from embodied_aux.study.bench import ensure_bench, expected_cpu_s
    from embodied_aux.study.cost import COST_HEADER, TARGETS, record_stage, study_cost
    from embodied_aux.study.launchers import make_launcher
    from embodied_aux.study.plan import plan_jobs, runner_prefix, write_plan
    from embodied_aux.study.report import build_report, log_to_wandb, resolve_wandb_mode
    from embodied_aux.study.jobfile import read_job_status
    from embodied_aux.study.runner import Progress, child_env, run_jobs

    cfg = with_absolute_paths(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    logfile = out / "study.log"

    def _log(msg: str, console: bool = True) -> None:
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}"
        with logfile.open("a") as fh:
            fh.write(line + "\n")
        if console or verbose:
            (log or (lambda m: print(m, flush=True)))(f"study {cfg.name}: {msg}")

    def _detail(msg: str) -> None:
        _log(msg, console=False)

    prefix = runner_prefix(cfg)
    mode = resolve_wandb_mode(cfg.wandb.mode)
    launcher = None if dry_run else make_launcher(cfg, out, child_env(cfg.parallel, mode))  # no sbatch: fail first
    with _StudyLock(out), _sigterm_interrupts():
        _log(f"begin (pid {os.getpid()}): {len(cfg.objectives)} objectives x {len(cfg.seeds)} seeds, baselines "
             f"{', '.join(cfg.baselines) or 'none'}, launcher {cfg.launcher}"
             f"{'' if cfg.launcher == 'slurm' else f', parallel {cfg.parallel}'}, out {shown_path(out)}")
        if dry_run:
            data_root = Path(cfg.data.root) if cfg.data.root else out / "data"
            if (data_root / "dataset.json").exists():
                check_data_tasks(cfg, data_root)
        else:
            with record_stage(out, "data"):
                data_root = _ensure_data(cfg, out, prefix, _log, _detail)
        with record_stage(out, "embed") if not dry_run else contextlib.nullcontext():
            run_root = _feature_root(cfg, data_root, dry_run, _log)
        atomic_write_text(out / "study.yaml", yaml.safe_dump(_study_dump(cfg, data_root, run_root), sort_keys=False))
        jobs = plan_jobs(cfg, out, run_root, frames_root=data_root)
        write_plan(out, jobs)  # what every later reader takes the names, folders and fingerprints from
        if dry_run:
            for i, job in enumerate(jobs, 1):
                job.run_dir.mkdir(parents=True, exist_ok=True)
                for name, text in job.files.items():
                    atomic_write_text(job.run_dir / name, text)
                state = "to run"
                if job.is_finished():
                    recorded = read_job_status(job.run_dir).get("fingerprint")
                    state = "finished" if job.accepts(recorded) else "finished, with a different config"
                _log(f"plan [{i}/{len(jobs)}] {describe(job)}: {state} ({job.name})")
                _detail(f"plan {job.name}: {' '.join(job.command)}")
            return 0
        env = child_env(cfg.parallel, mode)
        bench = None
        if cfg.launcher != "slurm":  # the bench's figures are this machine's; SLURM jobs run on other nodes
            with record_stage(out, "bench"):
                bench = ensure_bench(cfg, out, run_root, jobs, env, _log)
        # what the console expects of each training job: the bench's CPU-seconds on the jobs' threads,
        # at the utilization the jobs are asked to reach (the estimate scales it by the finished ones)
        threads, util = max(1, int(env.get("OMP_NUM_THREADS") or 1)), min(TARGETS["utilization"].values())
        priors = {name: cpu / threads / util for name, cpu in expected_cpu_s(cfg, jobs, bench).items()}
        t0 = time.monotonic()
        summary = run_jobs(jobs, parallel=cfg.parallel, wandb_mode=mode, rerun_failed=cfg.rerun_failed, log=_log,
                           launcher=launcher, detail=_detail, progress=Progress(jobs, cfg.parallel, priors))
        _log(f"runs: {len(summary.finished)} finished now, {len(summary.skipped)} already finished, "
             f"{len(summary.failed)} failed, in {time.monotonic() - t0:.0f}s")
        for name, code, path in summary.failed:
            _log(f"failed: {name} (exit {code}), log {shown_path(path)}")
        cost = study_cost(out)
        for row in cost.table():  # per job kind: the study log's and the report's, not the console's
            _detail("cost: " + "  ".join(f"{h}={v}" for h, v in zip(COST_HEADER, row)))
        for line in cost.summary_lines():
            _log("cost: " + line)
        _log(f"cost: per job kind in {shown_path(logfile)} and the report's Cost section")
        if report:
            res = build_report(out)
            _log(f"report: {shown_path(out / 'report.md')}, {shown_path(out / 'results.csv')} ({len(res.rows)} rows)")
            try:
                wdir = log_to_wandb(out, res, cfg.wandb.project, cfg.group, mode)
                if wdir:
                    _log(f"W&B ({mode}): summary table and chart logged to group {cfg.group!r} ({shown_path(wdir)})")
            except Exception as exc:  # the report on disk is what matters; W&B trouble must not lose it
                _log(f"W&B logging failed ({type(exc).__name__}: {exc}); the report on disk is complete")
    return 1 if summary.failed else 0


def study_main(argv: list[str]) -> int:
    """``embodied-aux study --config configs/study/NAME.yaml [--data.root=DIR] [--out DIR] [--parallel N] ...``"""
    cfg, extras = parse_study_args(argv)
    return run_parsed_study(cfg, extras)


def run_parsed_study(cfg: StudyConfig, extras: dict[str, Any], log: Callable[[str], None] | None = None,
                     command: str = "embodied-aux study") -> int:
    """What ``embodied-aux study`` does once its options are parsed (``make demo`` runs its study
    through here too): check the config, run or resume it; 130 when interrupted."""
    validate_config(cfg, None if cfg.runner else _known_losses())
    try:
        return run_study(cfg, dry_run=extras["dry_run"], report=not extras["no_report"], log=log, verbose=bool(extras.get("verbose")))
    except KeyboardInterrupt:
        print(f"{command}: interrupted; rerun the same command to resume ({cfg.out})", file=sys.stderr)
        return 130


def report_main(argv: list[str]) -> int:
    """``embodied-aux report DIR [--wandb.mode=offline|online|disabled]``: rebuild from finished runs."""
    from embodied_aux.options import OptionParser, add_wandb_mode
    from embodied_aux.study.report import build_report, log_to_wandb

    parser = OptionParser(prog="embodied-aux report",
                          description="Rebuild results.csv, report.md and the chart of a study folder; log them to W&B.")
    parser.add_argument("dir", metavar="DIR", type=str, help="the study's --out folder")
    add_wandb_mode(parser, help="default: the study's")
    ns = parser.parse_args(argv)
    out = Path(ns.dir)
    if not out.is_dir():
        raise UserError(f"DIR: {out} is not a folder")
    res = build_report(out)
    print(f"report: {out / 'report.md'} ({len(res.rows)} rows, {len(res.incomplete)} runs without results)")
    cfg = load_saved_config(out)[0]
    group, mode = cfg.group, ns.wandb.mode or cfg.wandb.mode
    try:
        wdir = log_to_wandb(out, res, cfg.wandb.project, group, mode)
        if wdir:
            print(f"W&B: logged to group {group!r} ({wdir})")
    except Exception as exc:
        print(f"W&B logging failed ({type(exc).__name__}: {exc}); the report on disk is complete", file=sys.stderr)
    return 0
