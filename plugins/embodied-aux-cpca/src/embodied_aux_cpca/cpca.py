"""``cpca``: action-conditional CPC with a binary classifier (Guo et al. 2018; Ye et al. 2020)."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, anchor_mean, check_anchor_fraction, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_cpca.rollout import ActionRollout, future_targets, sample_queries


def sample_negatives(target: Tensor, num_candidates: int, generator: torch.Generator) -> Tensor:
    """One negative per positive: uniform over the batch's real steps, never the positive itself.

    ``target`` holds indices into the candidate set (``num_candidates`` real steps of the batch);
    the draw picks uniformly among the other ``num_candidates - 1``. Same-episode frames are
    allowed (as in Ye et al.); only the positive frame is excluded.

    >>> import torch
    >>> neg = sample_negatives(torch.tensor([[0, 1], [2, 2]]), 3, torch.Generator().manual_seed(0))
    >>> bool((neg != torch.tensor([[0, 1], [2, 2]])).all())
    True
    """
    if num_candidates < 2:
        return target.clone()  # no other frame exists; callers have no valid pair then
    draw = torch.rand(target.shape, generator=generator, device=generator.device).to(target.device)
    r = (draw.double() * (num_candidates - 1)).long().clamp(max=num_candidates - 2)
    return r + (r >= target).long()


class CPCALoss(AuxLoss):
    """CPC|A: a rollout from B_t over future actions is scored against true vs. random future O's (BCE).

    Implements action-conditional contrastive predictive coding of Guo et al. (2018), "Neural
    Predictive Belief Representations", as used by Ye et al. (2020) and AllenAct (``CPCALoss``) and
    by Li & Weihs (2023) (CPC|A-4 and CPC|A-8). An auxiliary GRU started from B_t reads
    embed(a_t) ... embed(a_{t+k-1}) and yields c_{t+1} ... c_{t+k}; an MLP (``hidden``, 1) scores
    [c_{t+j}, O_{t+j}] (label 1) and [c_{t+j}, O_neg] (label 0), where O_neg is drawn uniformly
    from the batch's other real steps. Loss: mean BCE over positives plus mean BCE over negatives.
    Every horizon 1..k is trained; ``acc_h{j}`` logs how often the positive outscores its negative.

    Args:
        horizon: k, how many steps ahead the rollout predicts (the study uses 4 and 8).
        action_embed_dim: size of the action embedding (4, as in Ye et al.).
        hidden: hidden width of the scoring MLP (32, as in Ye et al.).
        anchor_fraction: share of each episode's query steps the rollout starts from, in (0, 1];
            below 1 the kept queries' terms are weighted by 1 / their inclusion probability, so
            the loss is an unbiased estimate of the full one at about that share of the rollout's
            cost (`embodied_aux.losses.sample_anchors`). The metrics are the kept rows'.

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(CPCALoss(horizon=2), agent), agent, make_batch((5, 1)))
    >>> sorted(result)
    ['acc', 'acc_h1', 'acc_h2', 'loss', 'negative_loss', 'positive_loss']
    """

    def __init__(self, *, horizon: int = 4, action_embed_dim: int = 4, hidden: int = 32, anchor_fraction: float = 1.0) -> None:
        super().__init__()
        for name, value in (("horizon", horizon), ("action_embed_dim", action_embed_dim), ("hidden", hidden)):
            check_range(name, value, 1)
        self.horizon = horizon
        self.action_embed_dim = action_embed_dim
        self.hidden = hidden
        self.anchor_fraction = check_anchor_fraction(anchor_fraction)

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.rollout = ActionRollout(dims.num_actions, dims.belief_dim, self.action_embed_dim)
        self.classifier = nn.Sequential(nn.Linear(dims.belief_dim + dims.obs_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, 1))

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        ft = future_targets(out.mask, self.horizon)
        candidates = out.obs_flat.flatten(0, 1)[ft.positions]  # [N, 1568]
        # negatives for every query, before any anchor is drawn: whatever the anchor fraction, a
        # query meets the same negative, so the sampled loss averages to the full one exactly
        negatives = sample_negatives(ft.target, candidates.shape[0], generator)
        weight = pairs = None
        if self.anchor_fraction < 1.0:
            pairs = ft.valid.sum()  # the full objective's number of terms: the estimate's denominator
            ft, weight, keep = sample_queries(ft, out.mask, self.anchor_fraction, generator)
            negatives = negatives[keep]
        pred = self.rollout(out.beliefs, batch.actions, ft)  # c at the P valid (query, j)
        # The classifier's first layer is linear in [c, O]: W [c, O] = W_c c + W_O O. Project each
        # candidate frame once ([N, hidden]) and each c once ([P, hidden]) and add, instead of
        # concatenating a [P, 512 + 1568] input twice (same arithmetic up to float rounding).
        first, head = self.classifier[0], self.classifier[2]
        belief_dim = pred.context.shape[1]
        ctx = F.linear(pred.context, first.weight[:, :belief_dim], first.bias)
        cand = F.linear(candidates, first.weight[:, belief_dim:])
        pos = head(torch.relu(ctx + cand[pred.pick(ft.target)])).squeeze(-1)
        neg = head(torch.relu(ctx + cand[pred.pick(negatives)])).squeeze(-1)
        every = torch.ones_like(pos, dtype=torch.bool)
        pos_bce = F.binary_cross_entropy_with_logits(pos, torch.ones_like(pos), reduction="none")
        neg_bce = F.binary_cross_entropy_with_logits(neg, torch.zeros_like(neg), reduction="none")
        if weight is None:
            pos_loss, neg_loss = masked_mean(pos_bce, every), masked_mean(neg_bce, every)
        else:
            row_weight = weight[pred.query]
            pos_loss, neg_loss = anchor_mean(pos_bce, row_weight, pairs), anchor_mean(neg_bce, row_weight, pairs)
        win = (pos > neg).float().detach()
        result = {"loss": pos_loss + neg_loss, "positive_loss": pos_loss.detach(), "negative_loss": neg_loss.detach(), "acc": masked_mean(win, every)}
        result.update(per_horizon_accuracy(win, pred.horizon, self.horizon))
        return result


def per_horizon_accuracy(hit: Tensor, horizon_of: Tensor, horizon: int) -> dict[str, Tensor]:
    """``acc_h{j}``: the mean of ``hit`` over the rows at horizon j (0 when none), j = 1..horizon."""
    sums = hit.new_zeros(horizon).index_add_(0, horizon_of, hit)
    counts = hit.new_zeros(horizon).index_add_(0, horizon_of, torch.ones_like(hit))
    acc = sums / counts.clamp(min=1.0)
    return {f"acc_h{j + 1}": acc[j] for j in range(horizon)}
