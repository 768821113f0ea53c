"""``fwd_dyn``: forward dynamics predicting the next frame's backbone features."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_dynamics.sampling import next_step_mask, subsample_mask


def next_feature_target(out: AgentOutput) -> Tensor:
    """Spatial mean of V_{t+1} at step t, detached: [B, T, C] (last column is zero, never valid)."""
    pooled = out.features.detach().float().mean(dim=(-1, -2))
    return torch.cat([pooled[:, 1:], torch.zeros_like(pooled[:, :1])], dim=1)


class FwdDynLoss(AuxLoss):
    """FwdDyn: a linear head on [embed(a_t), O_t, B_end] predicts the spatial mean of V_{t+1} (MSE).

    Implements forward dynamics of Ye et al. (2021), "Auxiliary Tasks and Exploration Enable
    ObjectGoal Navigation" (``ForwardDynamicsTask``), with the change of Li & Weihs (2023): the
    target is the frozen backbone's features of the next frame, averaged over the 7x7 grid and
    detached, not O_{t+1}, so the compressor cannot collapse O to zero to satisfy it. B_end is each
    episode's own final belief. The squared error is averaged over feature channels and pairs.

    Args:
        action_embed_dim: size of the learned action embedding (4 as in Ye et al.).
        subsample_rate: fraction of valid pairs trained on per step (all by default).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(FwdDynLoss(), agent), agent, make_batch((4, 1)))
    >>> sorted(result)
    ['loss']
    """

    def __init__(self, *, action_embed_dim: int = 4, subsample_rate: float = 1.0) -> None:
        super().__init__()
        check_range("action_embed_dim", action_embed_dim, 1)
        check_range("subsample_rate", subsample_rate, 0, 1, low_open=True)
        self.action_embed_dim = action_embed_dim
        self.subsample_rate = subsample_rate

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.action_embed = nn.Embedding(dims.num_actions, self.action_embed_dim)
        self.decoder = nn.Linear(self.action_embed_dim + dims.obs_dim + dims.belief_dim, dims.feature_channels)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        obs = out.obs_flat
        valid = subsample_mask(next_step_mask(out.mask), self.subsample_rate, generator)
        # The decoder is linear in [embed(a_t), O_t, B_end]: a table of its action part (one row per
        # action), O_t scored directly and B_end once per episode, instead of concatenating a
        # [B, T, 4 + 1568 + 512] input (same arithmetic up to float rounding).
        e, d, w = self.action_embed_dim, obs.shape[-1], self.decoder.weight
        per_action = F.linear(self.action_embed.weight, w[:, :e])  # [A, C]
        final = F.linear(out.belief_end, w[:, e + d :])[:, None, :]
        pred = F.linear(obs, w[:, e : e + d], self.decoder.bias) + per_action[batch.actions.clamp(min=0)] + final
        err = (pred - next_feature_target(out)).pow(2).mean(-1)
        return {"loss": masked_mean(err, valid)}
