"""Faults at the edges (issue #32): a full disk, W&B without an account or a network, a diverging
loss, a killed writer, a zombie's lock and a ``dataset.json`` that is not an object each give one
line (or one warning) and leave nothing half-written where a reader takes it as whole.

The disk-full cases run the real commands on a small tmpfs in a private mount namespace
(``unshare -rm``; skipped, with the reason, where the machine does not allow it); the same paths
are also covered in-process by an injected ``ENOSPC``.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _study import FAKE  # noqa: E402
from test_bad_inputs import check_one_line, run_main  # noqa: E402
from test_probe_run import write_pretrain_checkpoint, write_probe_dataset  # noqa: E402

from embodied_aux.atomic import DiskFullError, atomic_path, atomic_write_json, sweep_temporaries, temporary_name  # noqa: E402
from embodied_aux.data import schema  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "embodied_aux"]
FIT = ["--model.hidden_size=16", "--data.max_frames_per_batch=64", "--trainer.enable_progress_bar=false",
       "--trainer.enable_model_summary=false", "--probe.enabled=false", "--data.num_workers=0"]


@pytest.fixture(scope="module")
def features(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_probe_dataset(tmp_path_factory.mktemp("faults") / "features", episodes_per_split=2)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_pretrain_checkpoint(tmp_path_factory.mktemp("faults") / "model.ckpt")


def dead_pid() -> int:
    """The pid of a process that has exited and been reaped."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


# -- the one writer: whole or nothing ----------------------------------------------------------
def test_a_writer_failing_on_a_full_disk_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = atomic_write_json(tmp_path / "result.json", {"v": 1})
    with pytest.raises(DiskFullError) as info, atomic_path(target) as tmp:
        tmp.write_text('{"v": 2, "half')
        raise OSError(errno.ENOSPC, "No space left on device")
    line = str(info.value)
    assert str(target) in line and "no space left on device" in line and "free space" in line
    assert json.loads(target.read_text()) == {"v": 1}  # the reader still sees the whole old file
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # and no temporary


def test_checkpoints_are_written_beside_and_renamed_and_a_full_disk_leaves_no_truncated_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.checkpoint_io import AtomicCheckpointIO

    io = AtomicCheckpointIO()
    last = tmp_path / "checkpoints" / "last.ckpt"
    io.save_checkpoint({"step": 1, "w": torch.ones(3)}, last)
    assert torch.load(last, weights_only=True)["step"] == 1

    def half_then_full(obj: Any, f: Any, *a: Any, **k: Any) -> None:
        f.write(b"PK\x03\x04 half a zip")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", half_then_full)
    with pytest.raises(DiskFullError, match="checkpoint"):
        io.save_checkpoint({"step": 2}, last)
    monkeypatch.undo()
    assert torch.load(last, weights_only=True)["step"] == 1  # the previous checkpoint, whole
    assert sorted(p.name for p in last.parent.iterdir()) == ["last.ckpt"]


def test_a_rerun_sweeps_the_temporaries_of_dead_writers_only(tmp_path: Path) -> None:
    dead = temporary_name(tmp_path / "train-000003.tar").with_name(f".train-000003.tar.tmp-{dead_pid()}")
    live = temporary_name(tmp_path / "train-000004.tar").with_name(f".train-000004.tar.tmp-{os.getppid()}")
    for p in (dead, live):
        p.write_bytes(b"half")
    assert sweep_temporaries(tmp_path) == [dead]
    assert live.exists() and not dead.exists()


