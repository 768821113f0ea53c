"""Visual compressor: frozen-backbone features [C, 7, 7] -> observation embedding O [32, 7, 7]."""
from __future__ import annotations

import torch
from torch import Tensor, nn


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


def _autocast_enabled(device_type: str) -> bool:
    try:
        return torch.is_autocast_enabled(device_type)
    except TypeError:  # torch < 2.4 takes no device type
        return torch.is_autocast_cpu_enabled() if device_type == "cpu" else torch.is_autocast_enabled()
