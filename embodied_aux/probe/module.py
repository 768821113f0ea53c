"""`ProbeModule`: Lightning wrapper that trains a `ProbeNet` on one downstream task.

Plain-data hyperparameters only (task, source checkpoint path, sizes, optimiser settings), so a
probe checkpoint loads with ``weights_only=True`` and a probe run resumes with the probe
Trainer's ``ckpt_path``. Logged metrics are ``{stage}/{task}/loss|acc3|acc1`` where stage is
``train``, ``val`` or ``test``; ``val`` and ``test`` are the splits evaluated (held-out houses).
"""
from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from lightning.pytorch.callbacks import BaseFinetuning
from torch import Tensor, nn
from torchmetrics import MeanMetric
from torchmetrics.classification import MulticlassAccuracy

from embodied_aux.artifacts import PROBE_TASKS, AgentSpec, PretrainedAgent, read_checkpoint
from embodied_aux.callbacks import stop_if_not_finite
from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.data.schema import NUM_ACTIONS
from embodied_aux.errors import UserError
from embodied_aux.pretrain import FrozenBackboneModule
from embodied_aux.probe.net import ProbeNet
from embodied_aux.probe.scores import EpisodeScorer
from embodied_aux.probe.tasks import score_mask
from embodied_aux.probe.vocab import IGNORE, step_targets

STAGES = ("train", "val", "test")

__all__ = ["FreezePretrained", "ProbeModule", "batch_targets", "load_probe_module"]


def batch_targets(batch: TrajectoryBatch, net: ProbeNet) -> Tensor:
    """long [B, T]: the k-step target unit of every scored step, :data:`IGNORE` elsewhere."""
    out = torch.full(batch.actions.shape, IGNORE, dtype=torch.long)
    actions = batch.actions.cpu().numpy()
    for i, n in enumerate(batch.lengths.tolist()):
        out[i, :n] = torch.from_numpy(step_targets(actions[i, :n], net.vocab, subdone="ignore"))
    tasks = batch.tasks or [net.task] * batch.batch_size
    scored = score_mask(tasks, batch.mask.cpu(), None if batch.return_start is None else batch.return_start.cpu(), batch.keys)
    out[~scored] = IGNORE
    return out.to(batch.actions.device)


class FreezePretrained(BaseFinetuning):
    """Freeze the probe's pretrained compressor and GRU before training, never unfreeze them.

    A `BaseFinetuning` so the freezing is part of the probe Trainer's callbacks and its optimizer
    bookkeeping is checkpointed and restored with the probe run. End-to-end probes skip it.
    """

    def freeze_before_training(self, pl_module: pl.LightningModule) -> None:
        net: ProbeNet = pl_module.net  # type: ignore[assignment]
        if not pl_module.hparams.get("end_to_end", False):
            net.freeze()  # no gradient, eval mode kept through .train(): the one place a probe freezes

    def finetune_function(self, pl_module: pl.LightningModule, epoch: int, optimizer: torch.optim.Optimizer) -> None:
        """Nothing to unfreeze: the pretrained modules stay frozen for the whole probe."""


