"""`embodied-aux fit` end to end on tiny data: checkpoint, run.json, print_config round trip, W&B, errors."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from embodied_aux.cli import main
from embodied_aux.pretrain import load_pretrained_agent

FAST = [
    "--model.backbone_args.channels=16", "--model.hidden_size=32", "--budget.max_frames=600",
    "--data.max_frames_per_batch=300", "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false",
    "--probe.enabled=false",
]


def _fit(tmp_path: Path, data: Path, *extra: str) -> Path:
    run = tmp_path / "run"
    main(["fit", f"--data.root={data}", f"--trainer.default_root_dir={run}", "--trainer.logger=false", *FAST, *extra])
    return run


def test_fit_leaves_a_plain_data_checkpoint_and_summary(tmp_path: Path, tiny_data: Path) -> None:
    run = _fit(tmp_path, tiny_data, "--loss=imitation", "--loss_args.label_smoothing=0.1")
    summary = json.loads((run / "run.json").read_text())
    assert summary["status"] == "finished" and summary["loss_name"] == "imitation"
    assert summary["loss_args"] == {"label_smoothing": 0.1} and summary["frames"] >= 600
    assert "val/loss" in summary["pretrain_metrics"] and "val/action_acc" in summary["pretrain_metrics"]
    ckpt = Path(summary["best_checkpoint"])
    assert ckpt.is_file() and (run / "checkpoints" / "last.ckpt").is_file()
    raw = torch.load(ckpt, weights_only=True)  # no pickled modules anywhere
    hp = raw["hyper_parameters"]
    assert hp["loss_name"] == "imitation" and hp["loss_args"] == {"label_smoothing": 0.1}
    assert hp["backbone"] == "random_conv" and hp["in_channels"] == 16 and hp["loss_version"]
    parts = load_pretrained_agent(ckpt)
    assert parts.agent.hidden_size == 32 and parts.agent.compressor.in_channels == 16


def test_goal_objective_builds_goal_fusion(tmp_path: Path, tiny_data: Path) -> None:
    run = _fit(tmp_path, tiny_data, "--loss=hindsight_obs")
    parts = load_pretrained_agent(json.loads((run / "run.json").read_text())["best_checkpoint"])
    assert parts.agent.goal_fusion is not None and parts.agent.goal_dim == 8


def test_print_config_round_trips(tmp_path: Path, tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["fit", f"--data.root={tiny_data}", "--loss=cpca", "--loss_args.horizon=8", "--trainer.logger=false", *FAST]
    with pytest.raises(SystemExit):
        main([*args, "--print_config"])
    first = capsys.readouterr().out
    assert "loss: cpca" in first and "horizon: 8" in first
    cfg = tmp_path / "config.yaml"
    cfg.write_text(first)
    with pytest.raises(SystemExit):
        main(["fit", f"--config={cfg}", "--print_config"])
    assert capsys.readouterr().out == first


def test_unknown_loss_lists_installed_names(tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fit", f"--data.root={tiny_data}", "--loss=imitatoin", "--trainer.logger=false"])
    assert exc.value.code != 0
    err = capsys.readouterr().err
    assert "imitatoin" in err and "hindsight_traj" in err and "imitation" in err


def test_misspelt_loss_argument_is_one_line_naming_the_objective(tmp_path: Path, tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fit", f"--data.root={tiny_data}", "--loss=cpca", "--loss_args.horizn=8", "--trainer.logger=false",
              f"--trainer.default_root_dir={tmp_path}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cpca" in err[0] and "horizn" in err[0]


def test_missing_dataset_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fit", f"--data.root={tmp_path / 'nope'}", "--trainer.logger=false"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dataset.json" in err[0]


def test_wandb_offline_is_the_default_and_writes_a_run(tmp_path: Path, tiny_data: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delenv("WANDB_MODE")  # as on a machine with no W&B account and no settings
    monkeypatch.setenv("NETRC", str(tmp_path / "no-netrc"))
    run = tmp_path / "run"
    # log every step: the tiny dataset has fewer batches than the default interval (Lightning warns)
    main(["fit", f"--data.root={tiny_data}", f"--trainer.default_root_dir={run}", "--trainer.log_every_n_steps=1", *FAST])
    err = capsys.readouterr().err
    assert "offline" in err
    assert "anonymous" not in err  # Lightning's unset anonymous=None no longer reaches wandb.init (it warned)
    runs = list((run / "wandb").glob("offline-run-*"))
    assert runs, list(run.rglob("*"))[:20]
    assert os.environ["WANDB_MODE"] == "offline"
    import wandb

    assert wandb.run is None  # the command closed its run: the next one in this process starts afresh


@pytest.mark.slow
def test_ddp_two_cpu_processes_odd_shards(tmp_path: Path, tiny_data: Path) -> None:
    """`strategy=ddp` relaunches the script, so it runs as a subprocess with a timeout (never inside pytest)."""
    shards = sorted(p.name for p in tiny_data.glob("train-*.tar"))
    assert len(shards) % 2 == 1, shards
    run = tmp_path / "ddp"
    env = {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    cmd = [sys.executable, "-m", "embodied_aux", "fit", f"--data.root={tiny_data}", f"--trainer.default_root_dir={run}",
           "--trainer.logger=false", "--trainer.strategy=ddp", "--trainer.devices=2", "--trainer.accelerator=cpu",
           "--data.num_workers=2", "--trainer.max_epochs=2", "--budget.max_frames=100000", *FAST[:2], *FAST[3:]]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((run / "run.json").read_text())
    assert summary["status"] == "finished" and summary["steps"] > 0
    assert Path(summary["best_checkpoint"]).is_file()


def test_probe_tasks_missing_from_the_data_fail_before_training(tmp_path: Path, tiny_data: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.sim.cli import make_data_main

    data = tmp_path / "explore-only"
    make_data_main(["--preset", "tiny", "--out", str(data), "--tasks", "explore", "--houses", "4"])
    capsys.readouterr()
    args = [a for a in FAST if a != "--probe.enabled=false"]
    with pytest.raises(SystemExit) as exc:
        main(["fit", f"--data.root={data}", f"--trainer.default_root_dir={tmp_path / 'run'}", "--trainer.logger=false",
              "--probe.tasks=[objectnav]", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--probe.tasks" in err[0] and "objectnav" in err[0]
    assert not list((tmp_path / "run").rglob("*.ckpt"))


def test_bad_probe_option_is_one_line(tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fit", f"--data.root={tiny_data}", "--trainer.logger=false", "--probe.tasks=[random_walk]"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--probe.tasks" in err[0] and "random_walk" in err[0]


def test_objective_without_arguments_builds(monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.losses import AuxLoss, registry
    from embodied_aux.pretrain import build_loss

    class NoArgs(AuxLoss):
        """An objective with no hyperparameters at all."""

    monkeypatch.setitem(registry._REGISTERED, "no_args_for_test", NoArgs)  # undone after the test
    assert isinstance(build_loss("no_args_for_test", None), NoArgs)


def test_fit_trains_under_bf16_mixed_precision_on_cpu(tmp_path: Path, tiny_data: Path) -> None:
    """The autocast path end to end: convolutions and the GRU's input projection in bf16, the
    recurrence in float32, weights and checkpoint in float32, a finite loss that was optimised."""
    run = _fit(tmp_path, tiny_data, "--loss=imitation", "--trainer.precision=bf16-mixed")
    summary = json.loads((run / "run.json").read_text())
    assert summary["status"] == "finished"
    assert all(torch.isfinite(torch.tensor(v)) for k, v in summary["pretrain_metrics"].items() if "loss" in k)
    state = torch.load(summary["best_checkpoint"], weights_only=True)["state_dict"]
    assert all(v.dtype == torch.float32 for k, v in state.items() if k.startswith("agent.") and v.is_floating_point())


def test_drop_unset_wandb_anonymous_keeps_an_explicit_setting(tmp_path: Path) -> None:
    from lightning.pytorch.loggers import WandbLogger

    from embodied_aux.training_cli import drop_unset_wandb_anonymous

    unset, explicit = WandbLogger(save_dir=str(tmp_path), offline=True), WandbLogger(save_dir=str(tmp_path), offline=True, anonymous=True)
    assert unset._wandb_init["anonymous"] is None  # what Lightning hands wandb.init by default
    drop_unset_wandb_anonymous(unset)
    drop_unset_wandb_anonymous(explicit)
    assert "anonymous" not in unset._wandb_init and explicit._wandb_init["anonymous"] == "allow"
    drop_unset_wandb_anonymous(object())  # any other logger: nothing to do


def test_a_second_fit_in_the_process_follows_its_own_wandb_mode(tmp_path: Path, tiny_data: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """wandb reads WANDB_MODE once per session: a fit with W&B disabled, then an offline one in the
    same process, wrote no run until the first fit ended wandb's session (`finish_wandb`)."""
    runs = {}
    for mode in ("disabled", "offline"):
        monkeypatch.setenv("WANDB_MODE", mode)
        runs[mode] = tmp_path / mode
        main(["fit", f"--data.root={tiny_data}", f"--trainer.default_root_dir={runs[mode]}", "--trainer.log_every_n_steps=1", *FAST])
    assert not list(runs["disabled"].glob("wandb/offline-run-*"))
    assert list(runs["offline"].glob("wandb/offline-run-*")), list(runs["offline"].rglob("*"))[:20]


