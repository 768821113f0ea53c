"""A study's job, the bottom of the study's stages: what one subprocess is, where it lives, how its
name is spelt, and the plan on disk (``OUT/jobs.json``).

Every stage above reads jobs from here: planning (`embodied_aux.study.plan` and the features'
planners, `embodied_aux.study.evaluations`, `embodied_aux.study.decode`) builds them through their
kind's owner (`embodied_aux.study.kinds`: config file, command, fingerprint, result), the runner
and launchers run them, and `read_plan` gives any later reader (a report, a resumed study, a
person) the names, folders, dependencies, config files, fingerprints, result files and what each
job is of (its ``tags``: row, seed, budget, task) as the planner wrote them, instead of
re-deriving them (after hydra's ``multirun.yaml``).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from embodied_aux.atomic import atomic_write_json
from embodied_aux.errors import UserError
from embodied_aux.study.kinds import KINDS, JobOwner, config_hash, deep_merge, owner, run_name, runner_prefix

if TYPE_CHECKING:
    from embodied_aux.study.config import StudyConfig

__all__ = ["BASELINES_RUN", "CONFIG_FILES", "PLAN_FILE", "RESULT_FILES", "Job", "JobKind", "PlannedJob", "budget_job_name",
           "config_hash", "deep_merge", "insert_after_sources", "owned_job", "planned", "read_plan", "run_name",
           "runner_prefix", "study_yaml_hash", "write_plan"]


JobKind = Literal["fit", "end_to_end", "baselines", "probe", "evaluate", "decode"]

#: The baselines job's directory under ``OUT/runs/`` (it holds ``baselines.json``).
BASELINES_RUN = "baselines"
#: The result file of each kind of job, in its directory.
RESULT_FILES: dict[str, str] = {k: o.result_file for k, o in KINDS.items()}


@dataclass
class Job:
    """One subprocess of the study and the directory it owns.

    Args:
        name: directory name under ``OUT/runs/`` (``LABEL-sSEED``); also the W&B run name.
        kind: ``fit`` (pretrain + freeze-and-probe), ``end_to_end`` (probe from random init), ``baselines``,
            ``probe`` (a finished fit run's checkpoint probed at another budget: learning curves),
            ``evaluate`` (closed loop, `embodied_aux.study.evaluations`) or ``decode``; its owner
            (`embodied_aux.study.kinds`) knows its files.
        run_dir: the job's directory; its log is ``run_dir/log.txt``.
        command: the full command line.
        files: files to write into ``run_dir`` before starting (the job's config file).
        fingerprint: hash of what determines the result, to warn when a finished run is stale.
        after: names of jobs that must have finished before this one starts (the runner holds it
            until then, and does not start it when one of them failed).
        config: the job's config (what ``files`` holds as YAML).
        tags: what the job is of, for the readers: ``row`` (an objective's label, ``end_to_end``,
            a policy, ``untrained``), ``seed``, ``budget`` (a curve point), ``task``,
            ``probe_seed``, ``source`` (the job whose output it reads).
        legacy_fingerprints: fingerprints the code before the config files computed for this job
            (a finished job that recorded one of them is not stale).
    """

    name: str
    kind: JobKind
    run_dir: Path
    command: list[str]
    files: dict[str, str] = field(default_factory=dict)
    fingerprint: str = ""
    after: list[str] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    tags: dict[str, Any] = field(default_factory=dict)
    legacy_fingerprints: tuple[str, ...] = ()

    @property
    def owner(self) -> JobOwner:
        return owner(self.kind)

    @property
    def log_path(self) -> Path:
        return self.run_dir / "log.txt"

    @property
    def result_path(self) -> Path:
        """The file whose presence says the job finished (what `is_finished` reads)."""
        return self.owner.result_path(self.run_dir)

    def accepts(self, fingerprint: str | None) -> bool:
        """Whether a finished attempt that recorded ``fingerprint`` ran this job's config (None: it recorded none)."""
        return fingerprint is None or fingerprint == self.fingerprint or fingerprint in self.legacy_fingerprints

    def is_finished(self) -> bool:
        """True when the job's own output says it finished (the source of truth for resuming)."""
        return self.owner.is_finished(self.run_dir)


def owned_job(kind: JobOwner, cfg: StudyConfig, name: str, run_dir: Path, config: dict[str, Any], *, after: tuple[str, ...] = (),
              upstream: tuple[str, ...] = (), legacy: str | None = None, tags: dict[str, Any] | None = None) -> Job:
    """The job ``kind`` runs with ``config`` in ``run_dir``: its config file, its command and its
    fingerprint (with ``upstream``, the fingerprints of the jobs it reads from); ``legacy``: the
    fingerprint the code before the config files computed for it."""
    fingerprint = kind.fingerprint(config, upstream)
    return Job(name, kind.kind, Path(run_dir), kind.command(cfg, run_dir), files={kind.config_file: kind.config_text(config)},  # type: ignore[arg-type]
               fingerprint=fingerprint, after=list(after), config=config, tags=dict(tags or {}),
               legacy_fingerprints=(legacy,) if legacy and legacy != fingerprint else ())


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
#: Version 1 (no ``tags``) is read as no plan: a reader plans again from ``study.yaml``.
PLAN_SCHEMA, PLAN_VERSION = "embodied-aux/study-plan", 2
#: The config file a job of each kind reads, in its folder.
CONFIG_FILES: dict[str, str] = {k: o.config_file for k, o in KINDS.items()}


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
    tags: dict[str, Any] = field(default_factory=dict)

    @property
    def owner(self) -> JobOwner:
        return owner(self.kind)

    def run_dir(self, out: Path) -> Path:
        return Path(out) / self.folder

    def result_path(self, out: Path) -> Path:
        return Path(out) / self.folder / self.result_file

    def read(self, out: Path) -> Any:
        """The job's result as its owner reads it (`embodied_aux.study.kinds`), None or empty while
        it has none or it is malformed (a report reads what finished)."""
        try:
            return self.owner.read(self.run_dir(out))
        except (OSError, UserError):
            return None

    def tag(self, key: str, default: Any = None) -> Any:
        return self.tags.get(key, default)


def _relative(path: Path, out: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(out).resolve()))
    except ValueError:
        return str(path)


def study_yaml_hash(out: Path) -> str | None:
    """Hash of ``OUT/study.yaml`` as it is now (None without one): the plan records the config it was planned from."""
    try:
        return hashlib.sha256((Path(out) / "study.yaml").read_bytes()).hexdigest()[:16]
    except OSError:
        return None


def write_plan(out: Path, jobs: list[Job]) -> Path:
    """``OUT/jobs.json``: every job of the study, in run order (written atomically, each planning),
    with the hash of the ``study.yaml`` beside it that it was planned from."""
    entries = [{"name": j.name, "kind": j.kind, "folder": _relative(j.run_dir, out), "after": list(j.after),
                "config_file": CONFIG_FILES.get(j.kind) if CONFIG_FILES.get(j.kind) in j.files else None,
                "fingerprint": j.fingerprint, "legacy_fingerprints": list(j.legacy_fingerprints),
                "result_file": RESULT_FILES[j.kind], "command": list(j.command), "tags": dict(j.tags)} for j in jobs]
    path = Path(out) / PLAN_FILE
    atomic_write_json(path, {"schema": PLAN_SCHEMA, "schema_version": PLAN_VERSION, "study_yaml": study_yaml_hash(out),
                             "jobs": entries}, indent=1, sort_keys=False)
    return path


def planned(jobs: list[Job], out: Path) -> list[PlannedJob]:
    """``jobs`` as `read_plan` reads them back from ``jobs.json``."""
    return [PlannedJob(j.name, j.kind, _relative(j.run_dir, out), tuple(j.after),
                       CONFIG_FILES.get(j.kind) if CONFIG_FILES.get(j.kind) in j.files else None, j.fingerprint,
                       RESULT_FILES[j.kind], tuple(j.command), dict(j.tags)) for j in jobs]


def read_plan(out: Path) -> list[PlannedJob] | None:
    """The jobs ``OUT/jobs.json`` records; None for a study planned before the plan was written,
    or before it recorded what each job is of (version 1), or planned from another ``study.yaml``
    than the one beside it (each is planned again from ``study.yaml`` by its readers). A one-line
    `UserError` for a malformed or newer file."""
    path = Path(out) / PLAN_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: unreadable study plan ({exc}); plan again with the same study command") from None
    if not isinstance(data, dict) or data.get("schema") != PLAN_SCHEMA:
        raise UserError(f"{path}: not a study plan (schema {data.get('schema') if isinstance(data, dict) else None!r})")
    version = data.get("schema_version")
    if version == 1:
        return None
    if version != PLAN_VERSION:
        raise UserError(f"{path}: study plan version {version!r}, this embodied-aux reads {PLAN_VERSION}")
    if data.get("study_yaml") != study_yaml_hash(out):
        return None
    try:
        return [PlannedJob(str(e["name"]), str(e["kind"]), str(e["folder"]), tuple(e.get("after") or ()), e.get("config_file"),
                           str(e.get("fingerprint") or ""), str(e["result_file"]), tuple(e.get("command") or ()),
                           dict(e.get("tags") or {}))
                for e in data.get("jobs") or []]
    except (KeyError, TypeError) as exc:
        raise UserError(f"{path}: a job without {exc} in the study plan") from None
