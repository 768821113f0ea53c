"""Run a study's jobs: skip finished ones, isolate failures, N at a time.

Each job is an ordinary ``embodied-aux`` command (what a user would type), so a study is just a
resumable queue of them. Where they run is a launcher's business (`embodied_aux.study.launchers`):
by default subprocesses of the study, in their own process groups (stopping one stops its DataLoader
workers too), which on Linux die with the study if it is killed. The study never holds more than
``parallel`` local children and splits the CPU threads between them so two runs on two cores do not
each start two threads per op; on SLURM it submits everything and the cluster schedules.

What it says on the console (`Progress`): each job in plain words with its place in the study,
``[3/12] pretrain imitation and probe it (seed 0) ...``, then ``[3/12] done in 3 min; ~5 min left``
(an estimate from the jobs finished so far), and while a job runs, a line every `HEARTBEAT_S`
seconds. The command lines go to ``detail`` (the study log; the console too with ``--verbose``).
"""
from __future__ import annotations

import dataclasses
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from embodied_aux.atomic import atomic_write_text
from embodied_aux.cpus import usable_cpus as cpu_count
from embodied_aux.progress import shown_path
from embodied_aux.study.jobfile import read_job_status, write_job_status
from embodied_aux.study.launchers import Handle, Launcher, LocalLauncher, reap_orphan
from embodied_aux.study.job import Job

__all__ = ["HEARTBEAT_S", "Progress", "RunSummary", "describe", "run_jobs", "child_env", "cpu_count", "shown_path"]

_POLL_S = 0.2
#: Seconds between two "still running" lines of a job on the console.
HEARTBEAT_S = 60.0