def test_embed_rerun_after_a_killed_one_leaves_no_litter(tmp_path: Path) -> None:
    """A killed ``embed`` leaves ``.SHARD.tmp-PID`` (its pid dead); the rerun's dataset holds none."""
    from _synthetic import write_dataset

    from embodied_aux.backbones.embed import STATE_FILE, embed_dataset

    frames = write_dataset(tmp_path / "frames", shards={"train": 2, "val": 1, "test": 1}, episodes_per_shard=2, lengths=(3, 6))
    out = tmp_path / "feat"
    embed_dataset(frames, out, "random_conv", {"channels": 8}, progress=False)
    backbone = json.loads((out / schema.DATASET_JSON).read_text())["backbone"]
    # as a kill -9 while writing train-000001.tar leaves it: no dataset.json, the state file, the temporary
    (out / schema.DATASET_JSON).unlink()
    (out / "train-000001.tar").unlink()
    (out / STATE_FILE).write_text(json.dumps({**backbone, "source": str(frames.resolve())}))
    (out / f".train-000001.tar.tmp-{dead_pid()}").write_bytes(b"half a tar")
    embed_dataset(frames, out, "random_conv", {"channels": 8}, progress=False)
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name]
    assert (out / "train-000001.tar").is_file() and (out / schema.DATASET_JSON).is_file()


# -- a disk that fills up: the real commands on a small tmpfs ---------------------------------
def run_on_full_tmpfs(tmp_path: Path, steps: list[dict[str, Any]], size_kb: int = 4096, free_kb: int = 0) -> list[dict[str, Any]]:
    """Run ``steps`` (see ``tests/_diskfull.py``) on a tmpfs at ``tmp_path/full`` with ``free_kb`` left."""
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.skip("no 'unshare' here: cannot mount a small tmpfs (the injected-ENOSPC tests cover the writers)")
    probe = subprocess.run([unshare, "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {tmp_path}"],
                           capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a private namespace here ({probe.stderr.strip()[:120]})")
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"mount": str(tmp_path / "full"), "size_kb": size_kb, "free_kb": free_kb, "steps": steps}))
    proc = subprocess.run([unshare, "-rm", sys.executable, str(Path(__file__).with_name("_diskfull.py")), str(spec)],
                          capture_output=True, text=True, timeout=sum(s.get("timeout", 300) for s in steps) + 60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])["steps"]


def assert_disk_full_line(step: dict[str, Any], full: Path) -> str:
    lines = [ln for ln in step["stderr"].splitlines() if ln.strip() and "error:" in ln]
    assert step["rc"] not in (0, None), step["stderr"][-2000:]
    assert "Traceback" not in step["stderr"], step["stderr"][-3000:]
    assert len(lines) == 1, step["stderr"][-2000:]
    assert "no space left on device" in lines[0] and str(full) in lines[0] and "free space" in lines[0], lines[0]
    return lines[0]


def assert_nothing_half_written(step: dict[str, Any]) -> None:
    files = step["files"]
    assert not [f for f in files if ".tmp" in Path(f).name], files  # no temporary left behind
    assert all(e.get("loads", True) for e in files.values()), files  # every checkpoint there loads whole
    for name in files:
        assert not name.endswith(schema.DATASET_JSON) or files[name]["size"] > 0, files


def _fit_argv(features: Path, run: Path, *extra: str) -> list[str]:
    return [*CLI, "fit", f"--data.root={features}", *FIT, "--budget.max_frames=200", "--trainer.logger=false",
            f"--trainer.default_root_dir={run}", *extra]


def test_full_disk_in_make_data_then_a_rerun_with_space_finishes(tmp_path: Path) -> None:
    full = tmp_path / "full"
    argv = [*CLI, "make-data", "--preset", "tiny", "--houses", "3", "--episodes_per_house", "1", "--resolution", "16",
            "--tasks", "explore", "--workers", "1", "--progress=false", "--out", str(full / "data")]
    first, rerun = run_on_full_tmpfs(tmp_path, [{"argv": argv}, {"argv": argv, "unfill": True}], free_kb=4)
    assert_disk_full_line(first, full)
    assert_nothing_half_written(first)
    assert "data/dataset.json" not in first["files"]  # never a finished-looking dataset
    assert rerun["rc"] == 0, rerun["stderr"][-2000:]
    assert "data/dataset.json" in rerun["files"] and not [f for f in rerun["files"] if ".tmp" in f]


