"""Seeded hindsight sampling: a future step, or a future window, inside each episode."""
from __future__ import annotations

import torch
from torch import Tensor

#: Size of the hindsight goal embedding (8 in the reference study).
GOAL_DIM = 8


def _steps_left(mask: Tensor) -> Tensor:
    """length - 1 - t at real steps (how many future frames exist), 0 at padding: long [B, T]."""
    lengths = mask.sum(1, keepdim=True)
    steps = torch.arange(mask.shape[1], device=mask.device)[None, :]
    return torch.where(mask, lengths - 1 - steps, torch.zeros_like(steps))


def _uniform(shape: torch.Size, generator: torch.Generator, device: torch.device) -> Tensor:
    return torch.rand(shape, generator=generator, device=generator.device).to(device).double()


def sample_future_steps(mask: Tensor, max_distance: int, generator: torch.Generator) -> Tensor:
    """t' uniform in (t, min(t + max_distance, length - 1)] per step; t' = t at an episode's last step.

    At the last step (action ``done``) no future frame exists, so the goal is the current frame:
    "you are there". Padded steps get t' = t. Returns long [B, T].

    >>> import torch
    >>> sample_future_steps(torch.tensor([[True, True, True]]), 1, torch.Generator().manual_seed(0)).tolist()
    [[1, 2, 2]]
    """
    left = _steps_left(mask)
    span = left.clamp(max=max_distance)
    steps = torch.arange(mask.shape[1], device=mask.device)[None, :].expand_as(mask)
    offset = 1 + (_uniform(mask.shape, generator, mask.device) * span.double()).long()
    offset = torch.minimum(offset, span)  # 0 where span is 0 (last step, padding)
    return steps + offset


def sample_window_lengths(mask: Tensor, max_length: int, generator: torch.Generator) -> Tensor:
    """n uniform in [1, max_length] per step, cut so that t + n <= length - 1 (0 at the last step).

    The window O_t .. O_{t+n} therefore never leaves the episode. Returns long [B, T] (0 at padding).

    >>> import torch
    >>> sample_window_lengths(torch.tensor([[True, True, True, False]]), 20, torch.Generator().manual_seed(0)).tolist()[0][1:]
    [1, 0, 0]
    """
    left = _steps_left(mask)
    n = 1 + (_uniform(mask.shape, generator, mask.device) * max_length).long().clamp(max=max_length - 1)
    return torch.minimum(n, left)
