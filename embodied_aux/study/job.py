"""A study's job, the bottom of the study's stages: what one subprocess is, where it lives, how its
name is spelt, and the plan on disk (``OUT/jobs.json``).

Every stage above reads jobs from here: planning (`embodied_aux.study.plan` and the features'
planners, `embodied_aux.study.evaluations`, `embodied_aux.study.decode`) builds them, the runner
and launchers run them, and `read_plan` gives any later reader (a report, a resumed study, a
person) the names, folders, dependencies, config files, fingerprints and result files as the
planner wrote them, instead of re-deriving them (after hydra's ``multirun.yaml``).
"""
from __future__ import annotations

import copy
import hashlib
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from embodied_aux.atomic import atomic_write_json
from embodied_aux.errors import UserError
from embodied_aux.study.results import read_baselines_json, read_probe_json, read_run_json

if TYPE_CHECKING:
    from embodied_aux.study.config import StudyConfig

__all__ = ["BASELINES_RUN", "CONFIG_FILES", "PLAN_FILE", "RESULT_FILES", "Job", "JobKind", "PlannedJob", "budget_job_name",
           "config_hash", "deep_merge", "insert_after_sources", "jobs_prefix", "read_plan", "run_name", "runner_prefix",
           "write_plan"]


JobKind = Literal["fit", "end_to_end", "baselines", "probe", "evaluate", "decode"]

#: The baselines job's directory under ``OUT/runs/`` (it holds ``baselines.json``).
BASELINES_RUN = "baselines"
#: The result file of each kind of job, in its directory.
RESULT_FILES: dict[str, str] = {"fit": "run.json", "end_to_end": "probe.json", "probe": "probe.json",
                                "evaluate": "evaluate.json", "baselines": "baselines.json", "decode": "decode.json"}


def run_name(label: str, seed: int) -> str:
    """``LABEL-sSEED``: a run's directory under ``OUT/runs/`` and its W&B name (``end_to_end-s0`` too)."""
    return f"{label}-s{seed}"


@dataclass
class Job:
    """One subprocess of the study and the directory it owns.

    Args:
        name: directory name under ``OUT/runs/`` (``LABEL-sSEED``); also the W&B run name.
        kind: ``fit`` (pretrain + freeze-and-probe), ``end_to_end`` (probe from random init), ``baselines``,
            ``probe`` (a finished fit run's checkpoint probed at another budget: learning curves) or
            ``evaluate`` (closed loop, `embodied_aux.study.evaluations`).
        run_dir: the job's directory; its log is ``run_dir/log.txt``.
        command: the full command line.
        files: files to write into ``run_dir`` before starting (the run's YAML config).
        fingerprint: hash of what determines the result, to warn when a finished run is stale.
        after: names of jobs that must have finished before this one starts (the runner holds it
            until then, and does not start it when one of them failed).
    """

    name: str
    kind: JobKind
    run_dir: Path
    command: list[str]
    files: dict[str, str] = field(default_factory=dict)
    fingerprint: str = ""
    after: list[str] = field(default_factory=list)

    @property
    def log_path(self) -> Path:
        return self.run_dir / "log.txt"

    @property
    def result_path(self) -> Path:
        """The file whose presence says the job finished (what `is_finished` reads)."""
        return self.run_dir / RESULT_FILES[self.kind]

    def is_finished(self) -> bool:
        """True when the job's own output says it finished (the source of truth for resuming)."""
        try:
            if self.kind == "fit":
                rec = read_run_json(self.result_path)
                return rec is not None and rec.status == "finished"
            if self.kind in ("end_to_end", "probe"):
                return bool(read_probe_json(self.result_path))
            if self.kind == "evaluate":
                from embodied_aux.evaluate.result import EvalResult

                return self.result_path.is_file() and EvalResult.from_json(self.result_path) is not None
            if self.kind == "decode":
                from embodied_aux.decode.result import DecodeResult

                return self.result_path.is_file() and bool(DecodeResult.from_json(self.result_path).scores)
            return bool(read_baselines_json(self.result_path))
        except (OSError, UserError):
            return False


def runner_prefix(cfg: StudyConfig) -> list[str]:
    """The command that runs ``embodied-aux SUBCOMMAND``: this interpreter, so the venv is kept."""
    return list(cfg.runner) if cfg.runner else [sys.executable, "-m", "embodied_aux"]


