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


def _parser(subcommand: str):
    """The parser of the ``embodied-aux`` subcommand a study job runs."""
    from embodied_aux.decode.cli import decode_parser
    from embodied_aux.evaluate.cli import evaluate_parser
    from embodied_aux.probe.cli import baselines_parser, probe_parser

    return {"baselines": baselines_parser, "probe": probe_parser, "evaluate": evaluate_parser, "decode": decode_parser}[subcommand]()


def _options(parser, argv: list[str]) -> dict:
    ns = parser.parse_args(argv).as_dict()
    ns.pop("config", None)
    return ns


def test_the_planner_plans_what_the_legacy_planner_planned() -> None:
    """Every job's name, kind, folder and dependencies, in order; fit's command and run.yaml as
    they were; every other job is ``embodied-aux SUBCOMMAND --config=FILE`` and what its kind fixes
    (the old end-to-end, probe, evaluate and decode jobs' own module is gone: they are ``probe``,
    ``evaluate`` and ``decode``), whose parser reads the config file as it reads the old job's
    command line, option for option; and the fingerprint that planner recorded is one the job
    accepts (it computes it too)."""
    out = Path("/OUT")
    jobs = plan_jobs(legacy_config(out), out, Path("/DATA/features"), frames_root=Path("/DATA"))
    old = json.loads((LEGACY / "plan.json").read_text())
    new = _normalised(jobs)
    assert [(j["name"], j["kind"], j["run_dir"], j["after"]) for j in new] == \
           [(j["name"], j["kind"], j["run_dir"], j["after"]) for j in old]
    for job, was, now in zip(jobs, old, new):
        assert job.accepts(was["fingerprint"]) and job.legacy_fingerprints in ((), (was["fingerprint"],)), job.name
        if job.kind == "fit":
            assert (now["command"], now["files"], now["fingerprint"]) == (was["command"], was["files"], was["fingerprint"])
            continue
        fixed = list(job.owner.options)  # what the kind gives beside its config (end-to-end: --end_to_end=true)
        assert now["command"][:3] == ["PYTHON", "-m", "embodied_aux"], job.name
        assert now["command"][3:] == [job.owner.subcommand, f"--config={job.run_dir / job.owner.config_file}", *fixed], job.name
        assert was["command"][3] == {"end_to_end": "end-to-end"}.get(job.kind, job.owner.subcommand), job.name
        parser = _parser(job.owner.subcommand)
        legacy_argv = was["command"][4:]
        if job.kind == "decode":
            # the one option the legacy planner had no word for: where a study's decoding jobs share
            # their episodes (a placement, outside the fingerprint, that changes no figure)
            legacy_argv = [*legacy_argv, f"--episode_cache={job.run_dir.parent / '.episodes'}"]
        assert _options(parser, [f"--config={job.files[job.owner.config_file]}", *fixed]) == _options(parser, [*legacy_argv, *fixed]), \
            job.name


def _copied_study(folder: Path, dest: Path) -> Path:
    """A committed study folder copied to ``dest`` (a test may write into it); skipped when absent."""
    if not (folder / "study.yaml").is_file():
        pytest.skip(f"{folder} is not in this checkout")
    shutil.copytree(folder, dest)
    return dest


@pytest.fixture
def legacy_study(tmp_path: Path) -> Path:
    return _copied_study(LEGACY / "study", tmp_path / "study")


def test_a_legacy_study_folder_resumes_without_rerunning_a_job(legacy_study: Path) -> None:
    from embodied_aux.study.runner import run_jobs

    jobs = plan_jobs(legacy_config(legacy_study), legacy_study, legacy_study / "data")
    recorded = {p.parent: read_job_status(p.parent) for p in (legacy_study / "runs").rglob("job.json")}
    assert set(recorded) == {j.run_dir for j in jobs}
    for job in jobs:
        assert job.is_finished(), job.name
        assert job.accepts(read_job_status(job.run_dir)["fingerprint"]), job.name

    summary = run_jobs(jobs, launcher=_Refuses(), log=lambda m: None)  # type: ignore[arg-type]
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
        assert p.config_file == j.owner.config_file and j.files[p.config_file]
        assert p.tags == j.tags and (j.kind == "baselines" or p.tags["row"])


def test_a_study_without_a_plan_file_reads_none_and_a_bad_one_is_one_line(tmp_path: Path) -> None:
    from embodied_aux.errors import UserError

    assert read_plan(tmp_path) is None
    (tmp_path / PLAN_FILE).write_text('{"schema": "embodied-aux/study-plan", "schema_version": 99, "jobs": []}')
    with pytest.raises(UserError, match=r"jobs.json: study plan version 99, this embodied-aux reads 2$"):
        read_plan(tmp_path)


# ------------------------------------------------- a study planned by the code before the config files