@dataclass
class RunSummary:
    """What happened to each job in this invocation."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, int, Path]] = field(default_factory=list)  # name, exit code, log
    stale: list[str] = field(default_factory=list)


def child_env(parallel: int, wandb_mode: str | None, base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment of a child run: a fair share of CPU threads, the study's W&B mode."""
    env = dict(os.environ if base is None else base)
    threads = str(max(1, cpu_count() // max(1, parallel)))
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[var] = threads
    if wandb_mode:
        env["WANDB_MODE"] = wandb_mode
    env.setdefault("WANDB_SILENT", "true")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class _Interrupted(Exception):
    pass


def _write_status(job: Job, **fields_: object) -> None:
    write_job_status(job.run_dir, {"name": job.name, "kind": job.kind, "fingerprint": job.fingerprint, **fields_})


def run_jobs(
    jobs: list[Job],
    parallel: int = 1,
    wandb_mode: str | None = None,
    rerun_failed: bool = True,
    log: Callable[[str], None] = print,
    launcher: Launcher | None = None,
    detail: Callable[[str], None] | None = None,
    progress: Progress | None = None,
) -> RunSummary:
    """Run every unfinished job; return what finished, was skipped and failed.

    A job that exits non-zero, or exits zero without its result file, is failed: its log stays in its
    directory and the others go on. A job starts only once the jobs in its ``after`` list have
    finished (in this invocation or before); when one of them failed, it is reported failed unstarted. SIGINT/SIGTERM stop the running jobs and re-raise as
    `KeyboardInterrupt`, leaving finished runs in place for the next invocation. ``launcher`` says
    where the jobs run (`embodied_aux.study.launchers`; default: subprocesses of this one).
    ``log`` gets the console's lines (`Progress`: what each job does, its place, the time left);
    ``detail`` the lines for the study log only (each job's command line, its CPU time; None: dropped).
    """
    summary = RunSummary()
    note = detail or (lambda msg: None)
    if progress is None:
        progress = Progress(jobs, parallel)
    pending: list[Job] = []
    for job in jobs:
        status = read_job_status(job.run_dir)
        if status.get("status") == "running":
            reap_orphan(job, status, log)
        if job.is_finished():
            summary.skipped.append(job.name)
            at = progress.skip(job, took=status.get("wall_time_s"))
            if not job.accepts(status.get("fingerprint")):  # a fingerprint the code before config files computed is one
                summary.stale.append(job.name)
                log(f"{at} {describe(job)}: finished with a different config, skipped ({job.name}; "
                    f"delete {shown_path(job.run_dir)} to redo it)")
            else:
                log(f"{at} {describe(job)}: finished before, skipped ({job.name})")
        elif status.get("status") == "failed" and not rerun_failed:
            summary.failed.append((job.name, int(status.get("returncode", 1) or 1), job.log_path))  # type: ignore[call-overload]
            log(f"{progress.skip(job)} {describe(job)}: failed before (exit {status.get('returncode')}), skipped ({job.name}; "
                f"log {shown_path(job.log_path)})")
        else:
            pending.append(job)
    _check_after(jobs)

    if launcher is None:
        launcher = LocalLauncher(child_env(parallel, wandb_mode))
    if launcher.capacity(parallel) > parallel:  # SLURM: the queue, not the work left, decides
        progress.estimates = False
    running: dict[Handle, float] = {}
    started_at: dict[str, float] = {}
    roots = [Path.cwd() if getattr(launcher, "cwd", None) is None else Path(str(getattr(launcher, "cwd")))]

    # SIGTERM only sets a flag that the loop reads: raised from the handler, it could land inside
    # code that swallows exceptions (a finaliser, logging's lock release) and be lost.
    term: list[str] = []

    def on_signal(signum: int, frame: object) -> None:
        term.append(signal.Signals(signum).name)

    old_term = signal.getsignal(signal.SIGTERM)
    in_main = _is_main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, on_signal)
    try:
        while pending or running:
            if term:
                raise _Interrupted(term[0])
            room = launcher.capacity(parallel) - len(running)
            pending = _drop_blocked(pending, summary, log, progress)
            if pending and room > 0:
                batch = _ready(pending, summary, room)
                started = {id(j) for j in batch}
                pending = [j for j in pending if id(j) not in started]
                if not batch and not running:  # only jobs waiting on each other: cannot happen with plan_jobs
                    raise RuntimeError(f"study jobs wait on each other: {', '.join(j.name for j in pending)}")
                batch = [_resumable(job, log) for job in batch]
                for job in batch:
                    job.run_dir.mkdir(parents=True, exist_ok=True)
                    _rotate_log(job)
                    for name, text in job.files.items():
                        atomic_write_text(job.run_dir / name, text)
                for job in batch:
                    started_at[job.name] = time.time()
                for handle in launcher.start(batch):  # a refused submission raises UserError: nothing ran
                    running[handle] = time.monotonic()
                    fields_ = handle.status()
                    log(f"{progress.start(handle.job)} {describe(handle.job)} ...")
                    note(f"start {handle.job.name}: {' '.join(handle.job.command)}")
                    _write_status(handle.job, status="running", started=time.time(), pid=os.getpid(), **fields_)
                    if "job_id" in fields_:
                        log(f"{handle.job.name}: {fields_['launcher']} job {fields_['job_id']}")
            time.sleep(_POLL_S)
            if term:
                raise _Interrupted(term[0])
            for handle in list(running):
                outcome = handle.poll()
                if outcome is None:
                    ran = progress.due(handle.job)
                    if ran is not None:
                        expected = progress.expected(handle.job.name)
                        more = " (longer than expected)" if expected is not None and ran > expected else progress.left_text("; ")
                        log(f"{progress.tag(handle.job)} {describe(handle.job)}: running for {_duration(ran)}{more}")
                    continue
                job, wall = handle.job, time.monotonic() - running.pop(handle)
                code, cpu, where = outcome.returncode, outcome.cpu_s, handle.status()
                if code == 0 and job.is_finished():
                    _write_status(job, status="finished", returncode=0, wall_time_s=wall, cpu_s=cpu, **where)
                    summary.finished.append(job.name)
                    at, took = progress.finish(job, ok=True)
                    log(f"{at} done in {_duration(took)}{progress.left_text('; ')}")
                    note(f"finished {job.name} in {wall:.0f}s ({cpu:.0f} CPU-s)")
                else:
                    why = outcome.why or (f"exit {code}" if code != 0 else _missing_result(job, started_at[job.name], roots))
                    shown = job.log_path if outcome.log is None or _has_text(job.log_path) else outcome.log
                    if outcome.why and outcome.log is not None and shown != outcome.log:
                        why += f"; scheduler log {outcome.log}"
                    _write_status(job, status="failed", returncode=code or 1, wall_time_s=wall, cpu_s=cpu, **where)
                    summary.failed.append((job.name, code or 1, shown))
                    at, took = progress.finish(job, ok=False)
                    log(f"{at} FAILED {job.name} ({why}) after {_duration(took)}; log: {shown_path(shown)}{_tail(shown)}")
    except (KeyboardInterrupt, _Interrupted) as exc:
        log(f"interrupted ({exc or 'SIGINT'}): stopping {len(running)} running job(s); finished runs are kept")
        launcher.stop(list(running))
        for handle in running:
            _write_status(handle.job, status="interrupted")
        raise KeyboardInterrupt from None
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, old_term)
    return summary


