"""Which (t, t+1) transitions the dynamics objectives train on."""
from __future__ import annotations

import torch
from torch import Tensor


def next_step_mask(mask: Tensor) -> Tensor:
    """True at (b, t) when both t and t+1 are real steps of episode b (so the pair stays inside it).

    >>> import torch
    >>> next_step_mask(torch.tensor([[True, True, True], [True, False, False]])).tolist()
    [[True, True, False], [False, False, False]]
    """
    valid = torch.zeros_like(mask)
    valid[:, :-1] = mask[:, 1:] & mask[:, :-1]
    return valid


def subsample_mask(valid: Tensor, rate: float, generator: torch.Generator, *, min_count: int = 10) -> Tensor:
    """Keep each valid entry with probability ``rate`` (AllenAct's Bernoulli subsampling).

    Everything is kept when ``rate >= 1`` or when fewer than ``min_count`` entries are valid, so
    the loss never averages over an empty set. The draw has the shape of ``valid`` and does not
    depend on its content, so padded steps cannot change which real steps are kept.

    >>> import torch
    >>> g = torch.Generator().manual_seed(0)
    >>> subsample_mask(torch.ones(2, 3, dtype=torch.bool), 1.0, g).all().item()
    True
    """
    if rate >= 1.0:
        return valid
    draw = torch.rand(valid.shape, generator=generator, device=generator.device).to(valid.device) < rate
    if int(valid.sum()) < min_count:
        return valid
    return valid & draw
