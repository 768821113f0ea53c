"""`PretrainModule`: the agent plus one `AuxLoss`, trained on trajectory shards.

The objective is chosen by its entry-point name and arguments (plain data), so a checkpoint records
``loss_name`` and ``loss_args`` and loads with ``torch.load(weights_only=True)``; no module ever goes
into the hyperparameters.
"""
from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from torch import Tensor, nn

from embodied_aux.artifacts import AgentSpec, PretrainedAgent
from embodied_aux.callbacks import stop_if_not_finite
from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.errors import OptionError, UserError
from embodied_aux.losses.base import AgentDims, AuxLoss, run_objective
from embodied_aux.models.action_embedding import PREV_ACTION_EMBED
from embodied_aux.models.agent import AgentOutput


def build_loss(loss_name: str, loss_args: dict[str, Any] | None) -> AuxLoss:
    """Objective ``loss_name`` with ``loss_args`` (`embodied_aux.losses.create_loss`, the one builder)."""
    from embodied_aux.losses.registry import create_loss

    return create_loss(loss_name, **dict(loss_args or {}))


def plugin_version(loss_name: str) -> str:
    from embodied_aux.losses.registry import discover_losses

    entry = discover_losses().get(loss_name)
    return entry.version if entry else ""


def adamw(params: list[nn.Parameter], lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW with PyTorch's fused kernel where the parameters' device has one (CPU from torch 2.4, CUDA).

    Why: on CPU ``torch.optim.AdamW`` defaults to its per-tensor loop, 9-20 ms a step for the
    agent's ~4M parameters (a LeaveAndReturn probe trains ~3M: its goal GRU) against ~3 ms fused,
    one pass over each tensor (``benchmarks/bench_recurrence.py``; docs/performance.md, *Few-row
    matmuls*). Same update; the fused kernel rounds differently in the last bits. Elsewhere, or on
    a torch without the kernel for that device, the default implementation.
    """
    try:
        return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, fused=True)
    except (RuntimeError, ValueError, TypeError):  # no fused kernel for this device or dtype here
        return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)


DEFAULT_BACKBONE = "random_conv"  # for simulator frames; feature datasets get ``precomputed`` (`resolve_backbone`)
DEFAULT_HIDDEN_SIZE = 512  # the GRU belief size of the reference study


class FrozenBackboneModule(pl.LightningModule):
    """What pretraining and the probe share: a frozen ``self.backbone`` that stays in eval mode,
    its features on real frames only, and AdamW over the trainable parameters
    (``hparams.lr``, ``hparams.weight_decay``; `adamw`)."""

    backbone: nn.Module

    def features(self, batch: TrajectoryBatch) -> Tensor:
        """Backbone features V [B, T, C, 7, 7]: precomputed, or the frozen backbone on real frames only."""
        from embodied_aux.backbones import batch_features

        return batch_features(self.backbone, batch)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return adamw([p for p in self.parameters() if p.requires_grad], lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)

    def train(self, mode: bool = True) -> FrozenBackboneModule:
        super().train(mode)
        self.backbone.eval()  # frozen: batch-norm statistics and dropout never change
        return self


class PretrainModule(FrozenBackboneModule):
    """Pretrain compressor + GRU (+ goal fusion) with one auxiliary objective.

    Args:
        loss_name: entry-point name of the objective (``embodied-aux losses`` lists them).
        loss_args: the objective's keyword arguments, plain data.
        backbone: frozen visual backbone name (``random_conv``, ``clip_rn50``, ``precomputed``);
            None picks the dataset's default (``random_conv`` for frames, ``precomputed`` for features).
        backbone_args: its keyword arguments (e.g. ``{"channels": 128, "seed": 0}``).
        in_channels: backbone feature channels; filled from the backbone when None.
        hidden_size: GRU belief size (512 in the reference study).
        prev_action_embed: size of the previous-action embedding the GRU reads beside O (6, as in
            ProcTHOR-RL; 0 for the plain 1568-d GRU input). See `Agent` and docs/architecture.md.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        seed: seeds the per-step generator every objective samples from.
        loss: an already-built objective (programmatic use); overrides ``loss_name``/``loss_args``
            for the forward pass but is never saved in hyperparameters.
    """

    def __init__(
        self,
        loss_name: str = "imitation",
        loss_args: dict[str, Any] | None = None,
        backbone: str | None = None,
        backbone_args: dict[str, Any] | None = None,
        in_channels: int | None = None,
        hidden_size: int = DEFAULT_HIDDEN_SIZE,
        prev_action_embed: int = PREV_ACTION_EMBED,
        lr: float = 3e-4,
        weight_decay: float = 0.0,
        seed: int = 0,
        loss: AuxLoss | None = None,
    ) -> None:
        super().__init__()
        from embodied_aux.backbones import build_backbone

        backbone = backbone or DEFAULT_BACKBONE
        self.save_hyperparameters(ignore=["loss"])
        self.hparams["backbone"] = backbone
        self.hparams["loss_version"] = plugin_version(loss_name) if loss is None else ""
        self.backbone = build_backbone(backbone, **dict(backbone_args or {}))
        channels = in_channels or self.backbone.out_channels
        if channels is None:
            raise UserError(f"backbone {backbone!r}: could not tell its feature channels; set --model.in_channels")
        self.hparams["in_channels"] = int(channels)
        self.loss = loss if loss is not None else build_loss(loss_name, loss_args)
        if prev_action_embed < 0:
            raise OptionError(f"--model.prev_action_embed must be >= 0, got {prev_action_embed}")
        spec = AgentSpec(in_channels=int(channels), goal_dim=int(self.loss.goal_dim), hidden_size=int(hidden_size),
                         prev_action_embed=int(prev_action_embed), backbone=backbone, backbone_args=dict(backbone_args or {}))
        self.hparams["agent_spec"] = spec.to_dict()  # the sizes, stated: PretrainedAgent.load reads them
        self.agent = spec.build_agent()
        self.loss.build(AgentDims(feature_channels=int(channels), obs_dim=self.agent.obs_dim, belief_dim=hidden_size))

    # -- forward ---------------------------------------------------------------------------------
    def generator(self, stage: str, batch_idx: int) -> torch.Generator:
        """A CPU generator seeded from (seed, stage, global step, batch, rank): reproducible sampling."""
        key = f"{self.hparams.seed}/{stage}/{self.global_step}/{batch_idx}/{self.global_rank}"
        return torch.Generator().manual_seed(zlib.crc32(key.encode()))

    def forward(self, batch: TrajectoryBatch, generator: torch.Generator) -> tuple[AgentOutput, dict[str, Tensor]]:
        return run_objective(self.loss, self.agent, self.features(batch), batch, generator)

    def _shared_step(self, batch: TrajectoryBatch, batch_idx: int, stage: str) -> Tensor:
        _, result = self(batch, self.generator(stage, batch_idx))
        if "loss" not in result:
            raise RuntimeError(f"loss {self.hparams.loss_name!r} returned no 'loss' entry (got {sorted(result)})")
        train = stage == "train"
        for key, value in result.items():
            self.log(f"{stage}/{key}", value.detach() if key != "loss" or not train else value, batch_size=batch.batch_size,
                     on_step=train, on_epoch=True, prog_bar=key == "loss", sync_dist=not train)
        if train:
            stop_if_not_finite(self, result["loss"], f"loss {self.hparams.loss_name!r}")
            # train/frames (the running total) is logged by FrameBudget, which counts them for the budget
        return result["loss"]

    def training_step(self, batch: TrajectoryBatch, batch_idx: int) -> Tensor:
        return self._shared_step(batch, batch_idx, "train")

    def validation_step(self, batch: TrajectoryBatch, batch_idx: int) -> Tensor:
        return self._shared_step(batch, batch_idx, "val")

    def test_step(self, batch: TrajectoryBatch, batch_idx: int) -> Tensor:
        return self._shared_step(batch, batch_idx, "test")

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        """Step, then let the objective update what the optimizer does not train (``AuxLoss.after_optimizer_step``)."""
        super().optimizer_step(*args, **kwargs)
        self.loss.after_optimizer_step(self.agent)


def load_pretrained_agent(path: str | Path, map_location: str | torch.device = "cpu") -> PretrainedAgent:
    """Rebuild the frozen backbone and the agent from a checkpoint (`PretrainedAgent.load`)."""
    return PretrainedAgent.load(path, map_location=map_location)