@pytest.mark.parametrize("storage", ["features", "frames"])
def test_resume_from_a_checkpoint_file_continues_the_run(storage: str, tmp_path: Path, tiny_data: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """``--ckpt_path=RUN/checkpoints/last.ckpt`` resumes as ``--ckpt_path=last`` does, also on a
    feature dataset, whose checkpoint records nested backbone arguments that no option accepts."""
    from embodied_aux.backbones.embed import embed_dataset

    data = tiny_data
    if storage == "features":
        data = tmp_path / "features"
        embed_dataset(tiny_data, data, "random_conv", {"channels": 16}, device="cpu", progress=False)
    fast = [a for a in FAST if not a.startswith(("--budget.", "--model.backbone_args"))]
    if storage == "frames":
        fast.append("--model.backbone_args.channels=16")
    run = tmp_path / "run"
    base = ["fit", f"--data.root={data}", f"--trainer.default_root_dir={run}", "--trainer.logger=false", *fast]
    main([*base, "--trainer.max_epochs=1"])
    last = run / "checkpoints" / "last.ckpt"
    first = torch.load(last, weights_only=True)
    assert first["epoch"] == 0 and first["global_step"] > 0
    main([*base, "--trainer.max_epochs=2", f"--ckpt_path={last}"])
    summary = json.loads((run / "run.json").read_text())
    assert summary["status"] == "finished" and summary["steps"] == 2 * first["global_step"]  # one more epoch, not two from scratch

    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:  # another objective than the checkpoint's: one line naming the option
        main([*base, "--trainer.max_epochs=3", "--loss=inv_dyn", f"--ckpt_path={last}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--ckpt_path:" in err and 'trained with --loss="imitation"' in err and '"inv_dyn"' in err
