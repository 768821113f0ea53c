"""Study launchers: SLURM executor parameters (no cluster: fake ``sbatch``/``srun`` on PATH), and the
study through submitit's local executor: failures with their log tail, kill and resume, and the
same ``results.csv`` as the ``local`` launcher on the real smoke pipeline (slow).
"""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from embodied_aux.errors import UserError
from embodied_aux.study.cli import parse_study_args, run_study
from embodied_aux.study.config import ObjectiveSpec, StudyConfig, validate_config
from embodied_aux.study.launchers import SubmititLauncher, executor_parameters, make_launcher, reap_orphan
from embodied_aux.study.plan import plan_jobs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _study import FAKE, SMOKE  # noqa: E402
from _study import read_rows as _rows  # noqa: E402


def _fake_slurm(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``sbatch`` that records its script and answers like SLURM; ``srun`` and ``scancel`` that record their args."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    scripts = {
        "sbatch": 'cp "$1" "$(dirname "$0")/sbatch.$(ls "$(dirname "$0")" | grep -c "^sbatch\\.")"\n'
                  'echo "Submitted batch job 4242"\n',
        "srun": "exit 0\n",
        "scancel": 'echo "$@" >> "$(dirname "$0")/scancel.calls"\n',
    }
    for name, body in scripts.items():
        path = bin_dir / name
        path.write_text("#!/bin/sh\n" + body)
        path.chmod(path.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    return bin_dir


def _fake_cfg(tmp_path: Path, **over: object) -> StudyConfig:
    cfg = StudyConfig(name="fake", out=str(tmp_path / "study"), runner=FAKE, seeds=[0],
                      embed=False,  # the fake make-data writes no frames to embed
                      objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("inv_dyn"), ObjectiveSpec("simple_inv_dyn")])
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    for key, value in over.items():
        setattr(cfg, key, value)
    return cfg


# ------------------------------------------------------------------------------------------- slurm


