"""Goal/observation fusion: tile the goal over the grid, concat with O, two 1x1 convs back to O'."""
from __future__ import annotations

import torch
from torch import Tensor, nn


class GoalFusion(nn.Module):
    """Fuse a goal vector G [g] into an observation embedding O [32, 7, 7] (EmbCLIP style).

    G is tiled to [g, 7, 7], concatenated with O, then 1x1 conv -> hidden, ReLU, 1x1 conv -> 32.
    No ReLU after the last conv, as in DESIGN.md, so O' can carry signed goal information.

    With ``residual=True`` the fusion adds its output to O and its last conv starts at zero, so a
    new fusion in front of a *frozen, pretrained* GRU starts by passing O through unchanged (the
    input distribution the GRU was trained on) and learns only the goal's contribution. The probe
    uses it; pretraining, where fusion and GRU learn together, uses the plain form.

    >>> import torch
    >>> GoalFusion(goal_dim=8)(torch.zeros(3, 32, 7, 7), torch.zeros(3, 8)).shape
    torch.Size([3, 32, 7, 7])
    """

    def __init__(self, goal_dim: int, obs_channels: int = 32, hidden_channels: int = 128, residual: bool = False) -> None:
        super().__init__()
        if goal_dim < 1:
            raise ValueError(f"goal_dim must be >= 1, got {goal_dim}")
        self.goal_dim = goal_dim
        self.residual = residual
        self.net = nn.Sequential(
            nn.Conv2d(obs_channels + goal_dim, hidden_channels, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden_channels, obs_channels, 1),
        )
        if residual:
            nn.init.zeros_(self.net[2].weight)
            nn.init.zeros_(self.net[2].bias)

    def forward(self, obs: Tensor, goal: Tensor) -> Tensor:
        """obs [N, 32, H, W], goal [N, g] -> [N, 32, H, W]."""
        tiled = goal[:, :, None, None].expand(-1, -1, obs.shape[-2], obs.shape[-1])
        out = self.net(torch.cat([obs, tiled], dim=1))
        return obs + out if self.residual else out
