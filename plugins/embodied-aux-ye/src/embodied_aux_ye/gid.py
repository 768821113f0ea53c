"""``gid``: generalized inverse dynamics, GID-k (Ye et al. 2021)."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_ye.windows import window_actions, window_mask


class GIDLoss(AuxLoss):
    """GID-k: from B_t, O_t and O_{t+k}, a small GRU decodes the k actions a_t .. a_{t+k-1} between them.

    Implements generalized inverse dynamics of Ye et al. (2021), "Auxiliary Tasks and Exploration
    Enable ObjectGoal Navigation" (ICCV; code ``joel99/objectnav``, class ``GID``). A linear layer
    maps [B_t, O_t, O_{t+k}] to the initial state h_0 of a GRU (``hidden`` units); the GRU is
    teacher-forced with embed(a_t) .. embed(a_{t+k-2}), and a linear head on h_0 .. h_{k-1}
    predicts a_t .. a_{t+k-1} (cross-entropy, mean over every step of every window). A window is
    used only when t + k is a real step of the same episode. Logs ``action_acc`` (accuracy of
    a_t, the first action: comparable with inverse dynamics), ``step_acc`` (over all k steps)
    and ``window_acc`` (all k right).

    Args:
        horizon: k, the number of actions between the two observations (Ye et al. use 4).
        hidden: size of the decoding GRU (32, as in Ye et al.).
        action_embed_dim: size of the teacher-forcing action embedding (4, as in Ye et al.).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(GIDLoss(horizon=2), agent), agent, make_batch((5, 1)))
    >>> sorted(result)
    ['action_acc', 'loss', 'step_acc', 'window_acc']
    """

    action_metric = "action_acc"

    def __init__(self, *, horizon: int = 4, hidden: int = 32, action_embed_dim: int = 4) -> None:
        super().__init__()
        for name, value in (("horizon", horizon), ("hidden", hidden), ("action_embed_dim", action_embed_dim)):
            check_range(name, value, 1)
        self.horizon = horizon
        self.hidden = hidden
        self.action_embed_dim = action_embed_dim

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.init = nn.Linear(dims.belief_dim + 2 * dims.obs_dim, self.hidden)
        if self.horizon > 1:  # with k = 1 there is nothing to teacher-force: h_0 alone predicts a_t
            self.action_embed = nn.Embedding(dims.num_actions, self.action_embed_dim)
            self.gru = nn.GRU(self.action_embed_dim, self.hidden, batch_first=True)
        self.head = nn.Linear(self.hidden, dims.num_actions)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        k = self.horizon
        qb, qt = window_mask(out.mask, k).nonzero(as_tuple=True)
        obs = out.obs_flat
        h0 = self.init(torch.cat([out.beliefs[qb, qt], obs[qb, qt], obs[qb, qt + k]], dim=-1))  # [Q, hidden]
        target = window_actions(batch.actions, qb, qt, k)  # [Q, k]
        states = h0[:, None]
        if k > 1:
            rest, _ = self.gru(self.action_embed(target[:, :-1]), h0[None].contiguous())
            states = torch.cat([states, rest], dim=1)  # h_0 .. h_{k-1}
        logits = self.head(states)  # [Q, k, A]
        ce = F.cross_entropy(logits.flatten(0, 1), target.flatten(), reduction="none").view_as(target)
        correct = (logits.argmax(-1) == target).float().detach()
        ones = torch.ones_like(target, dtype=torch.bool)
        return {
            "loss": masked_mean(ce, ones),  # 0 (with gradient) when no episode is longer than k
            "action_acc": masked_mean(correct[:, 0], ones[:, 0]),
            "step_acc": masked_mean(correct, ones),
            "window_acc": masked_mean(correct.min(dim=1).values, ones[:, 0]),
        }