def test_slurm_options_become_executor_parameters_and_sbatch_lines(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bin_dir = _fake_slurm(tmp_path, monkeypatch)
    cfg, _ = parse_study_args([
        "--config", str(SMOKE), "--out", str(tmp_path / "o"), "--launcher=slurm", "--slurm.partition=gpu",
        "--slurm.gpus_per_node=4", "--slurm.cpus_per_task=8", "--slurm.mem_gb=64", "--slurm.timeout_min=90",
        "--slurm.additional_parameters={account: proj, qos: high}", "--slurm.setup=[source .venv/bin/activate]",
        "--trainer.strategy=ddp", "--trainer.devices=4", "--trainer.accelerator=gpu"])
    validate_config(cfg)
    fit = executor_parameters(cfg.slurm, cfg.trainer, "fit", "ea-smoke")
    assert fit == {"name": "ea-smoke", "timeout_min": 90, "nodes": 1, "tasks_per_node": 4, "gpus_per_node": 4,
                   "cpus_per_task": 8, "mem_gb": 64.0, "slurm_partition": "gpu", "slurm_array_parallelism": 256,
                   "slurm_setup": ["source .venv/bin/activate"],
                   "slurm_additional_parameters": {"account": "proj", "qos": "high"}}
    single = executor_parameters(cfg.slurm, cfg.trainer, "baselines", "ea-smoke")
    assert (single["tasks_per_node"], single["nodes"], single["gpus_per_node"]) == (1, 1, 1)

    launcher = make_launcher(cfg, Path(cfg.out), {"WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"})
    assert isinstance(launcher, SubmititLauncher) and launcher.capacity(1) > 1000  # the cluster schedules
    assert launcher.env == {"WANDB_MODE": "offline"}  # threads follow the node's cores, not this machine's
    params = launcher.executor("fit")._executor.parameters
    assert {k: params[k] for k in ("partition", "gpus_per_node", "ntasks_per_node", "cpus_per_task", "mem", "time")} == \
        {"partition": "gpu", "gpus_per_node": 4, "ntasks_per_node": 4, "cpus_per_task": 8, "mem": "64GB", "time": 90}

    # submit through submitit's own code path: the three fit runs go in as one array, the two
    # single-process jobs (baselines, end-to-end probe) as another
    jobs = plan_jobs(cfg, Path(cfg.out), tmp_path / "data")
    assert [j.kind for j in jobs] == ["baselines", "end_to_end", "fit", "fit", "fit"]
    for job in jobs:
        job.run_dir.mkdir(parents=True, exist_ok=True)
    handles = launcher.start(jobs)
    assert [h.job for h in handles] == jobs
    assert [h.status()["job_id"] for h in handles] == ["4242_0", "4242_1", "4242_0", "4242_1", "4242_2"]
    scripts = [p.read_text() for p in sorted(bin_dir.glob("sbatch.*"))]
    assert len(scripts) == 2
    fit_script = next(s for s in scripts if "--ntasks-per-node=4" in s)
    for line in ("--partition=gpu", "--gpus-per-node=4", "--cpus-per-task=8", "--mem=64GB", "--time=90",
                 "--account=proj", "--qos=high", "--array=0-2%3", "--job-name=ea-smoke", "--nodes=1"):
        assert f"#SBATCH {line}\n" in fit_script, line
    assert "source .venv/bin/activate\n" in fit_script and "srun --unbuffered" in fit_script
    single = next(s for s in scripts if s is not fit_script)
    for line in ("--ntasks-per-node=1", "--gpus-per-node=1", "--array=0-1%2", "--partition=gpu", "--account=proj"):
        assert f"#SBATCH {line}\n" in single, line

    # a study killed while this job ran: the rerun cancels it before submitting it again
    reap_orphan(jobs[-1], {"status": "running", "launcher": "slurm", "job_id": "4242_2"}, lambda m: None)
    assert (bin_dir / "scancel.calls").read_text().split() == ["4242_2"]


def test_slurm_launcher_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = os.environ["PATH"]
    monkeypatch.setenv("PATH", str(tmp_path))  # no sbatch, no srun
    cfg = _fake_cfg(tmp_path, launcher="slurm")
    with pytest.raises(UserError, match="launcher: slurm needs sbatch and srun on PATH"):
        run_study(cfg, log=lambda m: None)
    assert not (Path(cfg.out) / "data").exists()  # refused before generating anything

    # sbatch refuses the jobs: a one-line error quoting it, no run marked as started
    bin_dir = _fake_slurm(tmp_path, monkeypatch)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{path}")
    (bin_dir / "sbatch").write_text('#!/bin/sh\necho "sbatch: error: invalid partition specified: nope" >&2\nexit 1\n')
    cfg.slurm.partition = "nope"
    logs: list[str] = []
    with pytest.raises(UserError, match=r"launcher=slurm: could not submit \d job.*invalid partition specified: nope") as info:
        run_study(cfg, log=logs.append)
    assert "\n" not in str(info.value)
    assert not any("start " in m for m in logs) and not list((Path(cfg.out) / "runs").glob("*/job.json"))
    assert not (Path(cfg.out) / ".study.lock").exists()

    cfg.trainer = {"devices": 4}
    cfg.slurm.tasks_per_node = 2
    with pytest.raises(UserError, match=r"slurm.tasks_per_node: 2 tasks per node but trainer.devices is 4"):
        validate_config(cfg)
    cfg.slurm.tasks_per_node = None
    cfg.trainer = {"num_nodes": 2}
    with pytest.raises(UserError, match="slurm.nodes"):
        validate_config(cfg)
    cfg.slurm.timeout_min = 0
    with pytest.raises(UserError, match="slurm.timeout_min"):
        validate_config(cfg)


def test_unknown_launcher_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="launcher") as info:
        parse_study_args(["--config", str(SMOKE), "--launcher=pbs"])
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------------- submitit_local


