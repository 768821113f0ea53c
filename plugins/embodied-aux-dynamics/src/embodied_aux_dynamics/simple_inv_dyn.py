"""``simple_inv_dyn``: inverse dynamics from the current belief and the next observation."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, action_cross_entropy, check_range
from embodied_aux.models import AgentOutput
from embodied_aux_dynamics.sampling import next_step_mask


class SimpleInvDynLoss(AuxLoss):
    """SimpleInvDyn: a linear head on [B_t, O_{t+1}] predicts the action a_t (cross-entropy).

    Implements the SimpleInvDyn variant of Li & Weihs (2023), "Understanding Representations
    Pretrained with Auxiliary Losses for Embodied Agent Planning": the current belief replaces
    InvDyn's O_t and B_end. Trained on every pair (t, t+1) inside an episode. Logs ``action_acc``
    (the study's Table 1).

    Args:
        label_smoothing: label smoothing of the cross-entropy (0 in the study; as in ``imitation``).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(SimpleInvDynLoss(), agent), agent, make_batch((4, 1)))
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
        self.decoder = nn.Linear(dims.belief_dim + dims.obs_dim, dims.num_actions)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        obs = out.obs_flat
        valid = next_step_mask(out.mask)
        # The decoder is linear in [B_t, O_{t+1}]: score every O once and shift by a step, instead of
        # concatenating a [B, T, 512 + 1568] input (same arithmetic up to float rounding).
        h, w = out.beliefs.shape[-1], self.decoder.weight
        nxt = F.linear(obs, w[:, h:])
        nxt = torch.cat([nxt[:, 1:], torch.zeros_like(nxt[:, :1])], dim=1)  # O_{t+1}; last column never valid
        logits = F.linear(out.beliefs, w[:, :h], self.decoder.bias) + nxt
        target = batch.actions.clamp(min=0)
        loss, acc = action_cross_entropy(logits, target, valid, label_smoothing=self.label_smoothing)
        return {"loss": loss, "action_acc": acc}