def test_full_disk_in_fit_leaves_no_truncated_checkpoint_and_a_rerun_resumes(features: Path, tmp_path: Path) -> None:
    full = tmp_path / "full"
    run = full / "run"
    first, rerun = run_on_full_tmpfs(tmp_path, [{"argv": _fit_argv(features, run)},
                                                {"argv": _fit_argv(features, run), "unfill": True}], free_kb=64)
    line = assert_disk_full_line(first, full)
    assert "checkpoint" in line
    assert_nothing_half_written(first)
    assert rerun["rc"] == 0, rerun["stderr"][-2000:]
    assert rerun["files"]["run/checkpoints/last.ckpt"]["loads"] is True


@pytest.mark.parametrize("command", ["embed", "probe", "evaluate", "study"])
def test_full_disk_in_other_commands_is_one_line(command: str, features: Path, ckpt: Path, tiny_data: Path,
                                                 tmp_path: Path) -> None:
    full = tmp_path / "full"
    if command == "embed":
        argv = [*CLI, "embed", str(tiny_data), "--out", str(full / "feat"), "--progress=false"]
    elif command == "probe":
        argv = [*CLI, "probe", f"--ckpt_path={ckpt}", f"--data.root={features}", "--task=objectnav", "--max_frames=200",
                "--accelerator=cpu", f"--out={full / 'probe'}"]
    elif command == "evaluate":
        argv = [*CLI, "evaluate", f"--data.root={tiny_data}", "--task=objectnav", "--policy=expert", "--episodes=2",
                f"--out={full / 'eval'}", "--wandb_mode=disabled", "--progress=false"]
    else:
        cfg = tmp_path / "study.yaml"
        cfg.write_text(json.dumps({"name": "full", "objectives": [{"loss": "imitation"}], "seeds": [0], "baselines": [],
                                   "runner": FAKE, "embed": False, "data": {"root": str(tiny_data)},
                                   "wandb": {"mode": "disabled"}}))
        argv = [*CLI, "study", "--config", str(cfg), f"--out={full / 'study'}"]
    (step,) = run_on_full_tmpfs(tmp_path, [{"argv": argv}], free_kb=0)
    assert_disk_full_line(step, full)
    assert_nothing_half_written(step)


