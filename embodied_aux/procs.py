"""Process helpers shared by the study, its launchers and the data generator's worker pool."""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

__all__ = ["alive", "die_with_parent"]


def die_with_parent() -> None:  # pragma: no cover - runs in a child (between fork and exec, or as a pool initializer)
    """Ask Linux to SIGTERM this process when its parent dies, even by SIGKILL (``PR_SET_PDEATHSIG``).

    Why: a study's children and the data generator's workers must not outlive what started them
    (their files would keep changing under a study that is gone or resumed). Elsewhere: nothing.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except Exception:
        pass


def alive(pid: int) -> bool:
    """Whether ``pid`` runs: the one such check of the package (locks, orphaned jobs, temporary files).

    A zombie (exited, not yet reaped by its parent) or a dead task does not: it holds no lock and
    writes nothing. A non-positive pid is no process (``os.kill(0, 0)`` would ask about our group).
    """
    if pid <= 0:
        return False
    if Path("/proc").is_dir():
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] not in ("Z", "X")
        except (OSError, IndexError):
            return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
