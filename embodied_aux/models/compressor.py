"""Visual compressor: frozen-backbone features [C, 7, 7] -> observation embedding O [32, 7, 7]."""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

#: From this many backbone channels up, the real steps of a padded channels-last V are read in
#: place by the first convolution (`Compressor.forward_padded`) instead of being gathered into a
#: copy first. At C=2048 the copy's fresh pages cost more than the convolution itself (365 ms
#: against 300 ms for 1,835 frames); at C=128 it is ~4 % of the step.
SLAB_MIN_CHANNELS = 512

_threshold_backward = torch.ops.aten.threshold_backward


class Compressor(nn.Module):
    """Two 1x1 convolutions with ReLUs (EmbCLIP, Khandelwal et al. 2022): C -> 128 -> 32.

    Args:
        in_channels: channels of the backbone's feature map (2048 for CLIP RN50 layer4).
        hidden_channels: width of the first 1x1 conv.
        out_channels: channels of O; O flattened is ``out_channels * 49`` (1568 by default).

    On CPU in full precision the two convolutions run as two matmuls over the feature map's cells
    with a written-out backward (`_CompressCells`): a 1x1 convolution is a matmul over [N * 49, C]
    rows of channels-last V, and doing it by hand lets the ReLUs' backward run in place and O come
    out in the row-major layout that its consumers flatten, instead of oneDNN's channels-last
    tensors and the layout conversions around them. Elsewhere (CUDA, autocast) ``net``, the plain
    convolutions, runs. Same parameters, same arithmetic up to float rounding
    (``tests/test_models_fast_path.py``).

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
        """features [N, C, 7, 7] -> O [N, out_channels, 7, 7] (contiguous on the CPU path).

        V is read channels-last (one copy that also converts fp16 features, none when it arrives
        so, as `TrajectoryBatch.collate` writes it). The result's values do not depend on the path.
        """
        weight = self.net[0].weight
        dtype = features.dtype if _autocast_enabled(features.device.type) else weight.dtype
        features = features.to(dtype=dtype, memory_format=torch.channels_last)
        if not self._runs_cells(features):
            return self.net(features)
        n, c, h, w = features.shape
        return _CompressCells.apply(features.permute(0, 2, 3, 1).reshape(n * h * w, c), None, (n, h, w), *self._weights())

    def _runs_cells(self, features: Tensor) -> bool:
        """Whether the matmul path applies: CPU, full precision, no autocast."""
        return (features.device.type == "cpu" and features.dtype == self.net[0].weight.dtype
                and features.dtype in (torch.float32, torch.float64) and not _autocast_enabled("cpu"))

    def _weights(self) -> tuple[Tensor, Tensor | None, Tensor, Tensor | None]:
        first, second = self.net[0], self.net[2]
        return first.weight.flatten(1), first.bias, second.weight.flatten(1), second.bias

    def reads_in_place(self, features: Tensor) -> bool:
        """Whether `forward_padded` reads this padded V in place (wide, channels-last, CPU, full precision,
        no autocast, no gradient wanted for V); otherwise its caller gathers the real steps first."""
        return (features.dim() == 5 and features.shape[2] >= SLAB_MIN_CHANNELS and self._runs_cells(features)
                and not features.requires_grad and features.permute(0, 1, 3, 4, 2).is_contiguous())

    def forward_padded(self, features: Tensor, lengths: list[int]) -> Tensor:
        """O of the real steps of a right-padded V [B, T, C, 7, 7] (channels-last memory, see
        `reads_in_place`) -> [N, out_channels, 7, 7], batch-major, without copying V.

        The first 1x1 convolution is a matmul per episode on its slab of real steps (the padded
        tensor's own memory). Same arithmetic as gathering and convolving, up to float rounding
        (tests/test_models_fast_path.py).
        """
        h, w = features.shape[-2:]
        return _CompressCells.apply(features.permute(0, 1, 3, 4, 2), list(lengths), (sum(lengths), h, w), *self._weights())


class _CompressCells(torch.autograd.Function):
    """``relu(relu(x W1^T + b1) W2^T + b2)`` over the cells of V, returned as O [N, out, h, w], contiguous.

    ``v`` is either the cells as rows [N * h * w, C] (``lengths`` None), or a padded channels-last
    V [B, T, h, w, C] whose first ``lengths[b]`` steps of episode b are read in place, one matmul per
    episode (its slab of real steps). Forward keeps the two ReLU outputs; backward turns each into
    its ReLU's gradient in place (``threshold_backward`` writing over the incoming matmul's result),
    so it allocates one [rows, hidden] and one [rows, out] buffer, no layout conversions. V gets a
    gradient only in the rows form (the padded form is a frozen backbone's features).
    """

    @staticmethod
    def forward(ctx: Any, v: Tensor, lengths: list[int] | None, shape: tuple[int, int, int], w1: Tensor, b1: Tensor | None,  # type: ignore[override]
                w2: Tensor, b2: Tensor | None) -> Tensor:
        n, h, w = shape
        cells = h * w
        hidden = v.new_empty(n * cells, w1.shape[0])
        if lengths is None:
            _affine(v, w1, b1, out=hidden)
        else:
            row = 0
            for i, steps in enumerate(lengths):
                rows = steps * cells
                if rows:
                    _affine(v[i, :steps].reshape(rows, v.shape[-1]), w1, b1, out=hidden[row:row + rows])
                row += rows
        hidden.relu_()
        out = _affine(hidden, w2, b2).relu_()  # [N * cells, out]
        ctx.save_for_backward(v, w1, w2, hidden, out)
        ctx.lengths, ctx.shape, ctx.has_bias = lengths, shape, (b1 is not None, b2 is not None)
        return out.view(n, cells, -1).transpose(1, 2).contiguous().view(n, -1, h, w)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        v, w1, w2, hidden, out = ctx.saved_tensors
        n, h, w = ctx.shape
        cells = h * w
        need_v, _, _, need_w1, need_b1, need_w2, need_b2 = ctx.needs_input_grad
        # O's gradient as [rows, out] rows and through the last ReLU in one pass, into a buffer of our own
        g_out = torch.empty_like(out)
        _threshold_backward.grad_input(grad.reshape(n, -1, cells).transpose(1, 2).reshape(n * cells, -1), out, 0, grad_input=g_out)
        grad_w2 = g_out.t().mm(hidden) if need_w2 else None
        grad_b2 = g_out.sum(0) if need_b2 and ctx.has_bias[1] else None
        g_hidden = g_out.mm(w2)
        _threshold_backward.grad_input(g_hidden, hidden, 0, grad_input=g_hidden)
        grad_b1 = g_hidden.sum(0) if need_b1 and ctx.has_bias[0] else None
        grad_w1 = grad_v = None
        if ctx.lengths is None:
            grad_w1 = g_hidden.t().mm(v) if need_w1 else None
            grad_v = g_hidden.mm(w1) if need_v else None
        elif need_w1:
            grad_w1 = torch.zeros_like(w1)
            row = 0
            for i, steps in enumerate(ctx.lengths):
                rows = steps * cells
                if rows:
                    grad_w1.addmm_(g_hidden[row:row + rows].t(), v[i, :steps].reshape(rows, v.shape[-1]))
                row += rows
        return grad_v, None, None, grad_w1, grad_b1, grad_w2, grad_b2


def _affine(x: Tensor, weight: Tensor, bias: Tensor | None, out: Tensor | None = None) -> Tensor:
    """``x W^T + b`` into ``out`` (a fresh tensor when None)."""
    if bias is None:
        return torch.mm(x, weight.t(), out=out) if out is not None else torch.mm(x, weight.t())
    return torch.addmm(bias, x, weight.t(), out=out) if out is not None else torch.addmm(bias, x, weight.t())


def _autocast_enabled(device_type: str) -> bool:
    try:
        return torch.is_autocast_enabled(device_type)
    except TypeError:  # torch < 2.4 takes no device type
        return torch.is_autocast_cpu_enabled() if device_type == "cpu" else torch.is_autocast_enabled()
