"""``simple_fwd_dyn``: forward dynamics from the current belief and the action."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_dynamics.fwd_dyn import next_feature_target
from embodied_aux_dynamics.sampling import next_step_mask


class SimpleFwdDynLoss(AuxLoss):
    """SimpleFwdDyn: a linear head on [B_t, embed(a_t)] predicts the spatial mean of V_{t+1} (MSE).

    Implements the SimpleFwdDyn variant of Li & Weihs (2023), "Understanding Representations
    Pretrained with Auxiliary Losses for Embodied Agent Planning": the current belief replaces
    FwdDyn's O_t and B_end. The target (next frame's backbone features, averaged over the grid) is
    detached; the squared error is averaged over channels and over every pair inside an episode.

    Args:
        action_embed_dim: size of the learned action embedding (4 as in Ye et al.).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(SimpleFwdDynLoss(), agent), agent, make_batch((4, 1)))
    >>> sorted(result)
    ['loss']
    """

    def __init__(self, *, action_embed_dim: int = 4) -> None:
        super().__init__()
        check_range("action_embed_dim", action_embed_dim, 1)
        self.action_embed_dim = action_embed_dim

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.action_embed = nn.Embedding(dims.num_actions, self.action_embed_dim)
        self.decoder = nn.Linear(dims.belief_dim + self.action_embed_dim, dims.feature_channels)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        valid = next_step_mask(out.mask)
        # The decoder is linear in [B_t, embed(a_t)]: its action part is a table with one row per action
        # (same arithmetic up to float rounding as concatenating the embedding).
        h, w = out.beliefs.shape[-1], self.decoder.weight
        per_action = F.linear(self.action_embed.weight, w[:, h:])  # [A, C]
        pred = F.linear(out.beliefs, w[:, :h], self.decoder.bias) + per_action[batch.actions.clamp(min=0)]
        err = (pred - next_feature_target(out)).pow(2).mean(-1)
        return {"loss": masked_mean(err, valid)}
