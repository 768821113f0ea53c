"""Run a study's jobs as subprocesses: skip finished ones, isolate failures, N at a time.

Each job is an ordinary ``embodied-aux`` command (what a user would type), so a study is just a
resumable queue of them. Children get their own process group (stopping one stops its DataLoader
workers too) and, on Linux, die with the study if it is killed. The study never holds more than
``parallel`` children and splits the CPU threads between them so two runs on two cores do not each
start two threads per op.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from embodied_aux.study.plan import Job

__all__ = ["RunSummary", "run_jobs", "child_env", "cpu_count"]

_POLL_S = 0.2


@dataclass
class RunSummary:
    """What happened to each job in this invocation."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, int, Path]] = field(default_factory=list)  # name, exit code, log
    stale: list[str] = field(default_factory=list)


def cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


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


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask Linux to SIGTERM this child if the study process dies (even by SIGKILL)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except Exception:
        pass


class _Interrupted(Exception):
    pass


def _stop(procs: list[subprocess.Popen[bytes]], grace_s: float = 10.0) -> None:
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


def _write_status(job: Job, **fields_: object) -> None:
    path = job.run_dir / "job.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"name": job.name, "kind": job.kind, "fingerprint": job.fingerprint, **fields_}, indent=2))
    tmp.replace(path)


def _read_status(job: Job) -> dict[str, object]:
    try:
        data = json.loads((job.run_dir / "job.json").read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def run_jobs(
    jobs: list[Job],
    parallel: int = 1,
    wandb_mode: str | None = None,
    rerun_failed: bool = True,
    log: Callable[[str], None] = print,
) -> RunSummary:
    """Run every unfinished job; return what finished, was skipped and failed.

    A job that exits non-zero, or exits zero without its result file, is failed: its log stays in its
    directory and the others go on. SIGINT/SIGTERM stop the running children and re-raise as
    `KeyboardInterrupt`, leaving finished runs in place for the next invocation.
    """
    summary = RunSummary()
    pending: list[Job] = []
    for job in jobs:
        status = _read_status(job)
        if status.get("status") == "running":
            _reap_orphan(job, status, log)
        if job.is_finished():
            summary.skipped.append(job.name)
            if status.get("fingerprint") not in (None, job.fingerprint):
                summary.stale.append(job.name)
                log(f"skip {job.name}: finished with a different config (delete {job.run_dir} to redo it)")
            else:
                log(f"skip {job.name}: finished")
        elif status.get("status") == "failed" and not rerun_failed:
            summary.failed.append((job.name, int(status.get("returncode", 1) or 1), job.log_path))  # type: ignore[call-overload]
            log(f"skip {job.name}: failed before (exit {status.get('returncode')}); see {job.log_path}")
        else:
            pending.append(job)

    env = child_env(parallel, wandb_mode)
    running: dict[subprocess.Popen[bytes], tuple[Job, float]] = {}

    def on_signal(signum: int, frame: object) -> None:
        raise _Interrupted(signal.Signals(signum).name)

    old_term = signal.getsignal(signal.SIGTERM)
    in_main = _is_main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, on_signal)
    try:
        while pending or running:
            while pending and len(running) < parallel:
                job = pending.pop(0)
                job.run_dir.mkdir(parents=True, exist_ok=True)
                _rotate_log(job)
                for name, text in job.files.items():
                    (job.run_dir / name).write_text(text)
                _write_status(job, status="running", started=time.time(), pid=os.getpid())
                log(f"start {job.name}: {' '.join(job.command)}")
                with job.log_path.open("wb") as fh:
                    proc = subprocess.Popen(
                        job.command, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                        env=env, cwd=job.run_dir, start_new_session=True,
                        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
                    )
                running[proc] = (job, time.monotonic())
                _write_status(job, status="running", started=time.time(), pid=os.getpid(), child_pid=proc.pid)
            time.sleep(_POLL_S)
            for proc, code, cpu in _reap(list(running)):
                job, t0 = running.pop(proc)
                wall = time.monotonic() - t0
                if code == 0 and job.is_finished():
                    _write_status(job, status="finished", returncode=0, wall_time_s=wall, cpu_s=cpu)
                    summary.finished.append(job.name)
                    log(f"finished {job.name} in {wall:.0f}s ({cpu:.0f} CPU-s)")
                else:
                    why = f"exit {code}" if code != 0 else "exit 0 but no result file"
                    _write_status(job, status="failed", returncode=code or 1, wall_time_s=wall, cpu_s=cpu)
                    summary.failed.append((job.name, code or 1, job.log_path))
                    log(f"FAILED {job.name} ({why}) after {wall:.0f}s; log: {job.log_path}{_tail(job.log_path)}")
    except (KeyboardInterrupt, _Interrupted) as exc:
        log(f"interrupted ({exc or 'SIGINT'}): stopping {len(running)} running job(s); finished runs are kept")
        _stop(list(running))
        for job, _ in running.values():
            _write_status(job, status="interrupted")
        raise KeyboardInterrupt from None
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, old_term)
    return summary


def _reap(procs: list[subprocess.Popen[bytes]]) -> list[tuple[subprocess.Popen[bytes], int, float]]:
    """Children that exited, with exit code and CPU seconds (``wait4``: the cost that sizes budgets,
    independent of how busy the machine was; wall time is not)."""
    done = []
    for proc in procs:
        if proc.returncode is not None:
            done.append((proc, int(proc.returncode), 0.0))
            continue
        try:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        except ChildProcessError:  # already reaped elsewhere
            proc.poll()
            done.append((proc, int(proc.returncode if proc.returncode is not None else 1), 0.0))
            continue
        if pid == 0:
            continue
        proc.returncode = os.waitstatus_to_exitcode(status)
        done.append((proc, int(proc.returncode), usage.ru_utime + usage.ru_stime))
    return done


def _reap_orphan(job: Job, status: dict[str, object], log: Callable[[str], None]) -> None:
    """Stop a child left running by a study that was killed (its lock is gone, so nobody owns it).

    Without this a resumed study could start the same run in the same directory while the old one
    is still writing there. The pid is trusted only if its command line names the job's directory.
    """
    pid = status.get("child_pid")
    if not isinstance(pid, int) or not _cmdline_mentions(pid, str(job.run_dir)):
        return
    log(f"{job.name}: stopping process {pid} left running by an earlier study")
    for sig, wait_s in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and _cmdline_mentions(pid, str(job.run_dir)):
            time.sleep(0.1)
        if not _cmdline_mentions(pid, str(job.run_dir)):
            return


def _cmdline_mentions(pid: int, text: str) -> bool:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    if stat.rsplit(")", 1)[-1].split()[0] == "Z":  # a zombie has finished
        return False
    return text.encode() in raw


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


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    last = [ln for ln in text if ln.strip()][-lines:]
    return "".join(f"\n    | {ln[:200]}" for ln in last)
