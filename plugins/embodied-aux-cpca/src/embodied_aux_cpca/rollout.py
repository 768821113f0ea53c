"""The action-conditioned rollout shared by both CPC|A objectives, and which futures it targets."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.losses import sample_anchors
from embodied_aux.models import PackedRollout, gru_rollout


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

    def subset(self, keep: Tensor) -> FutureTargets:
        """The same candidates with only the queries where ``keep`` (bool [Q]) is true."""
        return FutureTargets(positions=self.positions, query=self.query[keep], target=self.target[keep], valid=self.valid[keep])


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


def sample_queries(ft: FutureTargets, mask: Tensor, fraction: float, generator: torch.Generator) -> tuple[FutureTargets, Tensor, Tensor]:
    """Keep a random ``fraction`` of each episode's queries (`embodied_aux.losses.sample_anchors`).

    Returns the kept queries' targets, each kept query's anchor weight (1 / its inclusion
    probability, float64 [Q']) and which of ``ft``'s queries were kept (bool [Q]).

    >>> import torch
    >>> mask = torch.tensor([[True] * 5, [True] * 3 + [False] * 2])
    >>> sub, weight, keep = sample_queries(future_targets(mask, 2), mask, 0.5, torch.Generator().manual_seed(0))
    >>> sub.query.numel(), weight.tolist()
    (3, [2.0, 2.0, 2.0])
    """
    candidates = torch.zeros(mask.numel(), dtype=torch.bool, device=mask.device).index_fill_(0, ft.query, True).view_as(mask)
    anchors = sample_anchors(candidates, fraction, generator)
    keep = anchors.keep.flatten()[ft.query]
    return ft.subset(keep), anchors.weight.flatten()[ft.query][keep], keep


@dataclass
class ValidPredictions:
    """The rollout's c_{t+j} at every valid (query, j), one row each, and where each row belongs.

    Attributes:
        context: [P, H], P = ``ft.valid.sum()``: c_{t+j}, step-major (all j = 1 rows first).
        query: long [P]: the row's query (index into ``ft.query``).
        horizon: long [P]: j - 1 (0-based horizon).
    """

    context: Tensor
    query: Tensor
    horizon: Tensor

    def pick(self, per_query: Tensor) -> Tensor:
        """Select a [Q, k, ...] tensor's entries at this object's rows: [P, ...]."""
        return per_query[self.query, self.horizon]


class ActionRollout(nn.Module):
    """An auxiliary GRU started from B_t that reads embed(a_t) ... embed(a_{t+k-1}) -> c_{t+1..t+k}.

    As in Guo et al. (2018) / Ye et al. (2020): the GRU has the belief's size and its initial state
    is the agent's belief at the query step. Only the c_{t+j} with t + j inside the episode are
    computed (each query runs ``ft.valid.sum(1)`` steps; every other output would be masked out
    anyway), and the input projection is taken once per action (``embodied_aux.models.gru_rollout``).
    """

    def __init__(self, num_actions: int, belief_dim: int, action_embed_dim: int) -> None:
        super().__init__()
        self.action_embed = nn.Embedding(num_actions, action_embed_dim)
        self.gru = nn.GRU(action_embed_dim, belief_dim, batch_first=True)

    def forward(self, beliefs: Tensor, actions: Tensor, ft: FutureTargets) -> ValidPredictions:
        """beliefs [B, T, H], actions [B, T], the targets -> c at every valid (query, j)."""
        packed = self.rollout(beliefs, actions, ft)
        return ValidPredictions(context=packed.data, query=packed.sequence_of_rows(), horizon=packed.step_of_rows())

    def rollout(self, beliefs: Tensor, actions: Tensor, ft: FutureTargets) -> PackedRollout:
        """The packed GRU states; query q runs one step per valid future (``ft.valid[q]`` is a prefix)."""
        t = actions.shape[1]
        horizon = ft.valid.shape[1]
        qb, qt = ft.query // t, ft.query % t
        idx = (qt[:, None] + torch.arange(horizon, device=ft.query.device)[None, :]).clamp(max=t - 1)
        acts = actions.to(ft.query.device)[qb[:, None], idx].clamp(min=0)  # a_t .. a_{t+k-1}; real at every step run
        gates = F.linear(self.action_embed.weight, self.gru.weight_ih_l0, self.gru.bias_ih_l0)  # [A, 3H], one row per action
        h0 = beliefs.flatten(0, 1)[ft.query]
        return gru_rollout(gates, acts, ft.valid.sum(1), h0, self.gru.weight_hh_l0, self.gru.bias_hh_l0)