PLAN_V1 = Path(__file__).resolve().parent / "data" / "plan-v1-study"
#: what its report wrote, byte for byte what today's code must write
REPORT_FILES = ("report.md", "results.csv", "findings.json")


@pytest.fixture
def plan_v1_study(tmp_path: Path) -> Path:
    """``tests/data/plan-v1-study``: the legacy study's config, planned (a version-1 ``jobs.json``,
    jobs as command lines with fingerprints of hand-picked fields) and fake-run by the code before
    the jobs' config files (its ``make.py`` says how)."""
    return _copied_study(PLAN_V1 / "study", tmp_path / "plan-v1-study")


class _Refuses:
    """A launcher that fails the test when asked to start anything."""

    cwd = None

    def capacity(self, parallel: int) -> int:
        return parallel

    def start(self, batch: list) -> list:
        raise AssertionError(f"started {[j.name for j in batch]}")

    def stop(self, handles: list) -> None:
        pass


def test_a_study_planned_by_the_previous_code_resumes_without_rerunning_a_job(plan_v1_study: Path) -> None:
    from embodied_aux.study.runner import run_jobs

    jobs = plan_jobs(legacy_config(plan_v1_study), plan_v1_study, plan_v1_study / "data")
    recorded = {p.parent: read_job_status(p.parent) for p in (plan_v1_study / "runs").rglob("job.json")}
    assert set(recorded) == {j.run_dir for j in jobs}
    before = {e["name"]: e["fingerprint"] for e in json.loads((plan_v1_study / PLAN_FILE).read_text())["jobs"]}
    for job in jobs:
        assert job.is_finished() and job.accepts(recorded[job.run_dir]["fingerprint"]), job.name
        # a non-fit job's fingerprint is now its config file's; the one it had then is still accepted
        assert (job.fingerprint == before[job.name]) == (job.kind == "fit") and job.accepts(before[job.name]), job.name
    summary = run_jobs(jobs, launcher=_Refuses(), log=lambda m: None)  # type: ignore[arg-type]
    assert sorted(summary.skipped) == sorted(j.name for j in jobs) and not summary.stale and not summary.failed


def test_a_study_planned_by_the_previous_code_reports_what_that_code_reported(plan_v1_study: Path) -> None:
    """Its version-1 ``jobs.json`` is planned again from ``study.yaml``, and the report read from
    that plan is the one the previous code wrote, byte for byte."""
    from embodied_aux.study.report import build_report

    expected = {name: (plan_v1_study / name).read_bytes() for name in REPORT_FILES}
    for name in REPORT_FILES:
        (plan_v1_study / name).unlink()
    assert read_plan(plan_v1_study) is None  # version 1: no tags, planned again by the readers
    build_report(plan_v1_study)
    # that code listed as "not started" the curve points of the seeds outside probe.budget_seeds,
    # which are not jobs of the study; read from the plan, the report lists only jobs of the study
    report, _, unplanned = expected.pop("report.md").decode().partition("\n## Runs without results\n")
    assert [line.split(" | ")[0].strip("| ") for line in unplanned.strip().splitlines()[2:]] == \
           ["end_to_end-s1-probe1000", "imitation-s1-probe1000", "cpca-k4@objectnav-s1-probe1000"]
    assert (plan_v1_study / "report.md").read_text() == report.rstrip() + "\n"
    for name, data in expected.items():
        assert (plan_v1_study / name).read_bytes() == data, name
    plan = read_plan(plan_v1_study)
    assert plan is not None and [p.name for p in plan] == [e["name"] for e in json.loads(
        (PLAN_V1 / "study" / PLAN_FILE).read_text())["jobs"]]


def test_a_study_without_a_plan_file_collects_from_its_study_yaml(legacy_study: Path, plan_v1_study: Path) -> None:
    """The legacy folder (no ``jobs.json``) collects the same rows as the same study planned with
    one (their fake jobs' numbers are functions of the job; only the wall times differ), and its
    readers write the plan they made."""
    from embodied_aux.study.collect import collect

    assert not (legacy_study / PLAN_FILE).exists()
    rows = {}
    for out in (legacy_study, plan_v1_study):
        res = collect(out)
        rows[out] = [{k: v for k, v in vars(r).items() if k != "wall_time_s"} for r in res.rows + res.curve_rows]
        assert not res.incomplete and res.budgets == [1000, 100_000]
    assert rows[legacy_study] == rows[plan_v1_study] and len(rows[legacy_study]) == 3 * 2 + 2 * (1 + 2) * 2 + 3 * 2
    plan = read_plan(legacy_study)
    assert plan is not None and {p.run_dir(legacy_study) for p in plan} == \
           {p.parent for p in (legacy_study / "runs").rglob("job.json")}
