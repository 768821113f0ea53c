"""Probe runs end to end on tiny synthetic data: frozen weights untouched, no gradient into them,
resume from the probe's own checkpoint, the LeaveAndReturn goal sees only first-phase frames."""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from embodied_aux.artifacts import PretrainedAgent

from embodied_aux.data import schema
from embodied_aux.data.shards import encode_episode, write_shard

# Lightning 2.6's CombinedLoader uses torch's deprecated pytree LeafSpec (torch 2.13): not ours to fix.
pytestmark = pytest.mark.filterwarnings("ignore:.*treespec, LeafSpec:FutureWarning")

CHANNELS, HIDDEN = 8, 16
OBJECT_TYPES = ["apple", "bed", "chair"]


def write_probe_dataset(root: Path, episodes_per_split: int = 8, seed: int = 0) -> Path:
    """explore / objectnav / leave_and_return episodes with tiny float16 features, 1 shard per split."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    counts: dict[str, dict[str, int]] = {}
    for split in schema.SPLITS:
        samples, counts[split] = [], {"explore": 0, "objectnav": 0, "leave_and_return": 0, "frames": 0}
        for i in range(episodes_per_split * 3):
            task = ("explore", "objectnav", "leave_and_return")[i % 3]
            n = int(rng.integers(2, 12))
            actions = rng.integers(0, 6, size=n).astype(np.int8)
            if task == "explore" and n > 3:
                actions[n // 2] = schema.SUBDONE
            actions[-1] = schema.DONE
            meta = {"task": task, "house": f"{split}-{i % 4}", "split": split,
                    "goal_object": int(rng.integers(3)) if task == "objectnav" else None,
                    "return_start": int(max(1, n // 2)) if task == "leave_and_return" else None}
            feats = rng.standard_normal((n, CHANNELS, 7, 7)).astype(np.float16)
            samples.append(encode_episode(f"ep_{i:05d}", actions, meta, features=feats))
            counts[split][task] += 1
            counts[split]["frames"] += n
        write_shard(root / schema.shard_name(split, 0), samples)
    info = {"format_version": schema.FORMAT_VERSION, "action_names": list(schema.ACTION_NAMES), "object_types": OBJECT_TYPES,
            "tasks": ["explore", "objectnav", "leave_and_return"], "storage": "features", "feature_shape": [CHANNELS, 7, 7],
            "backbone": {"name": "synthetic", "args": {}}, "counts": counts,
            "shards": {s: [schema.shard_name(s, 0)] for s in schema.SPLITS}}
    (root / schema.DATASET_JSON).write_text(json.dumps(info))
    return root


def write_pretrain_checkpoint(path: Path, loss_name: str = "imitation") -> Path:
    """A pretraining checkpoint as `PretrainModule` saves it (untrained weights are fine here)."""
    from embodied_aux.losses.registry import get_entry
    from embodied_aux.pretrain import PretrainModule

    torch.manual_seed(0)
    loss = get_entry(loss_name).load()()  # built here: pretrain.build_loss mis-instantiates (reported)
    module = PretrainModule(loss_name=loss_name, backbone="precomputed", backbone_args={"channels": CHANNELS},
                            hidden_size=HIDDEN, loss=loss)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


@pytest.fixture(scope="module")
def probe_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_probe_dataset(tmp_path_factory.mktemp("probe") / "data")


@pytest.fixture(scope="module")
def pretrain_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_pretrain_checkpoint(tmp_path_factory.mktemp("ckpt") / "model.ckpt")


@pytest.mark.parametrize("task", ["objectnav", "leave_and_return"])
def test_probe_trains_and_leaves_frozen_weights_identical(task: str, probe_data: Path, pretrain_ckpt: Path, tmp_path: Path) -> None:
    from embodied_aux.pretrain import load_pretrained_agent
    from embodied_aux.probe.run import ProbeSettings, run_probe

    before = {k: v.clone() for k, v in load_pretrained_agent(pretrain_ckpt).agent.state_dict().items()}
    res = run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, ProbeSettings(task=task, seed=0, max_frames=300, max_frames_per_batch=64, lr=1e-2, save_every_n_steps=2), out_dir=tmp_path / "p")
    assert res.frozen_unchanged is True
    assert res.frames >= 300 and res.steps > 0
    assert set(res.metrics) == {"val", "test"}
    for split in ("val", "test"):  # both splits actually evaluated (not an empty dict)
        assert set(res.metrics[split]) == {"acc3", "acc1", "loss"}, res.metrics
    assert 0.0 <= res.acc3 <= res.acc1 <= 1.0
    # the checkpoint file itself is untouched, and the probe checkpoint holds the same frozen weights
    after = load_pretrained_agent(pretrain_ckpt).agent.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    probe_state = torch.load(tmp_path / "p" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    for name in ("compressor", "state_encoder"):
        for key, value in before.items():
            if key.startswith(name):
                assert torch.equal(probe_state[f"net.agent.{key}"], value), key
    assert json.loads((tmp_path / "p" / "result.json").read_text())["acc3"] == res.acc3
    # per-episode scores of the test evaluation: the same acc3/acc1 as the torchmetrics ones, every
    # test episode once, and a CI around every accuracy that has one
    from embodied_aux.probe.episodes import iter_episode_actions
    from embodied_aux.probe.scores import EpisodeScores, episode_id

    scores = EpisodeScores.load(res.episodes)
    assert sorted(scores.keys) == sorted(episode_id(e.key) for e in iter_episode_actions(probe_data, "test", [task]))
    assert scores.accuracy("acc3") == pytest.approx(res.acc3) and scores.accuracy("acc1") == pytest.approx(res.acc1)
    assert res.acc3_nontrivial == scores.accuracy("acc3_nontrivial") and set(res.plan_classes) == {"forward", "turn", "back", "done"}
    assert (scores.scored["acc3_nontrivial"] <= scores.scored["acc3"]).all()
    low, high = res.interval("acc3")
    assert low <= res.acc3 <= high and high - low > 0


@pytest.mark.parametrize("end_to_end", [False, True])
def test_saved_checkpoint_holds_the_final_weights_and_reproduces_acc3(end_to_end: bool, probe_data: Path, pretrain_ckpt: Path,
                                                                      tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """last.ckpt is the final step's weights (not the last multiple of save_every_n_steps), so
    evaluating it gives result.json's acc3 exactly; it is the whole training state, saved without
    Lightning's "weights_only was not set" line."""
    from embodied_aux.data.datamodule import TrajectoryDataModule
    from embodied_aux.probe.module import load_probe_module
    from embodied_aux.probe.run import ProbeSettings, run_probe

    caplog.set_level(logging.INFO, logger="lightning.pytorch")
    res = run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, ProbeSettings(task="objectnav", seed=0, max_frames=300, max_frames_per_batch=32, end_to_end=end_to_end, lr=1e-2, save_every_n_steps=5), out_dir=tmp_path / "p")
    assert res.steps > 5 and res.steps % 5 != 0, res.steps  # the stop step is not a periodic save: the case that was broken
    last = Path(res.checkpoint)
    assert last == tmp_path / "p" / "checkpoints" / "last.ckpt"
    saved = torch.load(last, weights_only=True)
    assert saved["global_step"] == res.steps and saved["optimizer_states"] and "loops" in saved
    assert "weights_only` was not set" not in caplog.text
    module = load_probe_module(last)
    trainer = pl.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False)
    dm = TrajectoryDataModule(str(probe_data), tasks=["objectnav"], val_split=None, test_split="test", max_frames_per_batch=32, seed=0)
    (metrics,) = trainer.test(module, datamodule=dm, verbose=False)
    assert metrics["test/objectnav/acc3"] == res.acc3
    assert json.loads((tmp_path / "p" / "result.json").read_text())["acc3"] == res.acc3


