"""``hindsight_obs``: imitation conditioned on a hindsight goal made from a future observation."""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, action_cross_entropy, check_range
from embodied_aux.models import AgentOutput
from embodied_aux_hindsight.sampling import GOAL_DIM, sample_future_steps


class HindsightObsLoss(AuxLoss):
    """HindsightFutureObs: goal = net([O_t, O_t']) for a sampled future t'; a linear readout of B_t predicts a_t.

    Implements the HindsightFutureObs objective of Li & Weihs (2023), "Understanding
    Representations Pretrained with Auxiliary Losses for Embodied Agent Planning" (after hindsight
    experience replay, Andrychowicz et al. 2017). Before the GRU, at every step t a future step t'
    is drawn uniformly from (t, min(t + max_distance, end)] (t' = t at the last step); an MLP of
    [O_t, O_t'] gives the 8-d goal, which the agent fuses into O_t. A linear readout of the belief
    B_t predicts a_t (cross-entropy over every real step). Logs ``action_acc`` (Table 1).

    Args:
        max_distance: the cap on t' - t (20 in the study).
        hidden: hidden width of the goal network (128).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> loss = HindsightObsLoss()
    >>> agent = make_agent(loss.goal_dim)
    >>> result, out = run_loss(build_loss(loss, agent), agent, make_batch((5, 1)))
    >>> sorted(result), tuple(out.goal.shape)
    (['action_acc', 'loss'], (2, 5, 8))
    """

    goal_dim = GOAL_DIM
    action_metric = "action_acc"

    def __init__(self, *, max_distance: int = 20, hidden: int = 128) -> None:
        super().__init__()
        check_range("max_distance", max_distance, 1)
        check_range("hidden", hidden, 1)
        self.max_distance = max_distance
        self.hidden = hidden

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.goal_net = nn.Sequential(nn.Linear(2 * dims.obs_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, self.goal_dim))
        self.readout = nn.Linear(dims.belief_dim, dims.num_actions)

    def goal(self, obs: Tensor, mask: Tensor, batch: TrajectoryBatch, generator: torch.Generator) -> tuple[Tensor, dict[str, Any]]:
        flat = obs.flatten(2)
        b, t, d = flat.shape
        future = sample_future_steps(mask, self.max_distance, generator)
        # Real steps only (padding is ~1/3 of a batch; its goal is zero). The goal net's first layer
        # is linear in [O_t, O_t']: project every real O once with [W_now; W_future] and pick the
        # future half at t', instead of concatenating a [B, T, 2 * 1568] input (same arithmetic up to
        # float rounding).
        real = mask.flatten().nonzero().squeeze(1)
        rank = torch.cumsum(mask.flatten().long(), 0) - 1  # row of each real step among `real`
        first = self.goal_net[0]
        now, later = F.linear(flat.flatten(0, 1)[real], torch.cat([first.weight[:, :d], first.weight[:, d:]])).chunk(2, dim=-1)
        at_future = rank[(real // t) * t + future.flatten()[real]]  # t' is a real step of the same episode
        goal = self.goal_net[2](torch.relu(now + later[at_future] + first.bias))
        return flat.new_zeros(b * t, self.goal_dim).index_copy(0, real, goal).view(b, t, self.goal_dim), {"future": future}

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        logits = self.readout(out.beliefs)
        target = batch.actions.clamp(min=0)
        loss, acc = action_cross_entropy(logits, target, out.mask)
        return {"loss": loss, "action_acc": acc}
