"""``adp``: action distribution prediction (Ye et al. 2021)."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_ye.windows import window_actions, window_mask


def action_histogram(actions: Tensor, num_actions: int) -> Tensor:
    """Empirical distribution of each row of actions long [Q, k]: float [Q, num_actions].

    >>> import torch
    >>> action_histogram(torch.tensor([[0, 0, 2, 1]]), 3).tolist()
    [[0.5, 0.25, 0.25]]
    """
    counts = F.one_hot(actions, num_actions).sum(1).to(torch.float32)
    return counts / actions.shape[1]


class ADPLoss(AuxLoss):
    """ADP: from B_t and O_{t+k}, an MLP predicts the histogram of the next k actions (KL divergence).

    Implements action distribution prediction of Ye et al. (2021), "Auxiliary Tasks and
    Exploration Enable ObjectGoal Navigation" (ICCV; code ``joel99/objectnav``, class
    ``ActionDist``): an MLP (``hidden``, ReLU) on [B_t, O_{t+k}] gives a softmax over the actions;
    the target is the empirical distribution of a_t .. a_{t+k-1}; the loss is
    KL(target || prediction), averaged over the windows whose end t + k is a real step of the same
    episode. A coarser, order-free cousin of ``gid``. Logs ``mode_acc``: how often the predicted
    arg-max is one of the window's most frequent actions.

    Args:
        horizon: k, the number of actions counted (Ye et al.'s ObjectNav agent uses 6).
        hidden: hidden width of the MLP (32, as in Ye et al.).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(ADPLoss(horizon=2), agent), agent, make_batch((5, 1)))
    >>> sorted(result)
    ['loss', 'mode_acc']
    """

    def __init__(self, *, horizon: int = 6, hidden: int = 32) -> None:
        super().__init__()
        for name, value in (("horizon", horizon), ("hidden", hidden)):
            check_range(name, value, 1)
        self.horizon = horizon
        self.hidden = hidden

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.decoder = nn.Sequential(nn.Linear(dims.belief_dim + dims.obs_dim, self.hidden), nn.ReLU(),
                                     nn.Linear(self.hidden, dims.num_actions))

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        k = self.horizon
        qb, qt = window_mask(out.mask, k).nonzero(as_tuple=True)
        logits = self.decoder(torch.cat([out.beliefs[qb, qt], out.obs_flat[qb, qt + k]], dim=-1))  # [Q, A]
        target = action_histogram(window_actions(batch.actions, qb, qt, k), logits.shape[-1]).to(logits.dtype)
        kl = F.kl_div(F.log_softmax(logits, dim=-1), target, reduction="none").sum(-1)  # 0 log 0 = 0
        pred = logits.argmax(-1, keepdim=True)
        mode_hit = (target.gather(1, pred).squeeze(1) == target.max(-1).values).float().detach()
        ones = torch.ones_like(kl, dtype=torch.bool)
        return {"loss": masked_mean(kl, ones), "mode_acc": masked_mean(mode_hit, ones)}
