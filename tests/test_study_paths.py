"""A study's everyday paths: relative folders as a user types them, and interruptions at every stage.

`make demo` runs ``embodied-aux demo --out=demo`` from the checkout, and every config under
``configs/study/`` has a relative ``out``. The studies here run from a temporary working directory
with a relative ``--out`` and ``--data.root`` (the fake runner where it can), through both local
launchers; then each stage (data generation, embedding, a fit with a checkpoint, a probe, an
evaluate) is interrupted by SIGTERM or SIGKILL and the rerun must end with every row, no child
of the first study left running.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import pytest
import yaml

from embodied_aux.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _study import FAKE, SMOKE  # noqa: E402
from _study import read_rows as _rows  # noqa: E402


def _fake_runner_script(where: Path) -> Path:
    """A runner script named by a *relative* path: it runs only from the study's own directory."""
    script = where / "fake_runner.py"
    script.write_text("import runpy, sys\nsys.argv[0] = 'fake'\nrunpy.run_module('embodied_aux.study.testing', run_name='__main__')\n")
    return script


def _no_nested_copies(out: Path) -> None:
    """Nothing of the study was written again under a job's own folder (the relative-path bug)."""
    nested = [p for p in out.rglob("runs") if p != out / "runs"]
    assert not nested, nested


@pytest.mark.parametrize("launcher", ["local", "submitit_local"])
def test_demo_with_relative_out_and_data_root_finishes_every_job(launcher: str, tiny_data: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cwd = tmp_path / "checkout"
    cwd.mkdir()
    shutil.copytree(tiny_data, cwd / "tiny", ignore=shutil.ignore_patterns("features"))
    _fake_runner_script(cwd)
    monkeypatch.chdir(cwd)
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--out=demo", "--data.root=tiny", f"--runner=[{sys.executable}, fake_runner.py]", "--wandb.mode=disabled",
              "--embed=false", "--evaluate.episodes=3", f"--launcher={launcher}"])
    printed = capsys.readouterr()
    assert exc.value.code == 0, printed.err[-3000:]
    out = cwd / "demo"
    assert "FAILED" not in (out / "study.log").read_text()
    for result in ("baselines/baselines.json", "end_to_end-s0/probe.json", "imitation-s0/run.json",
                   "imitation-s0/run.yaml", "evaluate/imitation-s0-objectnav/evaluate.json", "evaluate/expert-objectnav/evaluate.json"):
        assert (out / "runs" / result).is_file(), result
    _no_nested_copies(out)
    run = yaml.safe_load((out / "runs" / "imitation-s0" / "run.yaml").read_text())
    assert Path(run["trainer"]["default_root_dir"]) == out / "runs" / "imitation-s0"  # absolute: resolved once
    assert Path(run["data"]["root"]) == (cwd / "tiny").resolve()
    assert "imitation (pretrained, frozen)" in printed.out and len(_rows(out / "results.csv")) >= 5