class ProbeModule(FrozenBackboneModule):
    """Train the k-step readout (+ goal encoder and fusion) on one task.

    Args:
        task: ``objectnav`` or ``leave_and_return``.
        pretrained: the pretrained agent whose compressor and GRU are copied, frozen and probed
            (its backbone is shared). With ``end_to_end`` it only supplies backbone and sizes.
        spec: backbone and sizes when there is no pretrained agent (end-to-end only).
        end_to_end: train every module from random weights (the upper bound).
        num_object_types: size of the ObjectNav goal embedding table (``len(object_types)``).
        k: plan horizon.
        lr: AdamW learning rate of the new modules.
        weight_decay: AdamW weight decay.
        seed: seeds the initialisation of the new modules.
    """

    def __init__(
        self,
        task: str = "objectnav",
        pretrained: PretrainedAgent | None = None,
        spec: AgentSpec | None = None,
        end_to_end: bool = False,
        num_object_types: int = 1,
        k: int = 3,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if task not in PROBE_TASKS:
            raise UserError(f"probe task must be one of {', '.join(PROBE_TASKS)}, got {task!r}")
        if pretrained is not None:
            spec = pretrained.spec
            self.backbone = pretrained.backbone
        elif not end_to_end:
            raise UserError("a frozen probe needs a pretrained agent (--ckpt_path); use --end_to_end to train from scratch")
        elif spec is None:
            raise ValueError("an end-to-end probe without a pretrained agent needs its spec")
        else:
            self.backbone = spec.build_backbone()
        # plain data only, so a probe checkpoint loads with weights_only=True
        self.save_hyperparameters(ignore=["pretrained", "spec"])
        self.hparams.update(ckpt_path=None if pretrained is None or pretrained.path is None else str(pretrained.path),
                            backbone=spec.backbone, backbone_args=dict(spec.backbone_args), in_channels=spec.in_channels,
                            hidden_size=spec.hidden_size, prev_action_embed=spec.prev_action_embed)
        in_channels, hidden_size, prev_action_embed = spec.in_channels, spec.hidden_size, spec.prev_action_embed
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net = ProbeNet(task, in_channels, hidden_size, num_object_types, k, prev_action_embed)  # type: ignore[arg-type]
        if pretrained is not None and not end_to_end:
            self.net.load_pretrained(pretrained.agent)  # frozen by `FreezePretrained` when training starts
        # keys "m_<stage>": a ModuleDict key may not shadow nn.Module attributes such as ``train``
        self.metrics = nn.ModuleDict({
            f"m_{s}": nn.ModuleDict({
                "loss": MeanMetric(),
                "acc3": MulticlassAccuracy(num_classes=self.net.vocab.size, average="micro"),
                "acc1": MulticlassAccuracy(num_classes=NUM_ACTIONS, average="micro"),
            }) for s in STAGES
        })
        self.register_buffer("_first_action", torch.from_numpy(self.net.vocab.first_action), persistent=False)
        #: set by `run_probe` around the test evaluation: collects per-episode scores (`EpisodeScorer`)
        self.scorer: EpisodeScorer | None = None

    @property
    def task(self) -> str:
        return str(self.hparams.task)

    def forward(self, batch: TrajectoryBatch) -> Tensor:
        logits, _ = self.net(self.features(batch), batch.lengths, batch.mask, batch.goal_object, batch.return_start, batch.actions)
        return logits

    def _step(self, batch: TrajectoryBatch, stage: str) -> Tensor:
        targets = batch_targets(batch, self.net)
        valid = targets != IGNORE
        full = self(batch)
        logits = full[valid]
        tgt = targets[valid]
        if stage == "test" and self.scorer is not None:
            self._record(batch, full.argmax(-1), targets, valid)
        n = int(tgt.numel())
        loss = F.cross_entropy(logits, tgt) if n else logits.sum() * 0.0
        if n:
            m = self.metrics[f"m_{stage}"]
            pred = logits.argmax(-1)
            m["loss"].update(loss.detach(), weight=n)
            m["acc3"].update(pred, tgt)
            m["acc1"].update(self._first_action[pred], self._first_action[tgt])
            on_step = stage == "train"
            for name in ("loss", "acc3", "acc1"):
                self.log(f"{stage}/{self.task}/{name}", m[name], on_step=False, on_epoch=True, batch_size=n,
                         prog_bar=name == "acc3" and stage != "train", metric_attribute=f"metrics.m_{stage}.{name}")
            if on_step:
                stop_if_not_finite(self, loss, f"probe {self.task}")
                self.log(f"train/{self.task}/loss_step", loss.detach(), on_step=True, on_epoch=False, batch_size=n)
        return loss

    def _record(self, batch: TrajectoryBatch, pred: Tensor, targets: Tensor, valid: Tensor) -> None:
        """Per-episode counts of the test evaluation (every episode, also one with no scored step)."""
        assert self.scorer is not None
        pred, targets, valid = pred.cpu().numpy(), targets.cpu().numpy(), valid.cpu().numpy()
        keys = batch.keys or [f"episode{i}" for i in range(batch.batch_size)]
        for i, key in enumerate(keys):
            self.scorer.add(key, targets[i][valid[i]], pred[i][valid[i]])

    def training_step(self, batch: TrajectoryBatch, batch_idx: int) -> Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch: TrajectoryBatch, batch_idx: int) -> None:
        self._step(batch, "val")

    def test_step(self, batch: TrajectoryBatch, batch_idx: int) -> None:
        self._step(batch, "test")

    def frozen_state(self) -> dict[str, Tensor]:
        """Copies of the frozen modules' weights (to check they are unchanged after probing)."""
        return {f"{i}.{k}": v.detach().cpu().clone() for i, m in enumerate(self.net.frozen_modules()) for k, v in m.state_dict().items()}


def load_probe_module(path: str | Path, map_location: str | torch.device = "cpu") -> ProbeModule:
    """Rebuild a trained `ProbeModule` (backbone, frozen agent, goal encoder, fusion, readout) from a
    probe run's ``checkpoints/last.ckpt``, in eval mode.

    The hyperparameters are plain data (``weights_only=True``) and state the probe's sizes and
    backbone, so the pretraining checkpoint it was probed from is not needed.
    """
    path = Path(path)
    ckpt = read_checkpoint(path, map_location=map_location, where="--ckpt_path: ", noun="probe checkpoint")
    hp = dict(ckpt.get("hyper_parameters", {}))
    if "task" not in hp or "num_object_types" not in hp or not any(k.startswith("net.") for k in ckpt.get("state_dict", {})):
        raise UserError(f"--ckpt_path: {path}: not a probe checkpoint (expected a probe run's checkpoints/last.ckpt; "
                        f"a pretraining checkpoint must be probed first with 'embodied-aux probe')")
    # Everything the probe needs is in its own checkpoint (the frozen agent's copy included), so it is
    # rebuilt from its recorded spec; the pretraining checkpoint it came from need not exist any more.
    spec = AgentSpec(in_channels=int(hp["in_channels"]), goal_dim=0, hidden_size=int(hp["hidden_size"]),
                     prev_action_embed=int(hp["prev_action_embed"]), backbone=str(hp["backbone"]),
                     backbone_args=dict(hp.get("backbone_args") or {}))
    keys = ("num_object_types", "k", "lr", "weight_decay", "seed")
    module = ProbeModule(task=hp["task"], spec=spec, end_to_end=True, **{k: hp[k] for k in keys if k in hp})
    module.load_state_dict(ckpt["state_dict"])
    module.hparams.update(end_to_end=bool(hp.get("end_to_end")), ckpt_path=hp.get("ckpt_path"))
    if not hp.get("end_to_end"):
        module.net.freeze()
    return module.eval()
