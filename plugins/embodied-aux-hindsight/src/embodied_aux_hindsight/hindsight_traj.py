"""``hindsight_traj``: multi-step imitation conditioned on a hindsight goal encoding a future window."""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_anchor_fraction, check_range, masked_mean, sample_anchors
from embodied_aux.models import AgentOutput, StateEncoder
from embodied_aux.models import gru_rollout
from embodied_aux_hindsight.sampling import GOAL_DIM, sample_window_lengths


class HindsightTrajLoss(AuxLoss):
    """HindsightFutureTraj: goal = GRU(O_t .. O_{t+n}) projected to 8-d; B_t predicts a_t .. a_{t+n-1}.

    Implements the HindsightFutureTraj objective of Li & Weihs (2023), "Understanding
    Representations Pretrained with Auxiliary Losses for Embodied Agent Planning". Before the GRU,
    at every step t a window length n is drawn uniformly from [1, max_length] and cut at the
    episode's end; an auxiliary 1-layer GRU of the state encoder's shape reads O_t .. O_{t+n} and
    its final state is projected linearly to the 8-d goal fused into O_t. One linear softmax head
    per offset o < max_length reads B_t and predicts a_{t+o}; offsets o >= n are masked out. At an
    episode's last step (n = 0) the window is O_t alone and only a_t (``done``) is predicted, so
    every real step trains a_t. The loss averages cross-entropy over all unmasked (t, o).
    Logs ``action_acc`` (accuracy of a_t, the study's Table 1) and ``window_acc`` (all offsets).

    Args:
        max_length: the cap on the window length n (20 in the study).
        anchor_fraction: share of each episode's windows whose encoder is back-propagated, in
            (0, 1]. Every step still gets its exact goal (the agent's input, hence the loss, are
            unchanged); the other windows run forward only, without a graph, and the kept ones'
            gradient is weighted by 1 / their inclusion probability, so the gradient is an
            unbiased estimate of the full one (`embodied_aux.losses.sample_anchors`). It saves the
            window GRU's backward (about two thirds of its matmuls) on the windows left out.

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> loss = HindsightTrajLoss(max_length=4)
    >>> agent = make_agent(loss.goal_dim)
    >>> result, out = run_loss(build_loss(loss, agent), agent, make_batch((5, 1)))
    >>> sorted(result), tuple(out.goal.shape)
    (['action_acc', 'loss', 'window_acc'], (2, 5, 8))
    """

    goal_dim = GOAL_DIM
    action_metric = "action_acc"

    def __init__(self, *, max_length: int = 20, anchor_fraction: float = 1.0) -> None:
        super().__init__()
        check_range("max_length", max_length, 1)
        self.max_length = max_length
        self.anchor_fraction = check_anchor_fraction(anchor_fraction)

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.window_encoder = StateEncoder(dims.obs_dim, dims.belief_dim)
        self.goal_proj = nn.Linear(dims.belief_dim, self.goal_dim)
        self.readout = nn.Linear(dims.belief_dim, self.max_length * dims.num_actions)

    def goal(self, obs: Tensor, mask: Tensor, batch: TrajectoryBatch, generator: torch.Generator) -> tuple[Tensor, dict[str, Any]]:
        flat = obs.flatten(2)
        b, t, _ = flat.shape
        n = sample_window_lengths(mask, self.max_length, generator)  # [B, T]
        real = mask.flatten().nonzero().squeeze(1)
        frames = n.flatten()[real] + 1  # the window O_t .. O_{t+n} has n + 1 frames
        gru = self.window_encoder.gru
        # The input projection W_ih O + b_ih once per real frame (not once per window and frame: a
        # frame is in up to max_length + 1 windows). Real frames are in row-major order and a window
        # never leaves its episode, so window i reads rows i, i + 1, ..., i + n_i of `gates`.
        gates = F.linear(flat.flatten(0, 1)[real], gru.weight_ih_l0, gru.bias_ih_l0)
        span = int(frames.max()) if real.numel() else 0
        rows = torch.arange(real.numel(), device=flat.device)
        index = (rows[:, None] + torch.arange(span, device=flat.device)[None, :]).clamp(max=max(real.numel() - 1, 0))
        if self.anchor_fraction < 1.0:
            final = self._sampled_windows(gates, index, frames, mask, real, generator)
        else:
            final = gru_rollout(gates, index, frames, None, gru.weight_hh_l0, gru.bias_hh_l0).final()  # [N, H]
        goal = flat.new_zeros(b * t, self.goal_dim).index_copy(0, real, self.goal_proj(final)).view(b, t, self.goal_dim)
        return goal, {"window": n}

    def _sampled_windows(self, gates: Tensor, index: Tensor, frames: Tensor, mask: Tensor, real: Tensor,
                         generator: torch.Generator) -> Tensor:
        """Every window's final state [N, H], exact in value; gradient only through a sample of each
        episode's windows, weighted by 1 / their inclusion probability (`anchor_fraction`).

        value = s, gradient = w ds at a kept window (s.detach() + w (s - s.detach())), nothing at
        the others: the expected gradient of every parameter is the full one, and the windows left
        out cost only their forward pass (no graph, no backward).
        """
        gru = self.window_encoder.gru
        anchors = sample_anchors(mask, self.anchor_fraction, generator)  # every real step has a window
        keep = anchors.keep.flatten()[real]
        kept, rest = keep.nonzero().squeeze(1), (~keep).nonzero().squeeze(1)
        sampled = gru_rollout(gates, index[kept], frames[kept], None, gru.weight_hh_l0, gru.bias_hh_l0).final()
        weight = anchors.weight.flatten()[real][kept].to(sampled.dtype)[:, None]
        sampled = sampled.detach() + weight * (sampled - sampled.detach())
        final = sampled.new_zeros(real.numel(), sampled.shape[1]).index_copy(0, kept, sampled)
        if rest.numel():
            with torch.no_grad():
                others = gru_rollout(gates.detach(), index[rest], frames[rest], None, gru.weight_hh_l0, gru.bias_hh_l0).final()
            final = final.index_copy(0, rest, others.to(final.dtype))
        return final

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        b, t = out.mask.shape
        logits = self.readout(out.beliefs).view(b, t, self.max_length, -1)
        n = out.goal_info["window"]
        offsets = torch.arange(self.max_length, device=logits.device)
        steps = torch.arange(t, device=logits.device)[None, :, None] + offsets[None, None, :]
        valid = out.mask[..., None] & (offsets[None, None, :] < n.clamp(min=1)[..., None])
        padded = F.pad(batch.actions.clamp(min=0), (0, self.max_length))
        target = padded[torch.arange(b, device=logits.device)[:, None, None], steps]  # a_{t+o}
        ce = F.cross_entropy(logits.flatten(0, 2), target.flatten(), reduction="none").view(b, t, self.max_length)
        correct = (logits.argmax(-1) == target).float()
        return {
            "loss": masked_mean(ce, valid),
            "action_acc": masked_mean(correct[..., 0], out.mask).detach(),
            "window_acc": masked_mean(correct, valid).detach(),
        }
