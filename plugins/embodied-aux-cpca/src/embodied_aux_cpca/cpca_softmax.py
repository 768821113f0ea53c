"""``cpca_softmax``: action-conditional CPC with in-batch softmax (InfoNCE) over observations."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, anchor_mean, check_anchor_fraction, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_cpca.cpca import per_horizon_accuracy
from embodied_aux_cpca.rollout import ActionRollout, future_targets, sample_queries
from embodied_aux_cpca.softmax_ce import blocked_cross_entropy


class CPCASoftmaxLoss(AuxLoss):
    """CPC|A-softmax: rollout predictions pick their true future O among all the batch's O's (InfoNCE).

    Implements the multi-class CPC|A variant of Li & Weihs (2023), "Understanding Representations
    Pretrained with Auxiliary Losses for Embodied Agent Planning" (AllenAct's
    ``CPCASoftMaxLoss``): the same action-conditioned rollout as ``cpca`` gives c_{t+1..t+k};
    c's and O's are projected by MLPs (``hidden``, ``embed_dim``) and dot-producted all-to-all with
    every real step of the batch; softmax cross-entropy picks the true O_{t+j} for each c_{t+j}.
    ``acc_h{j}`` logs how often the arg-max is the true frame at horizon j.

    Args:
        horizon: k, how many steps ahead the rollout predicts (the study uses 4 and 8).
        action_embed_dim: size of the action embedding (4, as in Ye et al.).
        hidden: hidden width of both projection MLPs (32, as in AllenAct).
        embed_dim: size of the projected space the dot products are taken in (128).
        anchor_fraction: share of each episode's query steps the rollout starts from, in (0, 1];
            below 1 the kept queries' terms are weighted by 1 / their inclusion probability (an
            unbiased estimate of the full loss; every real step stays a candidate key), as in
            ``cpca``. The metrics are the kept rows'.

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(CPCASoftmaxLoss(horizon=2), agent), agent, make_batch((5, 1)))
    >>> sorted(result)
    ['acc', 'acc_h1', 'acc_h2', 'loss']
    """

    def __init__(self, *, horizon: int = 4, action_embed_dim: int = 4, hidden: int = 32, embed_dim: int = 128,
                 anchor_fraction: float = 1.0) -> None:
        super().__init__()
        for name, value in (("horizon", horizon), ("action_embed_dim", action_embed_dim), ("hidden", hidden), ("embed_dim", embed_dim)):
            check_range(name, value, 1)
        self.horizon = horizon
        self.action_embed_dim = action_embed_dim
        self.hidden = hidden
        self.embed_dim = embed_dim
        self.anchor_fraction = check_anchor_fraction(anchor_fraction)

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.rollout = ActionRollout(dims.num_actions, dims.belief_dim, self.action_embed_dim)
        self.belief_mlp = nn.Sequential(nn.Linear(dims.belief_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, self.embed_dim))
        self.visual_mlp = nn.Sequential(nn.Linear(dims.obs_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, self.embed_dim))

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        ft = future_targets(out.mask, self.horizon)
        weight = pairs = None
        if self.anchor_fraction < 1.0:
            pairs = ft.valid.sum()  # the full objective's number of terms: the estimate's denominator
            ft, weight, _ = sample_queries(ft, out.mask, self.anchor_fraction, generator)
        keys = self.visual_mlp(out.obs_flat.flatten(0, 1)[ft.positions])  # [N, D]: every real step, kept or not
        pred = self.rollout(out.beliefs, batch.actions, ft)  # c at the M valid (query, j)
        # queries = W2 u + b2 with u = relu(W1 c + b1) only `hidden` (32) wide, so
        # queries @ keys.T = [u, 1] @ [keys W2, keys b2].T: the [M, N] logits come from factors 33
        # wide instead of D = 128, and are never stored (`blocked_cross_entropy`). Same arithmetic
        # up to float rounding.
        first, second = self.belief_mlp[0], self.belief_mlp[2]
        u = torch.relu(F.linear(pred.context, first.weight, first.bias))  # [M, hidden]
        u1 = torch.cat([u, u.new_ones(u.shape[0], 1)], dim=1)
        k1 = torch.cat([keys @ second.weight, (keys @ second.bias)[:, None]], dim=1)  # [N, hidden + 1]
        ce, hit = blocked_cross_entropy(u1, k1, pred.pick(ft.target))
        hit = hit.float()
        ones = torch.ones_like(ce, dtype=torch.bool)
        # when no row is valid (all episodes of length 1) keep the graph: a zero loss with gradient
        keep_graph = 0.0 * (u.sum() + k1.sum())
        loss = masked_mean(ce, ones) if weight is None else anchor_mean(ce, weight[pred.query], pairs)
        result = {"loss": loss + keep_graph, "acc": masked_mean(hit, ones)}
        result.update(per_horizon_accuracy(hit, pred.horizon, self.horizon))
        return result
