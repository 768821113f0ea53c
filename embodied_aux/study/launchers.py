"""Where a study's jobs run: subprocesses of the study (``local``), SLURM jobs (``slurm``) or
submitit's executor on this machine (``submitit_local``, what the tests use in place of a cluster).

The runner (`embodied_aux.study.runner`) owns the queue: which jobs are finished, skipped or failed,
their ``job.json`` status files, log rotation, interrupts. A launcher only starts a batch of jobs,
says when each one has ended and how, and stops them. Every job is the same command line whatever
the launcher, and writes the same ``runs/NAME/log.txt``, so resuming, failure reports and W&B
grouping do not depend on where the jobs ran.

Through submitit each job is one call of `run_command` (one SLURM job; the jobs of one batch go in
as one job array). It runs the job's command as a subprocess of the SLURM task, so Lightning in that
command sees the task's ``SLURM_*`` variables: a ``fit`` job with ``--ntasks-per-node=4`` runs four
copies of the command, which Lightning's SLURM environment makes the four ranks of one DDP run.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar

from embodied_aux.atomic import atomic_write_json
from embodied_aux.cpus import usable_cpus
from embodied_aux.errors import UserError
from embodied_aux.procs import alive, die_with_parent

if TYPE_CHECKING:
    from embodied_aux.study.config import SlurmSpec, StudyConfig
    from embodied_aux.study.job import Job

__all__ = ["Outcome", "Handle", "Launcher", "LocalLauncher", "SubmititLauncher", "make_launcher", "run_logged",
           "executor_parameters", "reap_orphan", "run_command", "stop_processes", "THREAD_VARS"]

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")
#: Variables a submitted job takes from the study (everything else comes from the node it runs on).
_PASSED_VARS = THREAD_VARS + ("WANDB_MODE", "WANDB_SILENT", "PYTHONUNBUFFERED")
_STOP_GRACE_S = 10.0
_SLURM_POLL_S = 5.0


@dataclass
class Outcome:
    """How a job ended.

    Args:
        returncode: the command's exit status (non-zero also when the job never got to run it).
        cpu_s: CPU seconds of the command and its children.
        why: set when the job ended without its command's exit status (cancelled, timed out, node
            failure); replaces ``exit N`` in the failure line.
        log: a log to show when the run's own ``log.txt`` is empty (the scheduler's, for such jobs).
    """

    returncode: int
    cpu_s: float = 0.0
    why: str = ""
    log: Path | None = None


class Handle(ABC):
    """One started job."""

    job: Job

    @abstractmethod
    def poll(self) -> Outcome | None:
        """The outcome once the job has ended, else None (cheap: called every fraction of a second)."""

    @abstractmethod
    def status(self) -> dict[str, Any]:
        """Fields for ``job.json`` that let a later study find this job if this one is killed."""


class Launcher(ABC):
    """Starts and stops jobs; see the module docstring for what stays with the runner."""

    name: ClassVar[str]

    def capacity(self, parallel: int) -> int:
        """How many jobs may run at once."""
        return parallel

    @abstractmethod
    def start(self, jobs: list[Job]) -> list[Handle]:
        """Start ``jobs`` (their folders and files exist); one handle per job, in order."""

    @abstractmethod
    def stop(self, handles: list[Handle]) -> None:
        """Stop the jobs (on SIGINT/SIGTERM of the study)."""


# ------------------------------------------------------------------------------------------------ local


def _popen(command: list[str], log: Path, env: dict[str, str], cwd: Path | None, mode: str = "wb") -> subprocess.Popen[bytes]:
    """The job's command in its own process group (stopping it stops its DataLoader workers too),
    run from ``cwd`` (None: this process's directory)."""
    with log.open(mode) as fh:
        return subprocess.Popen(
            command, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, cwd=cwd,
            start_new_session=True, preexec_fn=die_with_parent if sys.platform.startswith("linux") else None,
        )


def stop_processes(procs: list[subprocess.Popen[bytes]], grace_s: float = _STOP_GRACE_S) -> None:
    """SIGTERM each process's group, then SIGKILL what is left after ``grace_s`` seconds; reaps them."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait()


class _ProcHandle(Handle):
    def __init__(self, job: Job, proc: subprocess.Popen[bytes]) -> None:
        self.job, self.proc = job, proc

    def poll(self) -> Outcome | None:
        """Exit code and CPU seconds (``wait4``: the cost that sizes budgets, independent of how busy
        the machine was; wall time is not)."""
        proc = self.proc
        if proc.returncode is not None:
            return Outcome(int(proc.returncode))
        try:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        except ChildProcessError:  # already reaped elsewhere
            proc.poll()
            return Outcome(int(proc.returncode if proc.returncode is not None else 1))
        if pid == 0:
            return None
        proc.returncode = os.waitstatus_to_exitcode(status)
        return Outcome(int(proc.returncode), usage.ru_utime + usage.ru_stime)

    def status(self) -> dict[str, Any]:
        return {"launcher": "local", "child_pid": self.proc.pid}


class LocalLauncher(Launcher):
    """Subprocesses of the study, at most ``parallel`` at a time; they die with the study (Linux).

    They run from ``cwd`` (None: the study's own directory), so a relative path in a job's command
    means what it means to the study.
    """

    name = "local"

    def __init__(self, env: dict[str, str], cwd: Path | None = None) -> None:
        self.env, self.cwd = env, cwd

    def start(self, jobs: list[Job]) -> list[Handle]:
        return [_ProcHandle(job, _popen(job.command, job.log_path, self.env, self.cwd)) for job in jobs]

    def stop(self, handles: list[Handle]) -> None:
        stop_processes([h.proc for h in handles if isinstance(h, _ProcHandle)])


# --------------------------------------------------------------------------------------------- submitit


def run_command(command: list[str], run_dir: str, env: dict[str, str], watch_pid: int | None = None,
                cwd: str | None = None) -> dict[str, Any]:
    """What a submitted job runs (on the node): the job's command, output to ``run_dir/log.txt``.

    Rank 0 writes ``log.txt`` and ``worker.json`` (host and pid, so a later study can stop a command
    this one left running); other ranks of a multi-task job write ``log.rankN.txt``. Without thread
    counts in ``env`` the command gets one thread per core it may use. ``watch_pid``: stop the
    command when that process (the study, on the same machine) is gone, as a local run would.
    ``cwd``: the directory the command runs from (the study's; None: ``run_dir``).
    Returns the exit status and CPU seconds; the study reads them from submitit's result file.
    """
    import resource

    try:
        import submitit

        rank = int(submitit.JobEnvironment().global_rank)
    except Exception:  # not inside a submitit job (called directly)
        rank = 0
    run = Path(run_dir)
    full = dict(os.environ)
    full.update(env)
    threads = str(usable_cpus())
    for var in THREAD_VARS:
        if var not in env:
            full[var] = threads
    log = run / ("log.txt" if rank == 0 else f"log.rank{rank}.txt")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = _popen(command, log, full, Path(cwd) if cwd else run, mode="ab")  # append: a requeued job keeps the first attempt's output
    if rank == 0:
        _write_json(run / "worker.json", {"host": socket.gethostname(), "pid": os.getpid(), "child_pid": proc.pid})
    if watch_pid is not None:
        threading.Thread(target=_watch, args=(watch_pid, proc), daemon=True).start()
    try:
        code = proc.wait()
    finally:  # interrupted (cancelled job): take the command and its workers down with us
        if proc.poll() is None:
            stop_processes([proc])
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"returncode": int(code), "cpu_s": cpu, "host": socket.gethostname(), "rank": rank}


def _watch(pid: int, proc: subprocess.Popen[bytes]) -> None:
    while proc.poll() is None:
        if not alive(pid):
            stop_processes([proc])
            return
        time.sleep(1.0)


def executor_parameters(spec: SlurmSpec, trainer: dict[str, Any], kind: str, name: str) -> dict[str, Any]:
    """``AutoExecutor.update_parameters`` arguments for one kind of job.

    ``fit`` jobs get the full request (nodes, a task per device, the GPUs); the end-to-end probes,
    budget probes (``probe``) and baselines are one process each and get one task on one node and
    at most one GPU.
    """
    devices = trainer.get("devices")
    if kind == "fit":
        tasks = spec.tasks_per_node or (devices if isinstance(devices, int) and devices > 0 else 1)
        nodes, gpus = spec.nodes, spec.gpus_per_node
    else:
        tasks, nodes, gpus = 1, 1, (min(1, spec.gpus_per_node) if spec.gpus_per_node else None)
    params: dict[str, Any] = {
        "name": spec.job_name or name,
        "timeout_min": spec.timeout_min,
        "nodes": nodes,
        "tasks_per_node": tasks,
        "gpus_per_node": gpus,
        "cpus_per_task": spec.cpus_per_task,
        "mem_gb": spec.mem_gb,
        "slurm_partition": spec.partition,
        "slurm_array_parallelism": spec.array_parallelism,
        "slurm_setup": list(spec.setup) or None,
        "slurm_additional_parameters": dict(spec.additional_parameters) or None,
    }
    return {k: v for k, v in params.items() if v is not None}


class _SubmititHandle(Handle):
    def __init__(self, job: Job, sjob: Any, launcher: str, every_s: float = 0.0) -> None:
        self.job, self.sjob, self.launcher = job, sjob, launcher
        self.every_s, self._next = every_s, 0.0

    def poll(self) -> Outcome | None:
        now = time.monotonic()
        if now < self._next:  # on SLURM, do not stat a shared filesystem for every job 5 times a second
            return None
        self._next = now + self.every_s
        try:
            if not self.sjob.done():
                return None
        except Exception:  # the scheduler did not answer this time (sacct hiccup); ask again later
            return None
        from submitit.core.utils import FailedJobError, UncompletedJobError

        stderr, where = self._stderr(), f"{self.launcher} job {self.sjob.job_id}"
        try:
            results = self.sjob.results()
        except UncompletedJobError:  # ended without our function returning: cancelled, timed out, killed
            return Outcome(1, why=f"{where} ended without a result, state {_safe_state(self.sjob)}", log=stderr)
        except FailedJobError as exc:  # `run_command` itself raised (on the node, before the command ran)
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            return Outcome(1, why=f"{where} failed: {(lines[-1] if lines else 'no message')[:200]}", log=stderr)
        except Exception as exc:
            return Outcome(1, why=f"{where}: {type(exc).__name__}: {str(exc).strip()[:200]}", log=stderr)
        results = [r for r in results if isinstance(r, dict)]
        code = next((int(r["returncode"]) for r in results if int(r.get("returncode", 1)) != 0), 0) if results else 1
        return Outcome(code, float(sum(r.get("cpu_s", 0.0) for r in results)), log=stderr)

    def _stderr(self) -> Path | None:
        try:
            return Path(self.sjob.paths.stderr)
        except Exception:
            return None

    def status(self) -> dict[str, Any]:
        return {"launcher": self.launcher, "job_id": str(self.sjob.job_id), "submitit_log": str(self._stderr() or "")}


def _safe_state(sjob: Any) -> str:
    try:
        return str(sjob.state)
    except Exception:
        return "UNKNOWN"


class SubmititLauncher(Launcher):
    """Jobs through submitit: on SLURM (``cluster="slurm"``) or on this machine (``"local"``).

    Each batch the runner starts goes in as one submission per kind of job, a job array on SLURM.
    ``submitit_local`` runs ``parallel`` jobs at once like ``local`` and splits the threads the same
    way (the same numbers on CPU); SLURM runs what the cluster lets through.
    """

    def __init__(self, cluster: str, spec: SlurmSpec, trainer: dict[str, Any], folder: Path, name: str,
                 env: dict[str, str], parallel: int = 1, cwd: Path | None = None) -> None:
        self.cluster, self.spec, self.trainer, self.folder = cluster, spec, trainer, folder
        self.job_name, self.env, self.parallel = name, env, parallel
        self.cwd = str(cwd) if cwd is not None else None
        self.name = "slurm" if cluster == "slurm" else "submitit_local"  # type: ignore[misc]
        self._executors: dict[str, Any] = {}

    def capacity(self, parallel: int) -> int:
        return 1 << 30 if self.cluster == "slurm" else parallel

    def executor(self, kind: str) -> Any:
        """The `submitit.AutoExecutor` for ``fit`` jobs or for single-process jobs (made once)."""
        key = "fit" if kind == "fit" else "single"
        if key not in self._executors:
            import submitit

            params = executor_parameters(self.spec, self.trainer, key, self.job_name)
            if self.cluster == "local":  # no SLURM variables here: Lightning starts its own DDP processes
                params.update(nodes=1, tasks_per_node=1)
            ex = submitit.AutoExecutor(folder=self.folder, cluster=self.cluster)
            ex.update_parameters(**params)
            self._executors[key] = ex
        return self._executors[key]

    def start(self, jobs: list[Job]) -> list[Handle]:
        watch = os.getpid() if self.cluster == "local" else None
        by_kind: dict[str, list[Job]] = {}
        for job in jobs:
            by_kind.setdefault("fit" if job.kind == "fit" else "single", []).append(job)
        handles: dict[str, Handle] = {}
        for kind, group in by_kind.items():
            ex = self.executor(kind)
            try:
                with ex.batch():
                    sjobs = [ex.submit(run_command, list(j.command), str(j.run_dir), dict(self.env), watch, self.cwd) for j in group]
            except Exception as exc:
                self.stop(list(handles.values()))  # what this batch submitted before: nobody would watch it
                line = next((ln.strip() for ln in str(exc).splitlines() if ln.strip() and "Traceback" not in ln), "")
                raise UserError(f"launcher={self.name}: could not submit {len(group)} job(s) "
                                f"({type(exc).__name__}: {line[:300]}); see {self.folder}") from None
            for j, s in zip(group, sjobs):
                if self.cluster == "local":  # submitit waits 15 s for a missing result file (for NFS); not here
                    s._results_timeout_s = 1
                handles[j.name] = _SubmititHandle(j, s, self.name, every_s=_SLURM_POLL_S if self.cluster == "slurm" else 0.0)
        return [handles[j.name] for j in jobs]

    def stop(self, handles: list[Handle]) -> None:
        sub = [h for h in handles if isinstance(h, _SubmititHandle)]
        for h in sub:
            if self.cluster == "local":  # the command first, with the same grace as a local run
                _stop_worker(h.job.run_dir)
            try:
                h.sjob.cancel(check=False)
            except Exception:
                pass
        if self.cluster == "local":
            deadline = time.monotonic() + _STOP_GRACE_S
            while time.monotonic() < deadline and not all(_done(h.sjob) for h in sub):
                time.sleep(0.1)


def _done(sjob: Any) -> bool:
    try:
        return bool(sjob.done())
    except Exception:
        return True


def make_launcher(cfg: StudyConfig, out: Path, env: dict[str, str], cwd: Path | None = None) -> Launcher:
    """The launcher ``cfg.launcher`` names. ``env`` is the local runs' environment (`child_env`);
    ``cwd`` the directory every job runs from (default: this process's, the study's)."""
    cwd = Path.cwd() if cwd is None else cwd
    if cfg.launcher == "local":
        return LocalLauncher(env, cwd)
    passed = {k: env[k] for k in _PASSED_VARS if k in env}
    if cfg.launcher == "slurm":
        missing = [exe for exe in ("sbatch", "srun") if shutil.which(exe) is None]
        if missing:
            raise UserError(f"launcher: slurm needs {' and '.join(missing)} on PATH (run the study on a SLURM login node, "
                            "or use --launcher=submitit_local to try it on this machine)")
        passed = {k: v for k, v in passed.items() if k not in THREAD_VARS}  # threads follow the node's cores
        cluster = "slurm"
    else:
        cluster = "local"
    folder = Path(cfg.slurm.folder) if cfg.slurm.folder else out / "submitit"
    return SubmititLauncher(cluster, cfg.slurm, dict(cfg.trainer), folder, f"ea-{cfg.name}", passed, cfg.parallel, cwd)


# ------------------------------------------------------------------------------ the study's own stages


def run_logged(command: list[str], log_path: Path, log: Callable[[str], None], echo: str, every_s: float = 10.0,
                env: dict[str, str] | None = None) -> int:
    """Run ``command`` with its output in ``log_path``, passing its progress lines (those starting
    with ``echo``) to ``log`` at most every ``every_s`` seconds, and the last one at the end.
    ``env``: the child's environment (None: this process's).

    The child has its own process group and dies with the study (even a SIGKILLed one); an
    interrupt of the study (SIGINT, or SIGTERM turned into one) stops the group before it goes on.
    """
    import threading

    last: list[str] = []

    def pump(stream: Any, fh: Any) -> None:
        shown = 0.0
        for raw in iter(stream.readline, b""):
            fh.write(raw)
            fh.flush()
            text = raw.decode(errors="replace").strip()
            if text.startswith(echo):
                last[:] = [text]
                if time.monotonic() - shown >= every_s:
                    shown = time.monotonic()
                    log(text)
                    last.clear()

    with log_path.open("wb") as fh:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                start_new_session=True, preexec_fn=die_with_parent if sys.platform.startswith("linux") else None)
        reader = threading.Thread(target=pump, args=(proc.stdout, fh), daemon=True)
        reader.start()
        try:
            code = proc.wait()
        except BaseException:  # interrupted: take make-data and its workers down first
            stop_processes([proc])
            raise
        finally:
            reader.join(timeout=5)
            if proc.stdout is not None:
                proc.stdout.close()
    if last:
        log(last[0])
    return code


# ------------------------------------------------------------------------------ what a killed study left


def reap_orphan(job: Job, status: dict[str, Any], log: Callable[[str], None]) -> None:
    """Stop what a killed study left running for ``job`` (its lock is gone, so nobody owns it).

    Without this a resumed study could start the same run in the same directory while the old one
    is still writing there. ``job.json`` says which launcher started it: a local child is stopped by
    pid, a ``submitit_local`` one by the pid in its ``worker.json``, a SLURM job with ``scancel``.
    A pid is trusted only if its command line names the job's directory.
    """
    launcher = status.get("launcher", "local")
    if launcher == "slurm":
        job_id = status.get("job_id")
        if not job_id:
            return
        if shutil.which("scancel") is None:
            log(f"{job.name}: SLURM job {job_id} of an earlier study may still be running (no scancel here to stop it)")
            return
        log(f"{job.name}: cancelling SLURM job {job_id} left by an earlier study")
        subprocess.call(["scancel", str(job_id)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return
    if launcher == "submitit_local":
        _stop_worker(job.run_dir, log, job.name)
        return
    pid = status.get("child_pid")
    if isinstance(pid, int):
        _kill_group(pid, str(job.run_dir), log, job.name)


def _stop_worker(run_dir: Path, log: Callable[[str], None] | None = None, name: str = "") -> None:
    try:
        worker = json.loads((run_dir / "worker.json").read_text())
    except (OSError, ValueError):
        return
    pid = worker.get("child_pid") if isinstance(worker, dict) else None
    if isinstance(pid, int) and worker.get("host") == socket.gethostname():
        _kill_group(pid, str(run_dir), log, name)


def _kill_group(pid: int, run_dir: str, log: Callable[[str], None] | None, name: str) -> None:
    if not _cmdline_mentions(pid, run_dir):
        return
    if log is not None:
        log(f"{name}: stopping process {pid} left running by an earlier study")
    for sig, wait_s in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and _cmdline_mentions(pid, run_dir):
            time.sleep(0.1)
        if not _cmdline_mentions(pid, run_dir):
            return


def _cmdline_mentions(pid: int, text: str) -> bool:
    """Whether ``pid`` runs (`alive`: a zombie has finished) a command line that mentions ``text``."""
    if not alive(pid):
        return False
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return text.encode() in raw


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_json(path, data, indent=None, sort_keys=False)