class Progress:
    """Where a study's jobs stand, as the console says it: each job's place, ``[i/N]`` (the order
    the runner takes the jobs up, those finished before first, out of every job of the study), and
    the time left.

    The estimate (`left`) adds up what each unfinished job should still take and divides it among
    the jobs that run at once. A job with a ``prior`` (its expected wall seconds, from the study's
    bench: `embodied_aux.study.cli.run_study`) takes it, scaled by how the finished jobs of its kind
    did against theirs (none yet: every finished job with a prior); one without takes the mean wall
    time of its kind's finished jobs, else what its kind's jobs took when they ran before (their
    ``job.json``), else the mean of every finished job. A job skipped because it had finished
    before counts as done here, in no time, and is never averaged in as one that took none.
    Before a job has finished here there is no estimate. ``clock``: seconds (a test passes a fake one).
    """

    def __init__(self, jobs: list[Job], parallel: int = 1, priors: dict[str, float] | None = None,
                 clock: Callable[[], float] = time.monotonic, heartbeat_s: float = HEARTBEAT_S) -> None:
        self.kinds = {j.name: j.kind for j in jobs}
        self.parallel, self.priors, self.clock, self.heartbeat_s = max(1, parallel), dict(priors or {}), clock, heartbeat_s
        self.estimates = True
        self.places: dict[str, int] = {}
        self.running: dict[str, list[float]] = {}  # name -> [started, last line said]
        self.walls: dict[str, float] = {}  # the jobs that finished in this invocation
        self.before: dict[str, float] = {}  # what the jobs that finished before took then
        self.closed: set[str] = set()  # finished, failed, skipped or not started

    def tag(self, job: Job) -> str:
        """``[i/N]``; ``job`` gets its ``i`` the first time it is asked for."""
        i = self.places.setdefault(job.name, len(self.places) + 1)
        return f"[{i}/{len(self.kinds)}]"

    def skip(self, job: Job, took: object = None) -> str:
        """``job`` is done without running (finished before, or not started): its tag. ``took``: the
        wall seconds it took when it ran (its ``job.json``), a figure for its kind until one runs here."""
        self.closed.add(job.name)
        if isinstance(took, (int, float)) and took > 0:
            self.before[job.name] = float(took)
        return self.tag(job)

    def start(self, job: Job) -> str:
        now = self.clock()
        self.running[job.name] = [now, now]
        return self.tag(job)

    def finish(self, job: Job, ok: bool) -> tuple[str, float]:
        """``job`` has ended (``ok``: with its result, and its time counts): its tag and wall seconds."""
        started = self.running.pop(job.name, [self.clock()])[0]
        wall = self.clock() - started
        if ok:
            self.walls[job.name] = wall
        self.closed.add(job.name)
        return self.tag(job), wall

    def due(self, job: Job) -> float | None:
        """The seconds ``job`` has run, when its next "still running" line is due (else None)."""
        times, now = self.running.get(job.name), self.clock()
        if times is None or now - times[1] < self.heartbeat_s:
            return None
        times[1] = now
        return now - times[0]

    def expected(self, name: str) -> float | None:
        """The wall seconds job ``name`` should take (see the class docstring)."""
        kind, prior = self.kinds.get(name), self.priors.get(name)
        same = [n for n in self.walls if self.kinds.get(n) == kind]
        if prior is not None:
            scaled = [n for n in same if self.priors.get(n)] or [n for n in self.walls if self.priors.get(n)]
            return prior * sum(self.walls[n] for n in scaled) / sum(self.priors[n] for n in scaled) if scaled else prior
        if same:
            return sum(self.walls[n] for n in same) / len(same)
        before = [t for n, t in self.before.items() if self.kinds.get(n) == kind]
        if before:
            return sum(before) / len(before)
        return sum(self.walls.values()) / len(self.walls) if self.walls else None

    def left(self) -> float | None:
        """Seconds until every open job has finished; None before one finished here, or with none open."""
        open_ = [n for n in self.kinds if n not in self.closed]
        if not self.estimates or not self.walls or not open_:
            return None
        now, total = self.clock(), 0.0
        for name in open_:
            rest = self.expected(name) or 0.0
            if name in self.running:
                rest = max(0.0, rest - (now - self.running[name][0]))
            total += rest
        return total / min(self.parallel, len(open_))

    def left_text(self, sep: str = "") -> str:
        """``~N min left`` after ``sep``, or nothing without an estimate."""
        left = self.left()
        return "" if left is None else f"{sep}~{max(1, round(left / 60))} min left"