def test_submitit_local_failure_is_reported_with_its_log_tail(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    monkeypatch.setenv("FAKE_FAIL", "inv_dyn-s0")
    cfg = _fake_cfg(tmp_path, launcher="submitit_local", parallel=2, baselines=["move_ahead"])
    logs: list[str] = []
    assert run_study(cfg, log=logs.append) == 1
    out = Path(cfg.out)
    log_path = out / "runs" / "inv_dyn-s0" / "log.txt"
    failed = [m for m in logs if "FAILED" in m]
    assert len(failed) == 1
    head, *tail = failed[0].splitlines()
    assert head.startswith("study fake: [") and "] FAILED inv_dyn-s0 (exit 3) after " in head and head.endswith(f"; log: {log_path}")
    assert tail[-1].strip() == "| Traceback: fake failure"
    status = json.loads((out / "runs" / "inv_dyn-s0" / "job.json").read_text())
    assert status["status"] == "failed" and status["returncode"] == 3 and status["launcher"] == "submitit_local"
    assert {r["label"] for r in _rows(out / "results.csv")} == {"imitation", "simple_inv_dyn", "move_ahead"}
    assert list((out / "submitit").glob("*_0_log.err"))  # submitit's own logs stay out of the run folders

    count.write_text("")  # the rerun submits only the failed run
    monkeypatch.setenv("FAKE_FAIL", "")
    assert run_study(cfg, log=logs.append) == 0
    assert count.read_text().split() == ["inv_dyn-s0"]
    assert (out / "runs" / "inv_dyn-s0" / "log.1.txt").read_text().count("fake failure") == 1


def test_submitit_local_job_that_dies_names_its_state_and_scheduler_log(tmp_path: Path) -> None:
    """The job's process is killed under it (as SLURM does on OOM or a node failure): no exit status,
    no run log; the failure line says what submitit saw and points at submitit's log."""
    data = tmp_path / "data"
    data.mkdir()
    from embodied_aux.data.schema import ACTION_NAMES, FORMAT_VERSION, TASKS

    # a dataset.json the study accepts (its tasks are checked before anything runs)
    (data / "dataset.json").write_text(json.dumps({"format_version": FORMAT_VERSION, "action_names": list(ACTION_NAMES),
                                                   "tasks": list(TASKS)}))
    # kills the job's process (its parent); the study's own bench stage, which runs the same
    # runner from the study's process, only fails (and the study says so and goes on)
    killer = [sys.executable, "-c", "import os, signal, sys; sys.exit(3) if 'bench' in sys.argv else os.kill(os.getppid(), signal.SIGKILL)"]
    cfg = _fake_cfg(tmp_path, launcher="submitit_local", baselines=[], runner=killer, objectives=[ObjectiveSpec("imitation")])
    cfg.data.root = str(data)
    logs: list[str] = []
    assert run_study(cfg, log=logs.append, report=False) == 1
    line = next(m for m in logs if "FAILED imitation-s0" in m).splitlines()[0]
    assert "FAILED imitation-s0 (submitit_local job " in line and " ended without a result, state " in line
    shown = Path(line.split("; log: ")[1])
    assert shown.parent == Path(cfg.out) / "submitit" and shown.name.endswith("_0_log.err") and shown.exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_submitit_local_kill_then_resume_resubmits_only_unfinished(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "o"
    cfg_path = tmp_path / "s.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "name": "killme", "out": str(out), "runner": FAKE, "seeds": [0], "baselines": [], "launcher": "submitit_local",
        "embed": False,  # the fake make-data writes no frames to embed
        "data": {"preset": "tiny"}, "wandb": {"mode": "disabled"},
        "objectives": [{"loss": "imitation"}, {"loss": "simple_inv_dyn"}, {"loss": "hindsight_obs"}]}))
    count = tmp_path / "count.txt"
    env = {**os.environ, "FAKE_SLEEP": "2", "FAKE_COUNT_FILE": str(count)}
    cmd = [sys.executable, "-m", "embodied_aux", "study", "--config", str(cfg_path)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    first, second = out / "runs" / "imitation-s0" / "run.json", out / "runs" / "simple_inv_dyn-s0" / "worker.json"
    deadline = time.monotonic() + 90
    while not (first.exists() and second.exists()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists() and second.exists(), proc.communicate()[0]
    orphan = json.loads(second.read_text())["child_pid"]
    proc.send_signal(sig)
    text = proc.communicate(timeout=60)[0].decode()
    assert proc.returncode == (130 if sig == signal.SIGTERM else -signal.SIGKILL), text
    # the running job goes down with the study, as a local child does (SIGKILL: its watchdog sees the study gone)
    deadline = time.monotonic() + 15
    while Path(f"/proc/{orphan}").exists() and "Z" not in Path(f"/proc/{orphan}/stat").read_text().split()[2] \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not (Path(f"/proc/{orphan}").exists() and "Z" not in Path(f"/proc/{orphan}/stat").read_text().split()[2])
    assert not (out / "runs" / "simple_inv_dyn-s0" / "run.json").exists()
    assert not (out / "runs" / "hindsight_obs-s0" / "run.json").exists()
    mtime = first.stat().st_mtime_ns

    count.write_text("")
    env["FAKE_SLEEP"] = "0"
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=90)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "finished before, skipped (imitation-s0)" in done.stdout
    assert sorted(count.read_text().split()) == ["hindsight_obs-s0", "simple_inv_dyn-s0"]
    assert first.stat().st_mtime_ns == mtime
    log = (out / "study.log").read_text()
    assert log.count("start imitation-s0") == 1 and log.count("start simple_inv_dyn-s0") == 2
    assert len(_rows(out / "results.csv")) == 3 * 2


# ------------------------------------------------------------------------------------- real runs


@pytest.mark.slow
def test_smoke_study_through_submitit_local_gives_the_local_rows(tiny_data: Path, tmp_path: Path) -> None:
    """The smoke pipeline (real ``fit`` + probe and the baselines), once per launcher, tiny budgets:
    every results.csv cell but the wall time is the same."""
    rows = {}
    for launcher in ("local", "submitit_local"):
        out = tmp_path / launcher
        cmd = [sys.executable, "-m", "embodied_aux", "study", "--config", str(SMOKE), "--out", str(out),
               f"--data.root={tiny_data}", f"--launcher={launcher}", "--objectives=[{loss: imitation}]",
               "--tasks=[objectnav]", "--baselines=[move_ahead, modal|A, modal|T]",
               "--pretrain.max_frames=1000", "--probe.max_frames=500"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
        rows[launcher] = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in _rows(out / "results.csv")]
    assert len(rows["local"]) == 4 and {r["kind"] for r in rows["local"]} == {"objective", "baseline"}
    assert rows["submitit_local"] == rows["local"]
    assert json.loads((tmp_path / "submitit_local" / "runs" / "imitation-s0" / "job.json").read_text())["launcher"] == "submitit_local"


def test_run_command_logs_per_rank_sets_threads_and_stops_when_the_study_is_gone(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What each submitted job runs on its node, called directly."""
    import socket

    from embodied_aux.study.launchers import run_command

    show = [sys.executable, "-c", "import os; print(os.environ['OMP_NUM_THREADS'], os.environ['WANDB_MODE'])"]
    res = run_command(show, str(tmp_path), {"WANDB_MODE": "offline"})
    assert res["returncode"] == 0 and res["rank"] == 0
    assert (tmp_path / "log.txt").read_text().split() == [str(len(os.sched_getaffinity(0))), "offline"]
    assert json.loads((tmp_path / "worker.json").read_text())["host"] == socket.gethostname()
    assert run_command(show, str(tmp_path), {"WANDB_MODE": "disabled", "OMP_NUM_THREADS": "3"})["returncode"] == 0
    assert (tmp_path / "log.txt").read_text().split()[2:] == ["3", "disabled"]  # appended: a requeue keeps the first try

    # rank 1 of a multi-task job (submitit's local variables) writes its own log and no worker file
    for var, value in {"SUBMITIT_EXECUTOR": "local", "SUBMITIT_LOCAL_JOB_ID": "7", "SUBMITIT_LOCAL_NTASKS": "2",
                       "SUBMITIT_LOCAL_JOB_NUM_NODES": "1", "SUBMITIT_LOCAL_NODEID": "0",
                       "SUBMITIT_LOCAL_GLOBALID": "1", "SUBMITIT_LOCAL_LOCALID": "1"}.items():
        monkeypatch.setenv(var, value)
    (tmp_path / "worker.json").unlink()
    assert run_command([sys.executable, "-c", "print('rank one')"], str(tmp_path), {})["rank"] == 1
    assert (tmp_path / "log.rank1.txt").read_text() == "rank one\n" and not (tmp_path / "worker.json").exists()
    monkeypatch.delenv("SUBMITIT_EXECUTOR")

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    t0 = time.monotonic()
    res = run_command([sys.executable, "-c", "import time; time.sleep(120)"], str(tmp_path), {}, watch_pid=gone.pid)
    assert res["returncode"] == -signal.SIGTERM and time.monotonic() - t0 < 30
