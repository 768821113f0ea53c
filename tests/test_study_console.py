"""What a study says on its console (`embodied_aux.study.runner.Progress`): each job in plain words
with its place ``[i/N]`` among all of the study's jobs (those finished before included), no command
lines (the study log has them), a time estimate once a job has finished here, a line while a long
job runs; and the demo's closing lines name its report, checkpoint and W&B run.

The runner runs here with an in-process launcher whose jobs take the (fake) seconds each test gives
them: the estimates are checked against a clock the test moves, never by sleeping.
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from embodied_aux.study import runner
from embodied_aux.study.job import Job
from embodied_aux.study.launchers import Handle, Launcher, Outcome
from embodied_aux.study.runner import Progress, describe, run_jobs, shown_path

SECRET = "--a-flag-only-the-command-line-has"


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@dataclass
class _Job(Job):
    """A job whose result is a ``done`` file in its folder (the launcher below writes it)."""

    def is_finished(self) -> bool:
        return (self.run_dir / "done").is_file()


def _job(tmp_path: Path, name: str, kind: str = "evaluate", **tags: Any) -> _Job:
    return _Job(name, kind, tmp_path / name, [sys.executable, "-m", "embodied_aux", kind, SECRET], tags=tags)  # type: ignore[arg-type]


class _Handle(Handle):
    """Each poll moves the clock by the next of ``steps`` seconds; the job ends after the last one."""

    def __init__(self, job: Job, clock: _Clock, steps: list[float], fail: bool) -> None:
        self.job, self.clock, self.steps, self.fail = job, clock, list(steps), fail

    def poll(self) -> Outcome | None:
        self.clock.t += self.steps.pop(0) if self.steps else 0.0
        if self.steps:
            return None
        if self.fail:
            return Outcome(3)
        (self.job.run_dir / "done").write_text("")
        return Outcome(0, 1.0)

    def status(self) -> dict[str, Any]:
        return {"launcher": "test"}


class _Launcher(Launcher):
    name = "test"

    def __init__(self, clock: _Clock, seconds: dict[str, list[float]], fail: tuple[str, ...] = ()) -> None:
        self.clock, self.seconds, self.fail = clock, seconds, fail

    def start(self, jobs: list[Job]) -> list[Handle]:
        return [_Handle(j, self.clock, self.seconds.get(j.name, [0.0]), j.name in self.fail) for j in jobs]

    def stop(self, handles: list[Handle]) -> None:
        pass


@pytest.fixture(autouse=True)
def _no_poll_wait(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner, "_POLL_S", 0.0)


def _run(jobs: list[Job], launcher: _Launcher, clock: _Clock, **progress: Any) -> tuple[list[str], list[str]]:
    console: list[str] = []
    detail: list[str] = []
    run_jobs(jobs, log=console.append, launcher=launcher, detail=detail.append, progress=Progress(jobs, clock=clock, **progress))
    return console, detail


def test_start_lines_say_what_each_job_does_and_its_place_among_all_jobs_skipped_ones_included(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, "baselines", "baselines"), _job(tmp_path, "end_to_end-s0", "end_to_end", row="end_to_end", seed=0),
            _job(tmp_path, "imitation-s0", "fit", row="imitation", seed=0),
            _job(tmp_path, "evaluate-expert-objectnav", row="expert", task="objectnav")]
    (tmp_path / "baselines").mkdir()
    (tmp_path / "baselines" / "done").write_text("")  # finished by an earlier invocation
    clock = _Clock()
    console, detail = _run(jobs, _Launcher(clock, {}), clock)
    assert console[0] == "[1/4] count the statistical baselines: finished before, skipped (baselines)"
    starts = [line for line in console if line.endswith(" ...")]
    assert starts == ["[2/4] train the end-to-end upper bound (seed 0) ...", "[3/4] pretrain imitation and probe it (seed 0) ...",
                      "[4/4] roll out the expert policy closed loop on objectnav ..."]
    assert not any(SECRET in line or sys.executable in line for line in console)  # no command line on the console
    assert [line.split(":")[0] for line in detail if SECRET in line] == ["start end_to_end-s0", "start imitation-s0",
                                                                         "start evaluate-expert-objectnav"]


def test_the_estimate_comes_after_a_first_job_has_finished_and_skipped_jobs_do_not_shorten_it(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, f"evaluate-{i}", row="expert", task="objectnav") for i in range(4)]
    for name in ("evaluate-0",):
        (tmp_path / name).mkdir()
        (tmp_path / name / "done").write_text("")  # finished before: took no time here
    clock = _Clock()
    console, _ = _run(jobs, _Launcher(clock, {f"evaluate-{i}": [120.0] for i in range(4)}), clock)
    assert not any("left" in line for line in console[:2])  # skipped, then the first start: nothing measured yet
    done = [line for line in console if " done in " in line]
    # each takes 2 min; a skipped job's 0 s is not averaged in: 2 jobs x 2 min left, then 1, then none to say
    assert done == ["[2/4] done in 2 min; ~4 min left", "[3/4] done in 2 min; ~2 min left", "[4/4] done in 2 min"]


def test_the_estimate_weighs_each_job_by_its_expected_cost_scaled_by_its_kinds_finished_jobs(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, "baselines", "baselines"), _job(tmp_path, "a-s0", "fit", row="a", seed=0),
            _job(tmp_path, "b-s0", "fit", row="b", seed=0)]
    clock = _Clock()
    priors = {"a-s0": 100.0, "b-s0": 300.0}  # expected wall seconds (the bench's, in a study)
    console, _ = _run(jobs, _Launcher(clock, {"baselines": [30.0], "a-s0": [200.0], "b-s0": [600.0]}), clock, priors=priors)
    done = [line for line in console if " done in " in line]
    # after the baselines, the fits take their priors (400 s); a-s0 took twice its prior, so b-s0 should too (600 s)
    assert done == ["[1/3] done in 30 s; ~7 min left", "[2/3] done in 3 min; ~10 min left", "[3/3] done in 10 min"]


def test_a_kind_with_no_finished_job_yet_is_scaled_by_the_other_kinds_against_their_priors(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, "end_to_end-s0", "end_to_end"), _job(tmp_path, "evaluate-x"), _job(tmp_path, "imitation-s0", "fit")]
    clock = _Clock()
    progress = Progress(jobs, priors={"end_to_end-s0": 10.0, "imitation-s0": 20.0}, clock=clock)
    assert progress.left() is None  # nothing measured here yet
    progress.start(jobs[0])
    clock.t += 100.0  # ten times its prior: a busy machine
    progress.finish(jobs[0], ok=True)
    assert progress.expected("imitation-s0") == pytest.approx(200.0) and progress.expected("evaluate-x") == pytest.approx(100.0)
    assert progress.left() == pytest.approx(300.0)


def test_a_kind_that_has_not_run_here_takes_what_its_jobs_took_when_they_ran_before(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, "evaluate-expert"), _job(tmp_path, "imitation-s0", "fit"), _job(tmp_path, "evaluate-imitation")]
    clock = _Clock()
    progress = Progress(jobs, clock=clock)
    progress.skip(jobs[0], took=30.0)  # its job.json's wall time
    assert progress.left() is None  # nothing ran here yet
    progress.start(jobs[1])
    clock.t += 600.0
    progress.finish(jobs[1], ok=True)
    assert progress.expected("evaluate-imitation") == pytest.approx(30.0)  # not the fit's 10 min


def test_a_long_job_says_it_is_running_once_a_minute(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, "end_to_end-s0", "end_to_end", row="end_to_end", seed=0),
            _job(tmp_path, "imitation-s0", "fit", row="imitation", seed=0)]
    clock = _Clock()
    steps = {"end_to_end-s0": [120.0], "imitation-s0": [40.0, 40.0, 40.0, 40.0, 40.0]}  # 200 s, polled every 40 s
    console, _ = _run(jobs, _Launcher(clock, steps), clock)
    beats = [line for line in console if "running for" in line]
    # a line once it has run a minute (80 s: polled every 40 s), the next a minute later; the fit is
    # expected to take what the finished job took (120 s), and past it the line says so instead
    assert beats == ["[2/2] pretrain imitation and probe it (seed 0): running for 80 s; ~1 min left",
                     "[2/2] pretrain imitation and probe it (seed 0): running for 3 min (longer than expected)"]


def test_failed_and_blocked_jobs_take_their_place_and_their_time_is_not_a_measure(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, "imitation-s0", "fit", row="imitation", seed=0),
            _job(tmp_path, "imitation-s0-probe10", "probe", row="imitation", seed=0, budget=10),
            _job(tmp_path, "e2e-s0", "end_to_end", row="end_to_end", seed=0)]
    jobs[1].after = ["imitation-s0"]
    clock = _Clock()
    console, _ = _run(jobs, _Launcher(clock, {"imitation-s0": [5.0], "e2e-s0": [60.0]}, fail=("imitation-s0",)), clock)
    assert console[1].startswith("[1/3] FAILED imitation-s0 (exit 3) after 5 s")
    assert console[2].startswith("[2/3] not started imitation-s0-probe10: it runs after imitation-s0, which failed")
    assert console[3] == "[3/3] train the end-to-end upper bound (seed 0) ..." and console[4] == "[3/3] done in 60 s"


def test_descriptions_of_every_kind() -> None:
    def job(kind: str, **tags: Any) -> Job:
        return Job("x", kind, Path("x"), [], tags=tags)  # type: ignore[arg-type]

    assert describe(job("probe", row="imitation", seed=1, budget=30000)) == "probe imitation's frozen belief on 30,000 frames (seed 1)"
    assert describe(job("end_to_end", row="end_to_end", seed=0, budget=300)) == "train the end-to-end upper bound on 300 frames (seed 0)"
    assert describe(job("evaluate", row="end_to_end", seed=0, task="objectnav")) == \
        "roll out the end-to-end model closed loop on objectnav (seed 0)"
    assert describe(job("evaluate", row="cpca-k4", seed=0, task="leave_and_return")) == \
        "roll out cpca-k4's probe closed loop on leave_and_return (seed 0)"
    assert describe(job("decode", row="untrained", seed=0)) == "decode what the untrained control's belief holds (seed 0)"
    assert describe(job("decode", row="imitation", seed=2)) == "decode what imitation's belief holds (seed 2)"


def test_paths_are_shown_relative_to_the_current_directory_when_under_it(tmp_path: Path) -> None:
    assert shown_path(tmp_path / "demo" / "report.md", cwd=tmp_path) == str(Path("demo") / "report.md")
    assert shown_path("/elsewhere/report.md", cwd=tmp_path) == "/elsewhere/report.md"


def test_the_study_console_has_no_command_lines_unless_verbose(tmp_path: Path) -> None:
    from embodied_aux.study.cli import run_study
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig

    fake = [sys.executable, "-m", "embodied_aux.study.testing"]

    def study(out: str, verbose: bool) -> tuple[list[str], str]:
        cfg = StudyConfig(name="console", out=str(tmp_path / out), objectives=[ObjectiveSpec("imitation")], seeds=[0],
                          runner=fake, embed=False, baselines=["move_ahead"])
        cfg.data.preset, cfg.wandb.mode = "tiny", "disabled"
        logs: list[str] = []
        assert run_study(cfg, log=logs.append, report=False, verbose=verbose) == 0
        return logs, (tmp_path / out / "study.log").read_text()

    logs, study_log = study("quiet", verbose=False)
    assert not any(" -m embodied_aux.study.testing" in m for m in logs), logs
    starts = [m for m in logs if m.endswith(" ...")]
    assert starts == ["study console: [1/2] count the statistical baselines ...",
                      "study console: [2/2] pretrain imitation and probe it (seed 0) ..."]
    assert re.search(r"start imitation-s0: .* -m embodied_aux\.study\.testing fit --config=", study_log)  # the study log keeps them
    assert re.search(r"data: .* -m embodied_aux\.study\.testing make-data --preset=tiny", study_log)
    logs, _ = study("verbose", verbose=True)
    assert any("start imitation-s0: " in m and " -m embodied_aux.study.testing fit" in m for m in logs)
