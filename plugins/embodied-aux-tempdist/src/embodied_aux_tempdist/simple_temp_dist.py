"""``simple_temp_dist``: distance to a random past frame from its embedding times the belief."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_tempdist.sampling import sample_past_offsets


class SimpleTempDistLoss(AuxLoss):
    """SimpleTempDist: MLP(proj(O_{t-d}) * B_t) regresses the distance d to a random past frame.

    Implements the SimpleTempDist variant of Li & Weihs (2023), after Aytar et al. (2018),
    "Playing hard exploration games by watching YouTube": at every step t >= 1 a past offset d is
    drawn uniformly from [1, min(max_distance, t)]; O_{t-d} is projected linearly to the belief
    size, multiplied element-wise with B_t, and a 2-layer MLP (``hidden``, 1) predicts
    d / max_distance; squared error averaged over steps. Step 0 has no past and carries no weight.

    Args:
        max_distance: the cap on d, also its normaliser (20).
        hidden: width of the MLP's hidden layer (128, as in the study).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(SimpleTempDistLoss(), agent), agent, make_batch((5, 1)))
    >>> sorted(result)
    ['loss']
    """

    def __init__(self, *, max_distance: int = 20, hidden: int = 128) -> None:
        super().__init__()
        check_range("max_distance", max_distance, 1)
        check_range("hidden", hidden, 1)
        self.max_distance = max_distance
        self.hidden = hidden

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.project = nn.Linear(dims.obs_dim, dims.belief_dim)
        self.mlp = nn.Sequential(nn.Linear(dims.belief_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, 1))

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        d, valid = sample_past_offsets(out.mask, self.max_distance, generator)
        # only the steps that carry weight (real, t >= 1) go through the heads: padding is ~1/3 of a
        # batch; the same rows through the same layers as on the padded [B, T] grid
        rows = valid.flatten().nonzero().squeeze(1)
        dist = d.flatten()[rows]
        past = rows - dist  # flat index of (b, t - d): t - d >= 0 stays in row b
        pred = self.mlp(self.project(out.obs_flat.flatten(0, 1)[past]) * out.beliefs.flatten(0, 1)[rows]).squeeze(-1)
        target = dist.to(pred.dtype) / self.max_distance
        return {"loss": masked_mean((pred - target).pow(2), torch.ones_like(pred, dtype=torch.bool))}
