"""The action-conditioned rollout shared by both CPC|A objectives, and which futures it targets."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn


@dataclass
class FutureTargets:
    """Queries (real steps t with a future) and their k future targets, as flat indices.

    Attributes:
        positions: long [N], flat indices ``b * T + t`` of every real step (the candidate set).
        query: long [Q], flat indices of the query steps (real steps with t + 1 < length).
        target: long [Q, k], index into ``positions`` of O_{t+j} for j = 1..k (clamped when invalid).
        valid: bool [Q, k], t + j < length (the future stays inside the episode).
    """

    positions: Tensor
    query: Tensor
    target: Tensor
    valid: Tensor


def future_targets(mask: Tensor, horizon: int) -> FutureTargets:
    """Which O_{t+j} (j = 1..horizon) each step predicts; nothing crosses an episode's end.

    >>> import torch
    >>> ft = future_targets(torch.tensor([[True, True, True], [True, False, False]]), 2)
    >>> ft.query.tolist(), ft.valid.tolist(), ft.target.tolist()
    ([0, 1], [[True, True], [True, False]], [[1, 2], [2, 2]])
    """
    b, t = mask.shape
    device = mask.device
    flat_mask = mask.flatten()
    positions = flat_mask.nonzero().squeeze(1)
    lengths = mask.sum(1)
    rank = torch.cumsum(flat_mask.long(), 0) - 1  # index of each real step in `positions`
    steps = torch.arange(t, device=device)
    has_future = mask & ((steps[None, :] + 1) < lengths[:, None])
    query = has_future.flatten().nonzero().squeeze(1)
    qb, qt = query // t, query % t
    offsets = torch.arange(1, horizon + 1, device=device)
    tgt_t = qt[:, None] + offsets[None, :]
    valid = tgt_t < lengths[qb][:, None]
    tgt_t = torch.minimum(tgt_t, (lengths[qb] - 1)[:, None])
    target = rank[qb[:, None] * t + tgt_t]
    return FutureTargets(positions=positions, query=query, target=target, valid=valid)


class ActionRollout(nn.Module):
    """An auxiliary GRU started from B_t that reads embed(a_t) ... embed(a_{t+k-1}) -> c_{t+1..t+k}.

    As in Guo et al. (2018) / Ye et al. (2020): the GRU has the belief's size, its initial state is
    the agent's belief at the query step, and actions past the episode's end are zero vectors
    (their outputs are never valid targets).
    """

    def __init__(self, num_actions: int, belief_dim: int, action_embed_dim: int) -> None:
        super().__init__()
        self.action_embed = nn.Embedding(num_actions, action_embed_dim)
        self.gru = nn.GRU(action_embed_dim, belief_dim, batch_first=True)

    def forward(self, beliefs: Tensor, actions: Tensor, mask: Tensor, query: Tensor, horizon: int) -> Tensor:
        """beliefs [B, T, H], actions [B, T], query [Q] flat indices -> c [Q, k, H]."""
        b, t = actions.shape
        qb, qt = query // t, query % t
        idx = qt[:, None] + torch.arange(horizon, device=query.device)[None, :]  # a_t .. a_{t+k-1}
        inside = (idx < t) & mask[qb[:, None], idx.clamp(max=t - 1)]
        acts = actions[qb[:, None], idx.clamp(max=t - 1)].clamp(min=0)
        inputs = self.action_embed(acts) * inside[..., None].to(beliefs.dtype)
        h0 = beliefs.flatten(0, 1)[query][None].contiguous()
        out, _ = self.gru(inputs, h0)
        return out
