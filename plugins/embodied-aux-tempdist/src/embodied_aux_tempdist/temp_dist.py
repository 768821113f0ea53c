"""``temp_dist``: signed temporal distance between two frames of an episode (Ye et al.)."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, check_range, masked_mean
from embodied_aux.models import AgentOutput
from embodied_aux_tempdist.sampling import sample_pairs


class TempDistLoss(AuxLoss):
    """TempDist: a linear head on [O_i, O_j, B_end] regresses the normalised signed distance (j - i).

    Implements temporal distance of Ye et al. (2020), "Auxiliary Tasks Speed Up Learning PointGoal
    Navigation", as ported in AllenAct (``TemporalDistanceLoss``) and used by Li & Weihs (2023).
    Per episode, ``num_pairs`` pairs (i, j) are drawn uniformly and independently from its steps;
    the target is (j - i) / (length - 1), in [-1, 1]; the loss is the squared error, averaged
    over the pairs of episodes with at least ``min_length`` steps. Shorter episodes carry no
    weight (a batch of only short episodes gives a zero loss, never a NaN). B_end is each
    episode's own final belief.

    Args:
        num_pairs: pairs drawn per episode per step (8, as in Ye et al.).
        min_length: episodes shorter than this carry no weight (7: AllenAct's ``end - start > 5``).

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> result, _ = run_loss(build_loss(TempDistLoss(), agent), agent, make_batch((9, 1)))
    >>> sorted(result)
    ['loss', 'weighted_fraction']
    """

    def __init__(self, *, num_pairs: int = 8, min_length: int = 7) -> None:
        super().__init__()
        check_range("num_pairs", num_pairs, 1)
        check_range("min_length", min_length, 2, why="a distance needs two frames")
        self.num_pairs = num_pairs
        self.min_length = min_length

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.decoder = nn.Linear(2 * dims.obs_dim + dims.belief_dim, 1)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        obs = out.obs_flat
        b = obs.shape[0]
        lengths = out.lengths.to(obs.device)
        i, j = sample_pairs(lengths, self.num_pairs, generator)
        rows = torch.arange(b, device=obs.device)[:, None]
        final = out.belief_end[:, None, :].expand(b, self.num_pairs, -1)
        pred = self.decoder(torch.cat([obs[rows, i], obs[rows, j], final], dim=-1)).squeeze(-1)
        target = (j - i).to(pred.dtype) / (lengths[:, None] - 1).clamp(min=1).to(pred.dtype)
        weighted = (lengths >= self.min_length)[:, None].expand_as(pred)
        loss = masked_mean((pred - target).pow(2), weighted)
        return {"loss": loss, "weighted_fraction": weighted[:, 0].float().mean()}