def test_fit_resuming_from_a_truncated_last_checkpoint_is_one_line(features: Path, tmp_path: Path,
                                                                   capfd: pytest.CaptureFixture[str]) -> None:
    """The file a full disk used to leave: ``fit --ckpt_path=last`` names it, as probe and evaluate do."""
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    good = write_pretrain_checkpoint(tmp_path / "good.ckpt").read_bytes()
    (run / "checkpoints" / "last.ckpt").write_bytes(good[: len(good) // 2])
    code, err = run_main(["fit", f"--data.root={features}", *FIT, "--budget.max_frames=50", "--trainer.logger=false",
                          f"--trainer.default_root_dir={run}", "--ckpt_path=last"], capfd)
    line = check_one_line(code, err, "last.ckpt")
    assert "not a loadable checkpoint" in line


# -- a diverging loss ---------------------------------------------------------------------------
def nan_at_step_3_loss() -> type:
    from embodied_aux_imitation import ImitationLoss

    class NanAtStep3Loss(ImitationLoss):
        """Imitation whose training loss is NaN at step 3 (its fourth training batch)."""

        def forward(self, out: Any, batch: Any, generator: torch.Generator) -> dict[str, torch.Tensor]:
            result = super().forward(out, batch, generator)
            if self.training:
                self.calls = getattr(self, "calls", 0) + 1
                if self.calls == 4:
                    result["loss"] = result["loss"] * float("nan")
            return result

    NanAtStep3Loss.__module__ = __name__
    return NanAtStep3Loss


def test_a_nan_loss_stops_fit_with_one_line_and_the_run_is_failed(features: Path, tmp_path: Path,
                                                                   capfd: pytest.CaptureFixture[str],
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.losses import registry

    monkeypatch.setitem(registry._REGISTERED, "nan_at_step_3", nan_at_step_3_loss())
    run = tmp_path / "run"
    code, err = run_main(["fit", "--loss=nan_at_step_3", f"--data.root={features}", *FIT, "--budget.max_frames=100000",
                          "--trainer.max_steps=20", "--trainer.logger=false", f"--trainer.default_root_dir={run}"], capfd)
    line = check_one_line(code, err, "step 3")
    assert "nan" in line and "run.json" in line
    summary = json.loads((run / "run.json").read_text())
    assert summary["status"] == "failed" and "step 3" in summary["error"] and summary["steps"] == 3
    for path in (run / "checkpoints").glob("*.ckpt"):  # what was saved before step 3 is finite
        state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point()), path


def test_a_study_reports_a_diverged_run_without_results_and_does_not_probe_it(tmp_path: Path,
                                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.study.cli import run_study
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig

    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    monkeypatch.setenv("FAKE_DIVERGE", "imitation-s0")
    cfg = StudyConfig(name="diverge", out=str(tmp_path / "study"), objectives=[ObjectiveSpec("imitation")],
                      seeds=[0], runner=FAKE, embed=False, baselines=[])
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    cfg.probe.budgets = [1000]
    assert run_study(cfg, log=lambda m: None) == 1
    ran = count.read_text().split()
    assert "imitation-s0" in ran and "imitation-s0-probe1000" not in ran  # its probe never started
    out = Path(cfg.out)
    assert json.loads((out / "runs" / "imitation-s0" / "run.json").read_text())["status"] == "failed"
    without = (out / "report.md").read_text().split("## Runs without results", 1)[1]
    assert "| imitation-s0 | failed |" in without and "imitation-s0-probe1000" in without
    rows = (out / "results.csv").read_text().splitlines()
    assert not [r for r in rows[1:] if "imitation" in r]  # no result row from the diverged run


# -- W&B without an account or a network --------------------------------------------------------
def _no_account_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "WANDB_API_KEY"}
    env.update(HOME=str(tmp_path / "home"), NETRC=str(tmp_path / "no-netrc"), WANDB_MODE="online", WANDB_SILENT="true", **extra)
    return env


@pytest.mark.parametrize("case", ["no account", "unreachable server"])
def test_fit_asked_for_online_wandb_that_cannot_work_logs_offline_with_one_warning(case: str, features: Path,
                                                                                   tmp_path: Path) -> None:
    extra = {} if case == "no account" else {"WANDB_API_KEY": "x" * 40, "WANDB_BASE_URL": "http://127.0.0.1:9"}
    run = tmp_path / "run"
    argv = [*CLI, "fit", f"--data.root={features}", *FIT, "--budget.max_frames=50", f"--trainer.default_root_dir={run}"]
    start = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=_no_account_env(tmp_path, **extra))
    assert proc.returncode == 0, proc.stderr[-3000:]
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("W&B:")]
    assert len(warnings) == 1, proc.stderr[-3000:]
    assert ("no W&B account" if case == "no account" else "unreachable") in warnings[0] and "offline" in warnings[0]
    assert "Traceback" not in proc.stderr
    assert list((run / "wandb").glob("offline-run-*")), sorted(p.name for p in run.rglob("*"))
    assert time.monotonic() - start < 240  # no ~108 s wait for wandb's retries on top of the run


