"""Seeded sampling of frame pairs inside episodes (never across an end or into padding)."""
from __future__ import annotations

import torch
from torch import Tensor


def _uniform(shape: tuple[int, ...], generator: torch.Generator, device: torch.device) -> Tensor:
    return torch.rand(shape, generator=generator, device=generator.device).to(device)


def sample_pairs(lengths: Tensor, num_pairs: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``num_pairs`` index pairs (i, j) per episode, each index uniform in [0, length - 1].

    i and j are independent, so i == j and j < i both occur (the target is the signed j - i), as
    in Ye et al. and AllenAct. Returns two long tensors [B, num_pairs].

    >>> import torch
    >>> i, j = sample_pairs(torch.tensor([3, 1]), 4, torch.Generator().manual_seed(0))
    >>> bool((i[0] < 3).all() and (j[1] == 0).all())
    True
    """
    lengths = lengths.long()
    shape = (lengths.shape[0], num_pairs)
    n = lengths[:, None].to(torch.float64)
    i = (_uniform(shape, generator, lengths.device).double() * n).long()
    j = (_uniform(shape, generator, lengths.device).double() * n).long()
    top = (lengths[:, None] - 1).clamp(min=0)
    return i.clamp(max=top), j.clamp(max=top)  # clamp guards the rand() == 1 - eps edge case


def sample_past_offsets(mask: Tensor, cap: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """A random past offset d per step: uniform in [1, min(cap, t)]; 0 where no past frame exists.

    Returns ``(d, valid)``: long [B, T] and bool [B, T] (``valid`` is a real step with t >= 1),
    so t - d is always a real step of the same episode.

    >>> import torch
    >>> d, valid = sample_past_offsets(torch.ones(1, 4, dtype=torch.bool), 2, torch.Generator().manual_seed(0))
    >>> valid.tolist(), bool(((d >= 1) & (d <= 2))[valid].all())
    ([[False, True, True, True]], True)
    """
    b, t = mask.shape
    steps = torch.arange(t, device=mask.device)[None, :].expand(b, t)
    valid = mask & (steps >= 1)
    span = steps.clamp(min=1, max=cap)  # how many past frames are allowed at each step
    d = 1 + (_uniform((b, t), generator, mask.device).double() * span.double()).long()
    d = torch.minimum(d, span)
    return torch.where(valid, d, torch.zeros_like(d)), valid
