"""Goal/observation fusion: tile the goal over the grid, concat with O, two 1x1 convs back to O'."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable
from torch.nn import functional as F

#: elements of one block of hidden activations in the fast path (4 MB in float32: it stays in cache)
_BLOCK = 1 << 20


class GoalFusion(nn.Module):
    """Fuse a goal vector G [g] into an observation embedding O [32, 7, 7] (EmbCLIP style).

    G is tiled to [g, 7, 7], concatenated with O, then 1x1 conv -> hidden, ReLU, 1x1 conv -> 32.
    No ReLU after the last conv, as in DESIGN.md, so O' can carry signed goal information.

    With ``residual=True`` the fusion adds its output to O and its last conv starts at zero, so a
    new fusion in front of a *frozen, pretrained* GRU starts by passing O through unchanged (the
    input distribution the GRU was trained on) and learns only the goal's contribution. The probe
    uses it; pretraining, where fusion and GRU learn together, uses the plain form.

    On CPU in float32/float64 (no autocast) the same arithmetic runs as `_FusionMLP`: the first
    conv on [O, tile(G)] is ``W_O O + (W_G G + b)`` with the goal's part once per frame instead of
    once per grid cell (no tile, no concatenation), and the [N * 49, hidden] activations are
    made block by block and made again in backward instead of stored: on CPU those tensors'
    page faults and memory passes cost more than the convolutions' arithmetic. Elsewhere (CUDA,
    autocast) it runs ``self.net`` as written. The parameters are ``self.net``'s either way.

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
        out = self._fast(obs, goal) if self._fast_path(obs, goal) else self._plain(obs, goal)
        return obs + out if self.residual else out

    def _plain(self, obs: Tensor, goal: Tensor) -> Tensor:
        tiled = goal[:, :, None, None].expand(-1, -1, obs.shape[-2], obs.shape[-1])
        return self.net(torch.cat([obs, tiled], dim=1))

    def _fast_path(self, obs: Tensor, goal: Tensor) -> bool:
        weight = self.net[0].weight
        return (obs.device.type == "cpu" and not torch.is_autocast_enabled("cpu")
                and obs.dtype == goal.dtype == weight.dtype and weight.dtype in (torch.float32, torch.float64))

    def _fast(self, obs: Tensor, goal: Tensor) -> Tensor:
        first, second = self.net[0], self.net[2]
        n, c, h, w = obs.shape
        w1 = first.weight.flatten(1)  # [hidden, c + g]
        per_goal = F.linear(goal, w1[:, c:], first.bias)  # the tiled goal's part (and the bias): once per frame
        cells = obs.permute(0, 2, 3, 1).reshape(n * h * w, c)  # a view when O is channels-last (the compressor's)
        out = _FusionMLP.apply(cells, per_goal, w1[:, :c], second.weight.flatten(1), second.bias, h * w)
        return out.view(n, h, w, second.weight.shape[0]).permute(0, 3, 1, 2)  # channels-last [N, 32, H, W]


class _FusionMLP(torch.autograd.Function):
    """out = relu(cells W1^T + per_goal[frame]) W2^T + b2 for cells [N * K, c] (K cells per frame), block by block."""

    @staticmethod
    def forward(ctx, cells: Tensor, per_goal: Tensor, w1: Tensor, w2: Tensor, b2: Tensor, k: int) -> Tensor:  # type: ignore[override]
        n, hidden = per_goal.shape
        frames = max(1, _BLOCK // max(k * hidden, 1))
        out = cells.new_empty(cells.shape[0], w2.shape[0])
        buf = cells.new_empty(min(frames, n) * k, hidden)
        w1_t, w2_t = w1.t(), w2.t()
        for f0 in range(0, n, frames):
            f1 = min(f0 + frames, n)
            act = _hidden(cells[f0 * k : f1 * k], per_goal[f0:f1], w1_t, buf[: (f1 - f0) * k], k)
            torch.addmm(b2, act, w2_t, out=out[f0 * k : f1 * k])
        ctx.k = k
        ctx.save_for_backward(cells, per_goal, w1, w2)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        cells, per_goal, w1, w2 = ctx.saved_tensors
        k = ctx.k
        n, hidden = per_goal.shape
        frames = max(1, _BLOCK // max(k * hidden, 1))
        grad_out = grad_out.contiguous()
        grad_cells = torch.empty_like(cells)
        grad_goal = torch.empty_like(per_goal)
        grad_w1, grad_w2 = torch.zeros_like(w1), torch.zeros_like(w2)
        buf = cells.new_empty(min(frames, n) * k, hidden)
        dbuf = torch.empty_like(buf)
        w1_t = w1.t()
        for f0 in range(0, n, frames):
            f1 = min(f0 + frames, n)
            rows = slice(f0 * k, f1 * k)
            act = _hidden(cells[rows], per_goal[f0:f1], w1_t, buf[: (f1 - f0) * k], k)  # made again, not stored
            d_out = grad_out[rows]
            grad_w2.addmm_(d_out.t(), act)
            d_act = torch.mm(d_out, w2, out=dbuf[: (f1 - f0) * k])
            torch.ops.aten.threshold_backward.grad_input(d_act, act, 0.0, grad_input=d_act)  # through the ReLU
            torch.sum(d_act.view(f1 - f0, k, hidden), 1, out=grad_goal[f0:f1])
            grad_w1.addmm_(d_act.t(), cells[rows])
            torch.mm(d_act, w1, out=grad_cells[rows])
        return grad_cells, grad_goal, grad_w1, grad_w2, grad_out.sum(0), None


def _hidden(cells: Tensor, per_goal: Tensor, w1_t: Tensor, out: Tensor, k: int) -> Tensor:
    """relu(cells W1^T + per_goal repeated over each frame's k cells), written into ``out``."""
    torch.mm(cells, w1_t, out=out)
    out.view(per_goal.shape[0], k, -1).add_(per_goal[:, None, :])
    return out.relu_()
