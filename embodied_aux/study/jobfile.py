"""A study job's ``job.json``: the one reader and writer of the status file each job's folder holds.

The runner writes it (``running`` with the launcher's ids, then ``finished`` / ``failed`` /
``interrupted`` with the exit code, wall and CPU time); the runner, the launchers' orphan reaper,
`embodied_aux.study.collect` (what is missing and why) and `embodied_aux.study.cost` read it. A
missing or unreadable file is an empty status (a job that never started), never an error: the
job's own result file, not this one, says whether it finished.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from embodied_aux.atomic import atomic_write_json

__all__ = ["JOB_FILE", "job_state", "job_wall", "read_job_status", "write_job_status"]

#: The status file in every job's folder.
JOB_FILE = "job.json"


def read_job_status(run_dir: str | Path) -> dict[str, Any]:
    """The fields of ``run_dir/job.json``; ``{}`` when it is missing, unreadable or not an object."""
    try:
        data = json.loads((Path(run_dir) / JOB_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def job_state(run_dir: str | Path) -> str:
    """``running``, ``finished``, ``failed``, ``interrupted``, or ``not started`` (no status yet)."""
    return str(read_job_status(run_dir).get("status", "not started"))


def job_wall(run_dir: str | Path) -> float | None:
    """The wall time the runner recorded for the job's last finished attempt (None: none recorded)."""
    value = read_job_status(run_dir).get("wall_time_s")
    try:
        return float(value) if value is not None else None
    except (TypeError, ValueError):
        return None


def write_job_status(run_dir: str | Path, fields: dict[str, Any]) -> None:
    """Replace ``run_dir/job.json`` with ``fields`` (atomically: a reader sees the old or the new)."""
    atomic_write_json(Path(run_dir) / JOB_FILE, fields, indent=2, sort_keys=False)
