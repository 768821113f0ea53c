"""FreezeAndProbe after a (tiny) pretraining fit: probe.json beside the checkpoint, metrics in W&B offline."""
from __future__ import annotations

from pathlib import Path

from embodied_aux.artifacts import ProbeSummary

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from tests.test_probe_run import CHANNELS, HIDDEN, write_probe_dataset

pytestmark = [
    # Lightning 2.6's CombinedLoader uses torch's deprecated pytree LeafSpec (torch 2.13): not ours to fix.
    pytest.mark.filterwarnings("ignore:.*treespec, LeafSpec:FutureWarning"),
    # wandb/Lightning internals on offline runs (anonymous setting, pydantic, ...): not ours to fix.
    pytest.mark.filterwarnings("ignore::UserWarning:wandb"),
    pytest.mark.filterwarnings("ignore::FutureWarning:wandb"),
]


def test_callback_writes_probe_json_and_logs_to_wandb_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lightning.pytorch.loggers import WandbLogger

    from embodied_aux.data.datamodule import TrajectoryDataModule
    from embodied_aux.losses.registry import get_entry
    from embodied_aux.pretrain import PretrainModule
    from embodied_aux.probe.callback import FreezeAndProbe

    for var in ("WANDB_DIR", "WANDB_DATA_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "wandb-env" / var.lower()))
    monkeypatch.setenv("WANDB_MODE", "offline")
    data = write_probe_dataset(tmp_path / "data")
    torch.manual_seed(0)
    model = PretrainModule(loss_name="imitation", backbone="precomputed", backbone_args={"channels": CHANNELS},
                           hidden_size=HIDDEN, loss=get_entry("imitation").load()())
    dm = TrajectoryDataModule(str(data), tasks="explore", max_frames_per_batch=64, num_workers=0, batches_per_epoch=2)
    logger = WandbLogger(offline=True, save_dir=str(tmp_path / "run"), project="test-probe")
    probe = FreezeAndProbe(tasks=["objectnav", "leave_and_return"], seeds=[0, 1], max_frames=120, max_frames_per_batch=64, lr=1e-2)
    ckpt_cb = ModelCheckpoint(dirpath=tmp_path / "run" / "ckpts", monitor="val/loss", mode="min", save_last=True)
    trainer = pl.Trainer(max_epochs=2, logger=logger, callbacks=[ckpt_cb, probe], default_root_dir=str(tmp_path / "run"),
                         enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0, accelerator="cpu",
                         log_every_n_steps=1)
    trainer.fit(model, datamodule=dm)

    best = Path(ckpt_cb.best_model_path)
    assert best.is_file()
    summary = ProbeSummary.from_json(best.parent / "probe.json")
    assert summary.checkpoint == str(best) and summary == probe.summary
    for task in ("objectnav", "leave_and_return"):
        runs = summary.of(task)
        assert sorted(r.seed for r in runs) == [0, 1]
        accs = [r.acc3 for r in runs]
        assert summary.best(task) == max(accs) and summary.mean(task) == pytest.approx(sum(accs) / 2)
        assert sum(r.frames for r in runs) >= 240 and all(r.frozen_unchanged for r in runs)
        assert all(r.wall_time_s > 0 for r in runs)
    assert probe.state_dict()["results"].keys() == {"objectnav/0", "objectnav/1", "leave_and_return/0", "leave_and_return/1"}

    logged = dict(logger.experiment.summary)
    import wandb

    wandb.finish()
    offline = list((tmp_path / "run" / "wandb").glob("offline-run-*"))
    assert offline, "no offline W&B run directory"
    assert list(offline[0].glob("run-*.wandb")), "no offline run file for 'wandb sync'"
    assert logged["probe/objectnav/acc3"] == pytest.approx(summary.best("objectnav"))
    assert logged["probe/objectnav/loss"] == pytest.approx(summary.best("objectnav", "loss"))  # lowest loss
    assert "probe/leave_and_return/seed1/acc1" in logged


def test_without_a_checkpoint_on_disk_the_live_module_is_probed_and_nothing_is_saved_for_it(tmp_path: Path) -> None:
    """No checkpointing: `FreezeAndProbe` hands `run_probe` the live agent (no pretraining checkpoint
    written to reload), and its numbers are those of probing a saved copy of the same weights."""
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.data.datamodule import TrajectoryDataModule
    from embodied_aux.losses.registry import get_entry
    from embodied_aux.pretrain import PretrainModule
    from embodied_aux.probe.callback import FreezeAndProbe
    from embodied_aux.probe.run import ProbeSettings, run_probe

    data = write_probe_dataset(tmp_path / "data")
    torch.manual_seed(0)
    model = PretrainModule(loss_name="imitation", backbone="precomputed", backbone_args={"channels": CHANNELS},
                           hidden_size=HIDDEN, loss=get_entry("imitation").load()())
    dm = TrajectoryDataModule(str(data), tasks="explore", max_frames_per_batch=64, num_workers=0, batches_per_epoch=2)
    probe = FreezeAndProbe(tasks=["objectnav"], seeds=[0], max_frames=120, max_frames_per_batch=64, lr=1e-2)
    run = tmp_path / "run"
    trainer = pl.Trainer(max_epochs=1, logger=False, callbacks=[probe], enable_checkpointing=False, default_root_dir=str(run),
                         enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0, accelerator="cpu")
    trainer.fit(model, datamodule=dm)

    summary = ProbeSummary.from_json(run / "probe.json")
    assert summary == probe.summary and summary.checkpoint is None
    (live,) = summary.of("objectnav")
    assert live.ckpt_path is None and live.frozen_unchanged
    pretraining_ckpts = [p for p in run.rglob("*.ckpt") if "probe" not in p.relative_to(run).parts]
    assert pretraining_ckpts == []  # only the probe's own checkpoints/last.ckpt exist

    saved = PretrainedAgent.from_module(model).save(tmp_path / "copy" / "model.ckpt")
    reloaded = run_probe(PretrainedAgent.load(saved), str(data), ProbeSettings(task="objectnav", seed=0, max_frames=120, lr=1e-2, max_frames_per_batch=64, accelerator="cpu", devices=1), out_dir=tmp_path / "copy" / "probe", progress_bar=False)
    assert (live.acc3, live.acc1, live.loss, live.frames, live.steps) == (
        reloaded.acc3, reloaded.acc1, reloaded.loss, reloaded.frames, reloaded.steps)
    assert live.metrics == reloaded.metrics
