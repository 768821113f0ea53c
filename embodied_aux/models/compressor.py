"""Visual compressor: frozen-backbone features [C, 7, 7] -> observation embedding O [32, 7, 7]."""
from __future__ import annotations

import torch
from torch import Tensor, nn

#: From this many backbone channels up, the real steps of a padded channels-last V are read in
#: place by the first convolution (`_FirstConvOnSlabs`) instead of being gathered into a copy
#: first. At C=2048 the copy's fresh pages cost more than the convolution itself (365 ms against
#: 300 ms for 1,835 frames); at C=128 it is ~4 % of the step and the convolution stays oneDNN's.
SLAB_MIN_CHANNELS = 512


class Compressor(nn.Module):
    """Two 1x1 convolutions with ReLUs (EmbCLIP, Khandelwal et al. 2022): C -> 128 -> 32.

    Args:
        in_channels: channels of the backbone's feature map (2048 for CLIP RN50 layer4).
        hidden_channels: width of the first 1x1 conv.
        out_channels: channels of O; O flattened is ``out_channels * 49`` (1568 by default).

    >>> import torch
    >>> Compressor(64)(torch.zeros(5, 64, 7, 7)).shape
    torch.Size([5, 32, 7, 7])
    """

    def __init__(self, in_channels: int, hidden_channels: int = 128, out_channels: int = 32) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, hidden_channels, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden_channels, out_channels, 1),
            nn.ReLU(inplace=True),
        )

    def forward(self, features: Tensor) -> Tensor:
        """features [N, C, 7, 7] -> O [N, out_channels, 7, 7].

        The convolutions run channels-last (one copy that also converts fp16 features): oneDNN's
        1x1 convolutions are ~2x faster on CPU that way than on NCHW 7x7 maps, forward and backward
        (docs/performance.md). The result's values do not depend on the memory format.
        """
        weight = self.net[0].weight
        dtype = features.dtype if _autocast_enabled(features.device.type) else weight.dtype
        return self.net(features.to(dtype=dtype, memory_format=torch.channels_last))

    def reads_in_place(self, features: Tensor) -> bool:
        """Whether `forward_padded` reads this padded V in place (wide, channels-last, CPU, full precision,
        no autocast, no gradient wanted for V); otherwise its caller gathers the real steps first."""
        first = self.net[0]
        return (features.dim() == 5 and features.shape[2] >= SLAB_MIN_CHANNELS and features.device.type == "cpu"
                and features.dtype == first.weight.dtype and features.dtype in (torch.float32, torch.float64)
                and not features.requires_grad
                and not _autocast_enabled("cpu") and features.permute(0, 1, 3, 4, 2).is_contiguous())

    def forward_padded(self, features: Tensor, lengths: list[int]) -> Tensor:
        """O of the real steps of a right-padded V [B, T, C, 7, 7] (channels-last memory, see
        `reads_in_place`) -> [N, out_channels, 7, 7], batch-major, without copying V.

        The first 1x1 convolution is a matmul per episode on its slab of real steps (the padded
        tensor's own memory), the rest of the compressor runs as in `forward`. Same arithmetic as
        gathering and convolving, up to float rounding (tests/test_models_fast_path.py).
        """
        first = self.net[0]
        hidden = _FirstConvOnSlabs.apply(features.permute(0, 1, 3, 4, 2), lengths, first.weight.flatten(1), first.bias)
        return self.net[1:](hidden)


class _FirstConvOnSlabs(torch.autograd.Function):
    """1x1 conv over each episode's real steps, read in place from a padded channels-last V.

    Forward: one ``addmm`` per episode, ``V[b, :n]`` viewed as [n * 49, C], into one output.
    Backward: the weight gradient as the sum of those episodes' [hidden, rows] x [rows, C]
    products, the bias gradient a column sum; V never gets a gradient (it is a frozen backbone's).
    """

    @staticmethod
    def forward(ctx, v_cl: Tensor, lengths: list[int], weight: Tensor, bias: Tensor | None) -> Tensor:  # type: ignore[override]
        b, t, h, w, c = v_cl.shape
        cells = h * w
        out = torch.empty((sum(lengths), weight.shape[0], h, w), dtype=v_cl.dtype, device=v_cl.device, memory_format=torch.channels_last)
        flat = out.permute(0, 2, 3, 1).view(-1, weight.shape[0])  # [N * 49, hidden], the same memory
        wt = weight.t()
        row = 0
        for i, n in enumerate(lengths):
            rows = n * cells
            if rows:
                slab = v_cl[i, :n].reshape(rows, c)
                if bias is None:
                    torch.mm(slab, wt, out=flat[row:row + rows])
                else:
                    torch.addmm(bias, slab, wt, out=flat[row:row + rows])
            row += rows
        ctx.save_for_backward(v_cl, weight)
        ctx.lengths = list(lengths)
        ctx.has_bias = bias is not None
        return out

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        v_cl, weight = ctx.saved_tensors
        c = v_cl.shape[-1]
        cells = v_cl.shape[2] * v_cl.shape[3]
        g = grad.permute(0, 2, 3, 1).reshape(-1, weight.shape[0])  # a view when grad is channels-last
        grad_w = grad_b = None
        if ctx.needs_input_grad[2]:
            grad_w = torch.zeros_like(weight)
            row = 0
            for i, n in enumerate(ctx.lengths):
                rows = n * cells
                if rows:
                    grad_w.addmm_(g[row:row + rows].t(), v_cl[i, :n].reshape(rows, c))
                row += rows
        if ctx.has_bias and ctx.needs_input_grad[3]:
            grad_b = g.sum(0)
        return None, None, grad_w, grad_b


def _autocast_enabled(device_type: str) -> bool:
    try:
        return torch.is_autocast_enabled(device_type)
    except TypeError:  # torch < 2.4 takes no device type
        return torch.is_autocast_cpu_enabled() if device_type == "cpu" else torch.is_autocast_enabled()
