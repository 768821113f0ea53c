"""A study folder written before the plan was a file resumes under today's code without rerunning
a job, and adding a section to it adds only that section's jobs.

``tests/data/legacy-study`` was made by the study code as it stood before the plan on disk and the
settings dataclasses (``make.py`` there says how): ``plan.json`` is that planner's jobs for a study
with every section (budgets, ``evaluate:``, ``decode:``; interpreter and folders normalised), and
``study/`` what a fake run of it left that a resume reads (``study.yaml``, each job's ``job.json``
and result file).
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

from embodied_aux.study.config import StudyConfig
from embodied_aux.study.job import PLAN_FILE, read_plan, write_plan
from embodied_aux.study.jobfile import read_job_status
from embodied_aux.study.plan import plan_jobs

LEGACY = Path(__file__).resolve().parent / "data" / "legacy-study"


def _make_module():
    """``tests/data/legacy-study/make.py``, which declares the study the folder was made from."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("legacy_study_make", LEGACY / "make.py")
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def legacy_config(out: Path, runner: list[str] | None = None) -> StudyConfig:
    """The study of ``tests/data/legacy-study``, as ``make.py`` there declares it (one declaration)."""
    return _make_module().config(out, runner)


def _normalised(jobs: list) -> list[dict]:
    norm = lambda t: t.replace(sys.executable, "PYTHON")  # noqa: E731
    return [{"name": j.name, "kind": j.kind, "run_dir": str(j.run_dir), "command": [norm(c) for c in j.command],
             "files": {k: norm(v) for k, v in j.files.items()}, "fingerprint": j.fingerprint, "after": j.after} for j in jobs]


def test_the_planner_plans_what_the_legacy_planner_planned() -> None:
    """Every job's name, kind, folder, command, config file, fingerprint and dependencies, in order."""
    out = Path("/OUT")
    jobs = plan_jobs(legacy_config(out), out, Path("/DATA/features"), frames_root=Path("/DATA"))
    assert _normalised(jobs) == json.loads((LEGACY / "plan.json").read_text())


@pytest.fixture
def legacy_study(tmp_path: Path) -> Path:
    folder = LEGACY / "study"
    if not (folder / "study.yaml").is_file():
        pytest.skip("the legacy study folder is not in this checkout")
    out = tmp_path / "study"
    shutil.copytree(folder, out)
    return out


def test_a_legacy_study_folder_resumes_without_rerunning_a_job(legacy_study: Path) -> None:
    from embodied_aux.study.runner import run_jobs

    jobs = plan_jobs(legacy_config(legacy_study), legacy_study, legacy_study / "data")
    recorded = {p.parent: read_job_status(p.parent) for p in (legacy_study / "runs").rglob("job.json")}
    assert set(recorded) == {j.run_dir for j in jobs}
    for job in jobs:
        assert job.is_finished(), job.name
        assert read_job_status(job.run_dir)["fingerprint"] == job.fingerprint, job.name

    class Refuses:
        cwd = None

        def capacity(self, parallel: int) -> int:
            return parallel

        def start(self, batch: list) -> list:
            raise AssertionError(f"started {[j.name for j in batch]}")

        def stop(self, handles: list) -> None:
            pass

    summary = run_jobs(jobs, launcher=Refuses(), log=lambda m: None)  # type: ignore[arg-type]
    assert sorted(summary.skipped) == sorted(j.name for j in jobs) and not summary.stale and not summary.failed


def test_adding_a_budget_to_a_legacy_study_adds_only_its_jobs(legacy_study: Path) -> None:
    cfg = legacy_config(legacy_study)
    cfg.probe.budgets = [1000, 5000]
    jobs = plan_jobs(cfg, legacy_study, legacy_study / "data")
    todo = sorted(j.name for j in jobs if not j.is_finished())
    assert todo == ["cpca-k4@objectnav-s0-probe5000", "end_to_end-s0-probe5000", "imitation-s0-probe5000"]
    before = {j.name: j.fingerprint for j in plan_jobs(legacy_config(legacy_study), legacy_study, legacy_study / "data")}
    assert all(before[j.name] == j.fingerprint for j in jobs if j.name in before)


def test_dropping_a_section_keeps_every_other_job_finished(legacy_study: Path) -> None:
    cfg = legacy_config(legacy_study)
    cfg.evaluate = None
    cfg.decode = None
    jobs = plan_jobs(cfg, legacy_study, legacy_study / "data")
    assert jobs and all(j.is_finished() for j in jobs) and not any(j.kind in ("evaluate", "decode") for j in jobs)


def test_the_plan_on_disk_records_every_job_as_planned(tmp_path: Path) -> None:
    out = tmp_path / "study"
    jobs = plan_jobs(legacy_config(out), out, tmp_path / "data")
    assert write_plan(out, jobs) == out / PLAN_FILE
    planned = read_plan(out)
    assert planned is not None and [p.name for p in planned] == [j.name for j in jobs]
    for p, j in zip(planned, jobs):
        assert (p.kind, out / p.folder, list(p.after), p.fingerprint, p.result_path(out), list(p.command)) == \
               (j.kind, j.run_dir, j.after, j.fingerprint, j.result_path, j.command)
        assert p.config_file == ("run.yaml" if j.kind == "fit" else None)


def test_a_study_without_a_plan_file_reads_none_and_a_bad_one_is_one_line(tmp_path: Path) -> None:
    from embodied_aux.errors import UserError

    assert read_plan(tmp_path) is None
    (tmp_path / PLAN_FILE).write_text('{"schema": "embodied-aux/study-plan", "schema_version": 99, "jobs": []}')
    with pytest.raises(UserError, match=r"jobs.json: study plan version 99, this embodied-aux reads 1$"):
        read_plan(tmp_path)