def jobs_prefix(cfg: StudyConfig) -> list[str]:
    """The command that runs the study's own jobs (`embodied_aux.study.jobs`: end-to-end, baselines)."""
    return list(cfg.runner) if cfg.runner else [sys.executable, "-m", "embodied_aux.study.jobs"]


def deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` merged in recursively (``extra`` wins); neither input is changed."""
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def config_hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]




def insert_after_sources(jobs: list[Job], added: list[Job], follow: tuple[str, ...]) -> list[Job]:
    """``jobs`` with each of ``added`` right after the last job it waits for (``Job.after``; none:
    after the baselines, else first) and after the jobs of the kinds in ``follow`` already placed
    there, so that an interrupted study has the extra results of its first seeds and ``added``
    keeps its own order; the order of ``jobs`` among themselves is kept."""
    out = list(jobs)
    for job in added:
        names = [j.name for j in out]
        if job.after:
            at = max(names.index(n) for n in job.after) + 1
        else:
            at = names.index("baselines") + 1 if "baselines" in names else 0
        while at < len(out) and out[at].kind in follow:
            at += 1
        out.insert(at, job)
    return out


def budget_job_name(source: str, budget: int) -> str:
    """``LABEL-sSEED-probeB``: the probes of the ``LABEL-sSEED`` representation at ``budget`` frames."""
    return f"{source}-probe{budget}"


# ------------------------------------------------------------------------------------------ the plan on disk

#: The plan, in the study folder.
PLAN_FILE = "jobs.json"
PLAN_SCHEMA, PLAN_VERSION = "embodied-aux/study-plan", 1
#: The config file a job of each kind reads, in its folder (None: its command line is its config).
CONFIG_FILES: dict[str, str | None] = {"fit": "run.yaml", "end_to_end": None, "baselines": None, "probe": None,
                                       "evaluate": None, "decode": None}


@dataclass(frozen=True)
class PlannedJob:
    """One job as ``jobs.json`` records it: folders relative to the study folder, so that a copied
    or moved study still reads."""

    name: str
    kind: str
    folder: str
    after: tuple[str, ...]
    config_file: str | None
    fingerprint: str
    result_file: str
    command: tuple[str, ...]

    def result_path(self, out: Path) -> Path:
        return Path(out) / self.folder / self.result_file


def _relative(path: Path, out: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(out).resolve()))
    except ValueError:
        return str(path)


def write_plan(out: Path, jobs: list[Job]) -> Path:
    """``OUT/jobs.json``: every job of the study, in run order (written atomically, each planning)."""
    entries = [{"name": j.name, "kind": j.kind, "folder": _relative(j.run_dir, out), "after": list(j.after),
                "config_file": CONFIG_FILES.get(j.kind) if CONFIG_FILES.get(j.kind) in j.files else None,
                "fingerprint": j.fingerprint, "result_file": RESULT_FILES[j.kind], "command": list(j.command)} for j in jobs]
    path = Path(out) / PLAN_FILE
    atomic_write_json(path, {"schema": PLAN_SCHEMA, "schema_version": PLAN_VERSION, "jobs": entries}, indent=1, sort_keys=False)
    return path


def read_plan(out: Path) -> list[PlannedJob] | None:
    """The jobs ``OUT/jobs.json`` records (None: a study planned before the plan was written; a
    one-line `UserError` for a malformed or newer file)."""
    path = Path(out) / PLAN_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: unreadable study plan ({exc}); plan again with the same study command") from None
    if not isinstance(data, dict) or data.get("schema") != PLAN_SCHEMA:
        raise UserError(f"{path}: not a study plan (schema {data.get('schema') if isinstance(data, dict) else None!r})")
    if data.get("schema_version") != PLAN_VERSION:
        raise UserError(f"{path}: study plan version {data.get('schema_version')!r}, this embodied-aux reads {PLAN_VERSION}")
    try:
        return [PlannedJob(str(e["name"]), str(e["kind"]), str(e["folder"]), tuple(e.get("after") or ()), e.get("config_file"),
                           str(e.get("fingerprint") or ""), str(e["result_file"]), tuple(e.get("command") or ()))
                for e in data.get("jobs") or []]
    except (KeyError, TypeError) as exc:
        raise UserError(f"{path}: a job without {exc} in the study plan") from None
