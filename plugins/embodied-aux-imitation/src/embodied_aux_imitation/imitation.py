"""``imitation``: behaviour cloning of the expert's next action from the belief."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, action_cross_entropy, check_range
from embodied_aux.models import AgentOutput


class ImitationLoss(AuxLoss):
    """Behaviour cloning: a linear readout of the belief B_t predicts the expert action a_t.

    Implements the "imitation learning, specifically behavior cloning" objective of Li & Weihs
    (2023), "Understanding Representations Pretrained with Auxiliary Losses for Embodied Agent
    Planning": cross-entropy over all eight actions (``subdone`` and ``done`` included) at every
    real step of every episode, averaged over steps. Logs ``action_acc``, the single-step accuracy
    of the study's Table 1.

    Args:
        label_smoothing: label smoothing of the cross-entropy (0 in the study).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> loss = build_loss(ImitationLoss(), agent)
    >>> result, _ = run_loss(loss, agent, make_batch((4, 1)))
    >>> sorted(result)
    ['action_acc', 'loss']
    """

    action_metric = "action_acc"

    def __init__(self, *, label_smoothing: float = 0.0) -> None:
        super().__init__()
        check_range("label_smoothing", label_smoothing, 0, 1, high_open=True)
        self.label_smoothing = label_smoothing

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.readout = nn.Linear(dims.belief_dim, dims.num_actions)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        logits = self.readout(out.beliefs)  # [B, T, A]
        target = batch.actions.clamp(min=0)  # padded steps are masked out below
        loss, acc = action_cross_entropy(logits, target, out.mask, label_smoothing=self.label_smoothing)
        return {"loss": loss, "action_acc": acc}