def test_a_config_with_a_relative_out_runs_from_the_checkout_and_from_elsewhere(tiny_data: Path, tmp_path: Path,
                                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """``embodied-aux study --config configs/study/smoke.yaml`` (``out: studies/smoke``), twice."""
    config = yaml.safe_load(SMOKE.read_text())
    assert not Path(config["out"]).is_absolute()
    for place in ("checkout", "elsewhere/deeper"):
        cwd = tmp_path / place
        (cwd / "configs" / "study").mkdir(parents=True)
        shutil.copy(SMOKE, cwd / "configs" / "study" / "smoke.yaml")
        monkeypatch.chdir(cwd)
        with pytest.raises(SystemExit) as exc:
            main(["study", "--config", "configs/study/smoke.yaml", f"--data.root={os.path.relpath(tiny_data, cwd)}",
                  f"--runner=[{', '.join(FAKE)}]", "--wandb.mode=disabled"])
        assert exc.value.code == 0
        out = cwd / config["out"]
        assert "FAILED" not in (out / "study.log").read_text()
        assert {r["label"] for r in _rows(out / "results.csv")} >= {o.get("label") or o["loss"] for o in config["objectives"]
                                                                    if "horizon" not in (o.get("loss_args") or {})}
        _no_nested_copies(out)


def test_a_job_that_exits_0_without_its_result_names_where_it_was_expected_and_what_it_wrote(tmp_path: Path) -> None:
    from embodied_aux.study.plan import Job
    from embodied_aux.study.runner import run_jobs

    run_dir = tmp_path / "runs" / "lost"
    wrote = run_dir / "nested" / "runs" / "lost" / "probe.json"
    cmd = [sys.executable, "-c", f"import pathlib; p = pathlib.Path({str(wrote)!r}); p.parent.mkdir(parents=True); p.write_text('{{}}')"]
    silent = [sys.executable, "-c", "pass"]
    lines: list[str] = []
    summary = run_jobs([Job("lost", "end_to_end", run_dir, cmd), Job("quiet", "probe", tmp_path / "runs" / "quiet", silent)],
                       log=lines.append)
    assert [name for name, _, _ in summary.failed] == ["lost", "quiet"]
    lost = next(line for line in lines if "FAILED lost" in line)  # after the job's place, "[1/2] FAILED lost ..."
    assert f"exit 0 but no result file {run_dir / 'probe.json'}; it wrote {wrote} instead" in lost
    quiet = next(line for line in lines if "FAILED quiet" in line)
    assert f"no result file {tmp_path / 'runs' / 'quiet' / 'probe.json'} (and no file of that name written elsewhere)" in quiet


# ------------------------------------------------------------------------------------ interruptions


def _wait_for(cond: Callable[[], bool], proc: subprocess.Popen[bytes], timeout_s: float = 300) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond():
        if proc.poll() is not None:
            raise AssertionError(f"the study ended before it could be interrupted: {proc.communicate()[0].decode()[-3000:]}")
        time.sleep(0.05)
    assert cond(), "the stage to interrupt never started"


def _group_members(pgids: set[int]) -> list[int]:
    """Live (non-zombie) processes in any of the process groups ``pgids``."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[2]) in pgids:
            found.append(int(proc.name))
    return found


def _children_gone(pgids: set[int], timeout_s: float = 20) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and _group_members(pgids):
        time.sleep(0.1)
    assert not _group_members(pgids), f"children of the interrupted study still run: {_group_members(pgids)}"


def _job_pgids(out: Path) -> set[int]:
    """Process groups of the study's children so far: each job's, and make-data's (its pid file)."""
    pgids = set()
    for status in out.glob("runs/**/job.json"):
        pid = json.loads(status.read_text()).get("child_pid")
        if isinstance(pid, int):
            pgids.add(pid)
    return pgids


def _study(out: Path, *extra: str, prefix: list[str] | None = None) -> list[str]:
    return [*(prefix or [sys.executable, "-m", "embodied_aux"]), "study", "--config", str(SMOKE), f"--out={out}",
            "--wandb.mode=disabled", "--objectives=[{loss: imitation}]", "--tasks=[objectnav]", *extra]


def _interrupt_and_resume(cmd: list[str], out: Path, ready: Callable[[], bool], sig: signal.Signals, env: dict[str, str],
                          resume_env: dict[str, str] | None = None, pgids: Callable[[], set[int]] | None = None,
                          timeout_s: float = 600) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    _wait_for(ready, proc, timeout_s)
    groups = (pgids or (lambda: _job_pgids(out)))()
    proc.send_signal(sig)
    text = proc.communicate(timeout=120)[0].decode()
    assert proc.returncode == (130 if sig == signal.SIGTERM else -signal.SIGKILL), text[-3000:]
    if sig == signal.SIGTERM:
        assert "rerun the same command to resume" in text
    _children_gone(groups)
    done = subprocess.run(cmd, env=resume_env or env, capture_output=True, text=True, timeout=timeout_s)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    assert "FAILED" not in done.stdout + done.stderr
    return done


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_study_interrupted_while_generating_data_stops_make_data_and_resumes(sig: signal.Signals, tmp_path: Path) -> None:
    """The real make-data (two worker processes): none of them outlives the study, the rerun finishes the dataset."""
    out = tmp_path / "study"
    data = out / "data"
    cmd = _study(out, "--data.preset=tiny", "--embed=false", f"--runner=[{', '.join(FAKE)}]", "--baselines=[move_ahead]")
    # make-data itself is the real one (the fake runner hands make-data to the real command)
    env = {**os.environ, "FAKE_REAL_MAKE_DATA": "1"}

    def make_data_groups() -> set[int]:
        return {int(p) for p in _make_data_pids(data)}

    _interrupt_and_resume(cmd, out, lambda: bool(_make_data_pids(data)) and any(data.glob("*.tar*")), sig, env,
                          pgids=make_data_groups)
    assert (data / "dataset.json").is_file()
    shards = sorted(p.name for p in data.glob("*.tar"))
    time.sleep(1.0)
    assert sorted(p.name for p in data.glob("*.tar")) == shards  # nothing writes there any more
    assert _rows(out / "results.csv")


def _make_data_pids(data: Path) -> list[str]:
    """Pids of make-data processes writing ``data`` (their command line names it)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                raw = (proc / "cmdline").read_bytes()
            except OSError:
                continue
            if b"make-data" in raw and str(data).encode() in raw:
                pids.append(proc.name)
    return pids


@pytest.mark.parametrize("sig", [signal.SIGKILL])
def test_study_interrupted_while_embedding_resumes_the_cache(sig: signal.Signals, tiny_data: Path, tmp_path: Path) -> None:
    """The study embeds in its own process: slowed down here so the interrupt lands mid-way."""
    data = Path(shutil.copytree(tiny_data, tmp_path / "tiny", ignore=shutil.ignore_patterns("features")))
    out = tmp_path / "study"
    slow = ("import sys, time; import embodied_aux.backbones.embed as e; f = e.embed_frames; "
            "e.embed_frames = lambda *a, **k: (time.sleep(0.3), f(*a, **k))[1]; "
            "from embodied_aux.cli import main; main(sys.argv[1:])")
    cmd = _study(out, f"--data.root={data}", "--backbone_args={channels: 8}", f"--runner=[{', '.join(FAKE)}]",
                 "--baselines=[move_ahead]", prefix=[sys.executable, "-c", slow])
    _interrupt_and_resume(cmd, out, lambda: any((data / "features").glob(".*.partial/*.tar")), sig, dict(os.environ))
    from embodied_aux.backbones.cache import feature_cache_path, is_finished_cache

    assert is_finished_cache(feature_cache_path(data, "random_conv", {"channels": 8}))
    assert {r["label"] for r in _rows(out / "results.csv")} == {"imitation", "move_ahead"}


@pytest.mark.parametrize(("stage", "sig"), [("probe", signal.SIGTERM), ("evaluate", signal.SIGKILL)])
def test_study_interrupted_during_a_probe_or_evaluate_job_resumes_with_every_row(
        stage: str, sig: signal.Signals, tiny_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "study"
    cmd = _study(out, f"--data.root={tiny_data}", "--embed=false", f"--runner=[{', '.join(FAKE)}]", "--baselines=[end_to_end]",
                 "--probe.max_frames=1000", "--probe.budgets=[300]", "--evaluate.episodes=2", "--evaluate.policies=[expert]",
                 "--seeds=[0]")
    env = {**os.environ, "FAKE_SLEEP": "5"}
    job = out / "runs" / ("imitation-s0-probe300" if stage == "probe" else "evaluate/imitation-s0-objectnav") / "log.txt"
    done = _interrupt_and_resume(cmd, out, job.exists, sig, env, resume_env={**os.environ, "FAKE_SLEEP": "0"})
    assert "finished before, skipped (imitation-s0)" in done.stdout
    labels = {(r["label"], r.get("probe_frames") or "") for r in _rows(out / "results.csv")}
    assert {"imitation", "end_to_end"} <= {label for label, _ in labels}
    assert (job.parent / ("probe.json" if stage == "probe" else "evaluate.json")).is_file()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_study_interrupted_during_a_fit_with_a_checkpoint_resumes_it_from_the_file(sig: signal.Signals, tiny_data: Path,
                                                                                      tmp_path: Path) -> None:
    """The real ``fit`` on the study's features, killed once it has saved a training checkpoint:
    the rerun resumes it with ``--ckpt_path=RUN/checkpoints/last.ckpt`` (which refused the options a
    feature dataset's checkpoint records) and the study ends with its row."""
    data = Path(shutil.copytree(tiny_data, tmp_path / "tiny", ignore=shutil.ignore_patterns("features")))
    out = tmp_path / "study"
    cmd = _study(out, f"--data.root={data}", "--backbone_args={channels: 8}", "--baselines=[move_ahead]",
                 "--pretrain.max_frames=12000", "--probe.max_frames=300", "--data.max_frames_per_batch=300",
                 "--fit_overrides={checkpoint: {every_n_train_steps: 2}, trainer: {val_check_interval: null, check_val_every_n_epoch: 1000}}")
    last = out / "runs" / "imitation-s0" / "checkpoints" / "last.ckpt"
    done = _interrupt_and_resume(cmd, out, last.is_file, sig, dict(os.environ), timeout_s=900)
    assert f"imitation-s0: resuming from {last}" in done.stdout
    record = json.loads((out / "runs" / "imitation-s0" / "run.json").read_text())
    assert record["status"] == "finished" and record["probe"] is not None
    assert {r["label"] for r in _rows(out / "results.csv")} == {"imitation", "move_ahead"}