def test_evaluate_online_without_an_account_falls_back_before_writing(tiny_data: Path, tmp_path: Path) -> None:
    from embodied_aux.evaluate.result import EvalResult

    out = tmp_path / "eval"
    argv = [*CLI, "evaluate", f"--data.root={tiny_data}", "--task=objectnav", "--policy=expert", "--episodes=2",
            f"--out={out}", "--wandb_mode=online", "--progress=false"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=_no_account_env(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("W&B:")]
    assert len(warnings) == 1 and "no W&B account" in warnings[0], proc.stderr[-3000:]
    assert EvalResult.from_json(out / "evaluate.json").episodes  # whole, and logged offline beside it
    assert list((out / "wandb").glob("offline-run-*"))


# -- a zombie's or a dead process's lock ----------------------------------------------------------
def test_one_process_alive_check_a_zombie_and_a_dead_pid_are_not_running(tmp_path: Path) -> None:
    from embodied_aux.procs import alive
    from embodied_aux.study.launchers import _cmdline_mentions

    zombie = subprocess.Popen([sys.executable, "-c", "pass", str(tmp_path)])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and Path(f"/proc/{zombie.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
        time.sleep(0.05)
    try:
        assert not alive(zombie.pid) and not _cmdline_mentions(zombie.pid, str(tmp_path))
    finally:
        zombie.wait()
    assert not alive(dead_pid()) and not alive(0) and not alive(-1) and alive(os.getpid())
    import embodied_aux

    sources = [p for p in Path(embodied_aux.__file__).parent.rglob("*.py") if p.name != "procs.py"]
    assert not [p for p in sources if '"Z"' in p.read_text()], "a second process-alive check"


def test_a_study_lock_of_a_dead_process_is_taken_over(tmp_path: Path) -> None:
    from embodied_aux.study.cli import _StudyLock

    (tmp_path / ".study.lock").write_text(str(dead_pid()))
    with _StudyLock(tmp_path):
        assert (tmp_path / ".study.lock").read_text() == str(os.getpid())


# -- dataset.json: one reader, strict where it must be, tolerant of the rest --------------------------
@pytest.mark.parametrize("command", ["fit", "probe", "baselines", "embed", "evaluate", "make-data"])
def test_a_dataset_json_that_is_a_list_is_one_line_naming_the_file(command: str, features: Path, ckpt: Path,
                                                                    tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "data"
    shutil.copytree(features, root)
    (root / schema.DATASET_JSON).write_text("[1, 2, 3]")
    argv = {
        "fit": ["fit", f"--data.root={root}", *FIT, "--budget.max_frames=50", "--trainer.logger=false",
                f"--trainer.default_root_dir={tmp_path / 'run'}"],
        "probe": ["probe", f"--ckpt_path={ckpt}", f"--data.root={root}", f"--out={tmp_path / 'p'}"],
        "baselines": ["baselines", f"--data.root={root}", f"--out={tmp_path / 'b.json'}"],
        "embed": ["embed", str(root), f"--out={tmp_path / 'feat'}"],
        "evaluate": ["evaluate", f"--data.root={root}", "--task=objectnav", "--policy=expert", f"--out={tmp_path / 'e'}"],
        "make-data": ["make-data", "--preset", "tiny", "--out", str(root)],
    }[command]
    code, err = run_main(argv, capfd)
    line = check_one_line(code, err, str(root / schema.DATASET_JSON))
    assert "JSON object" in line and "list" in line


def test_unknown_dataset_keys_are_named_in_one_warning_and_generator_keys_too(tiny_data: Path, tmp_path: Path,
                                                                              capfd: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.data.validate import validate_dataset
    from embodied_aux.evaluate.episodes import dataset_settings

    root = tmp_path / "data"
    shutil.copytree(tiny_data, root)
    info = json.loads((root / schema.DATASET_JSON).read_text())
    info["notes"] = "made on the cluster"
    info["generator"]["lighting"] = "dusk"  # a setting a newer generator might add
    (root / schema.DATASET_JSON).write_text(json.dumps(info))
    capfd.readouterr()
    assert validate_dataset(root)["notes"] == "made on the cluster"  # fit's reader accepts it ...
    settings = dataset_settings(root)  # ... and so does evaluate's, which used to refuse it
    assert settings.seed == info["generator"]["seed"]
    validate_dataset(root)
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 2, lines  # each named once, however often the file is read
    assert "notes" in lines[0] and str(root / schema.DATASET_JSON) in lines[0]
    assert "lighting" in lines[1] and "generator" in lines[1]
    del info["generator"]["seed"]
    (root / schema.DATASET_JSON).write_text(json.dumps(info))
    from embodied_aux.errors import UserError

    with pytest.raises(UserError, match="'generator' lacks seed"):  # strict about what it needs
        dataset_settings(root)
