"""`random_conv`: a seeded, frozen random CNN, the default backbone for simulator frames.

Random convolutional features are a cheap, surprisingly informative stand-in for a pretrained
encoder on simple rendered scenes (colour, layout and edges survive random projections), and they
cost no download. The weights depend only on ``(channels, seed)``, drawn from a private generator
so the global RNG is untouched: two instances with the same arguments are identical on any
machine, which is why checkpoints need not store them.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from embodied_aux.backbones.base import FrozenBackbone
from embodied_aux.data.schema import FEATURE_GRID

_MIN_SIZE = 32


class RandomConvBackbone(FrozenBackbone):
    """A 4x4-patch convolution and a strided 3x3 convolution with ReLUs, adaptive average pooling
    to 7x7, then a per-frame layer norm over [C, 7, 7] so features are O(1) whatever the scene's
    brightness. About 4 M multiply-adds per 64x64 frame (C=128): pretraining streams every frame through it.

    Args:
        channels: output channels C (the compressor's input channels).
        seed: seeds the orthogonal initialisation.

    >>> import torch
    >>> bb = RandomConvBackbone(channels=16)
    >>> bb(torch.zeros(2, 64, 64, 3, dtype=torch.uint8)).shape
    torch.Size([2, 16, 7, 7])
    """

    name = "random_conv"

    def __init__(self, channels: int = 128, seed: int = 0) -> None:
        if not isinstance(channels, int) or channels < 1:
            raise ValueError(f"random_conv: channels must be a positive int, got {channels!r}")
        super().__init__(channels, {"channels": channels, "seed": int(seed)})
        with torch.random.fork_rng(devices=[]):  # nn.Conv2d's default init would consume the global RNG
            self.convs = nn.ModuleList([
                nn.Conv2d(3, 48, kernel_size=4, stride=4),  # non-overlapping 4x4 patches: cheap first layer
                nn.Conv2d(48, channels, kernel_size=3, stride=2, padding=1),
            ])
        gen = torch.Generator().manual_seed(int(seed))
        for conv in self.convs:
            nn.init.orthogonal_(conv.weight, gain=math.sqrt(2.0), generator=gen)
            nn.init.uniform_(conv.bias, -0.1, 0.1, generator=gen)
        # frames in [0, 1]: centre and scale so the first layer sees roughly unit-variance input
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1), persistent=False)
        self._freeze()

    def extract(self, images: Tensor) -> Tensor:
        if min(images.shape[-2:]) < _MIN_SIZE:
            raise ValueError(f"random_conv: frames must be at least {_MIN_SIZE}x{_MIN_SIZE}, got {list(images.shape[-2:])}")
        x = (images - self.mean) / self.std
        for conv in self.convs:
            x = F.relu(conv(x))
        x = F.adaptive_avg_pool2d(x, FEATURE_GRID)
        return F.layer_norm(x, x.shape[1:])
