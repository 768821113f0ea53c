"""``inv_dyn``: inverse dynamics from two observation embeddings and the episode's final belief."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, action_cross_entropy, check_range
from embodied_aux.models import AgentOutput
from embodied_aux_dynamics.sampling import next_step_mask, subsample_mask


class InvDynLoss(AuxLoss):
    """InvDyn: a linear head on [O_t, O_{t+1}, B_end] predicts the action a_t (cross-entropy).

    Implements inverse dynamics of Ye et al. (2020), "Auxiliary Tasks Speed Up Learning PointGoal
    Navigation", as ported in AllenAct (``InverseDynamicsLoss``) and used by Li & Weihs (2023).
    B_end is each episode's own final belief, broadcast over its steps (AllenAct's
    ``_propagate_final_beliefs_to_all_steps``). Pairs (t, t+1) never cross an episode's end.
    Logs ``action_acc`` (accuracy of a_t over the trained pairs).

    Args:
        subsample_rate: fraction of valid pairs trained on per step (AllenAct uses 0.2 inside PPO;
            here the objective is the only signal, so all pairs are kept by default).
        subsample_min: with fewer valid pairs than this, all are kept.

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(InvDynLoss(), agent), agent, make_batch((4, 1)))
    >>> sorted(result)
    ['action_acc', 'loss']
    """

    action_metric = "action_acc"

    def __init__(self, *, subsample_rate: float = 1.0, subsample_min: int = 10) -> None:
        super().__init__()
        check_range("subsample_rate", subsample_rate, 0, 1, low_open=True)
        check_range("subsample_min", subsample_min, 0)
        self.subsample_rate = subsample_rate
        self.subsample_min = subsample_min

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.decoder = nn.Linear(2 * dims.obs_dim + dims.belief_dim, dims.num_actions)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        obs = out.obs_flat
        valid = subsample_mask(next_step_mask(out.mask), self.subsample_rate, generator, min_count=self.subsample_min)
        # The decoder is linear in [O_t, O_{t+1}, B_end]: W_now O_t + W_next O_{t+1} + W_end B_end + b.
        # Score every O once with [W_now; W_next] and shift the second half by a step, and B_end once
        # per episode, instead of concatenating a [B, T, 2 * 1568 + 512] input (same arithmetic up to
        # float rounding).
        d, w = obs.shape[-1], self.decoder.weight
        now, nxt = F.linear(obs, torch.cat([w[:, :d], w[:, d : 2 * d]])).chunk(2, dim=-1)
        nxt = torch.cat([nxt[:, 1:], torch.zeros_like(nxt[:, :1])], dim=1)  # O_{t+1}; last column never valid
        final = F.linear(out.belief_end, w[:, 2 * d :], self.decoder.bias)[:, None, :]
        logits = now + nxt + final
        target = batch.actions.clamp(min=0)
        loss, acc = action_cross_entropy(logits, target, valid)
        return {"loss": loss, "action_acc": acc}