def test_load_probe_module_rejects_a_pretraining_checkpoint(pretrain_ckpt: Path, tmp_path: Path) -> None:
    from embodied_aux.errors import UserError
    from embodied_aux.probe.module import load_probe_module

    with pytest.raises(UserError, match="not a probe checkpoint"):
        load_probe_module(pretrain_ckpt)
    with pytest.raises(UserError, match="not found"):
        load_probe_module(tmp_path / "missing.ckpt")


class Interrupt(Exception):
    pass


class InterruptAt(pl.Callback):
    """Fail the probe at the start of the step after ``step`` (the checkpoint of ``step`` is on disk)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int) -> None:
        if trainer.global_step == self.step:
            raise Interrupt(f"interrupted at step {self.step}")


class FirstStep(pl.Callback):
    def __init__(self) -> None:
        self.first: int | None = None

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.first = int(trainer.global_step)


# The interrupted probe resumes mid-epoch on purpose; Lightning cautions about it because it cannot
# tell that our datamodule resumes the epoch's data where it stopped (docs/probe.md).
@pytest.mark.filterwarnings("ignore:You're resuming from a checkpoint that ended before the epoch ended")
def test_probe_resumes_from_its_own_checkpoint(probe_data: Path, pretrain_ckpt: Path, tmp_path: Path) -> None:
    from embodied_aux.probe.run import ProbeSettings, run_probe

    kw = ProbeSettings(task="objectnav", seed=1, max_frames=400, max_frames_per_batch=48, save_every_n_steps=3, val_split=None)
    full = run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, kw, out_dir=tmp_path / "full")
    assert full.steps > 4
    with pytest.raises(Interrupt):
        run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, kw, out_dir=tmp_path / "cut", callbacks=[InterruptAt(3)])
    assert not (tmp_path / "cut" / "result.json").exists()
    saved = torch.load(tmp_path / "cut" / "checkpoints" / "last.ckpt", weights_only=True)
    assert saved["global_step"] == 3
    first = FirstStep()
    resumed = run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, kw, out_dir=tmp_path / "cut", callbacks=[first])
    assert first.first == 3  # continued from the saved step, not from 0
    assert resumed.resumed_from and resumed.frames >= 400
    assert resumed.frozen_unchanged is True
    # a mid-epoch resume replays the rest of the same epoch (the datamodule records how many of its
    # batches were trained on), so it ends where the uninterrupted run ends: same steps, same frames,
    # same accuracy (the issue measured 214 against 213 steps when it restarted with the next epoch)
    assert (resumed.steps, resumed.frames) == (full.steps, full.frames)
    assert resumed.acc3 == pytest.approx(full.acc3, abs=1e-6) and resumed.acc1 == pytest.approx(full.acc1, abs=1e-6)
    # a finished probe is not run again, and different settings in the same folder are refused
    assert run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, kw, out_dir=tmp_path / "cut") == resumed
    from embodied_aux.errors import UserError

    with pytest.raises(UserError, match="max_frames"):
        run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, kw.replace(max_frames=500), out_dir=tmp_path / "cut")


def test_skipping_the_val_pass_changes_no_test_figure(probe_data: Path, pretrain_ckpt: Path, tmp_path: Path) -> None:
    """The study's probes skip the val pass (``val_split=None``): training and the test evaluation are
    the same to the last bit, and a probe folder resumes whichever the earlier run did."""
    from embodied_aux.probe.run import ProbeSettings, run_probe
    from embodied_aux.probe.scores import EpisodeScores

    runs = {split: run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, ProbeSettings(task="leave_and_return", seed=0, max_frames=200, max_frames_per_batch=64, val_split=split), out_dir=tmp_path / str(split))
            for split in ("val", None)}
    with_val, without = runs["val"], runs[None]
    assert set(with_val.metrics) == {"val", "test"} and set(without.metrics) == {"test"}
    assert without.metrics["test"] == with_val.metrics["test"] and (without.steps, without.frames) == (with_val.steps, with_val.frames)
    a, b = EpisodeScores.load(with_val.episodes), EpisodeScores.load(without.episodes)
    assert a.keys == b.keys and all(np.array_equal(a.correct[m], b.correct[m]) and np.array_equal(a.scored[m], b.scored[m]) for m in a.scored)
    again = run_probe(PretrainedAgent.load(pretrain_ckpt), probe_data, ProbeSettings(task="leave_and_return", seed=0, max_frames=200, max_frames_per_batch=64, val_split="val"), out_dir=tmp_path / "None")
    assert again.acc3 == without.acc3 and set(again.metrics) == {"test"}  # the finished run, not a new one