def describe(job: Job) -> str:
    """What ``job`` does, in plain words, from its kind and tags: ``pretrain imitation and probe it (seed 0)``."""
    from embodied_aux.artifacts import END_TO_END
    from embodied_aux.study.decode import UNTRAINED

    row, seed, budget, task = (job.tags.get(k) for k in ("row", "seed", "budget", "task"))
    on = f" on {budget:,} frames" if isinstance(budget, int) else ""
    of = "" if seed is None else f" (seed {seed})"
    if job.kind == "baselines":
        return "count the statistical baselines"
    if job.kind == "fit":
        return f"pretrain {row or job.name} and probe it{of}"
    if job.kind == "end_to_end":
        return f"train the end-to-end upper bound{on}{of}"
    if job.kind == "probe":
        return f"probe {row or job.name}'s frozen belief{on}{of}"
    if job.kind == "evaluate":
        what = f"the {row} policy" if seed is None else "the end-to-end model" if row == END_TO_END else f"{row}'s probe"
        return f"roll out {what} closed loop on {task}{of}"
    if job.kind == "decode":
        return f"decode what {'the untrained control' if row == UNTRAINED else row}'s belief holds{of}"
    return f"{job.kind} {job.name}"


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"


def _resumable(job: Job, log: Callable[[str], None]) -> Job:
    """A fit job that an interrupted study left with a training checkpoint resumes from it. Rerun
    from scratch, its best checkpoint would get a new name, and its probes, resumed from their own
    folders, would refuse the changed ``ckpt_path``."""
    last = job.run_dir / "checkpoints" / "last.ckpt"
    if job.kind != "fit" or not last.is_file() or any(a.startswith("--ckpt_path=") for a in job.command):
        return job
    log(f"{job.name}: resuming from {shown_path(last)}")
    return dataclasses.replace(job, command=[*job.command, f"--ckpt_path={last}"])


def _missing_result(job: Job, since: float, roots: list[Path], limit: int = 3) -> str:
    """Why a job that exited 0 failed: where its result file was expected, and the files of that
    name it wrote elsewhere (under its own folder or the directory it ran from), so that a job
    writing to the wrong place explains itself."""
    expected = job.result_path
    found = _written_since(expected.name, [job.run_dir, *roots], since, exclude=expected)
    where = f"exit 0 but no result file {expected}"
    if not found:
        return where + " (and no file of that name written elsewhere)"
    more = f" and {len(found) - limit} more" if len(found) > limit else ""
    return where + f"; it wrote {', '.join(map(str, found[:limit]))}{more} instead"


def _written_since(name: str, roots: list[Path], since: float, exclude: Path, max_entries: int = 50_000) -> list[Path]:
    """Files called ``name`` under ``roots`` modified at or after ``since`` (a bounded walk: the
    directory a study ran from may be large)."""
    found: list[Path] = []
    seen = 0
    for root in dict.fromkeys(r.resolve() for r in roots if r.is_dir()):
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = [d for d in dirnames if not d.startswith(".") and d not in ("wandb", "checkpoints", "__pycache__")]
            seen += len(filenames) + len(dirnames)
            if name in filenames:
                path = Path(dirpath) / name
                try:
                    if path.stat().st_mtime >= since - 1 and path.resolve() != exclude.resolve() and path not in found:
                        found.append(path)
                except OSError:
                    pass
            if seen > max_entries:
                return found
    return found


def _check_after(jobs: list[Job]) -> None:
    names = {j.name for j in jobs}
    for job in jobs:
        unknown = [d for d in job.after if d not in names]
        if unknown:
            raise ValueError(f"job {job.name} runs after {unknown}, which are not jobs of this study")


def _ready(pending: list[Job], summary: RunSummary, room: int) -> list[Job]:
    """The first ``room`` pending jobs, in order, whose ``after`` jobs have all finished."""
    done = set(summary.finished) | set(summary.skipped)
    return [j for j in pending if all(d in done for d in j.after)][:room]


def _drop_blocked(pending: list[Job], summary: RunSummary, log: Callable[[str], None], progress: Progress) -> list[Job]:
    """Pending jobs whose ``after`` job failed are not started: each is reported failed, with the
    failed job's log (its own ``job.json`` is left alone, so a rerun that fixes the failure runs it)."""
    failed = {name: path for name, _, path in summary.failed}
    kept = []
    for job in pending:
        cause = next((d for d in job.after if d in failed), None)
        if cause is None:
            kept.append(job)
            continue
        summary.failed.append((job.name, 1, failed[cause]))
        failed[job.name] = failed[cause]
        log(f"{progress.skip(job)} not started {job.name}: it runs after {cause}, which failed; log: {shown_path(failed[cause])}")
    return kept


def _is_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _rotate_log(job: Job) -> None:
    """Keep the log of an earlier attempt (``log.1.txt``, ...) instead of overwriting it."""
    if not job.log_path.exists():
        return
    n = 1
    while (job.run_dir / f"log.{n}.txt").exists():
        n += 1
    job.log_path.rename(job.run_dir / f"log.{n}.txt")


def _has_text(path: Path) -> bool:
    try:
        return path.stat().st_size > 0
    except OSError:
        return False


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    last = [ln for ln in text if ln.strip()][-lines:]
    return "".join(f"\n    | {ln[:200]}" for ln in last)
