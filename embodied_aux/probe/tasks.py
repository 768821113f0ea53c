"""Downstream tasks of the probe and which of their steps are scored.

- ``objectnav``: every step is scored (the goal, an object type, is known from the start).
- ``leave_and_return``: only the steps of the return phase, ``t >= return_start``, are scored. The
  first phase (A to B) *defines* the goal; its actions are not the plan being probed, and its
  frames are what the goal encoder reads.

Any other task (``explore``, ``random_walk``) scores every step; it is only useful for debugging.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.errors import DataError

__all__ = ["PROBE_TASKS", "episode_score_mask", "score_mask"]


def episode_score_mask(task: str, length: int, return_start: int | None = None, key: str = "") -> np.ndarray:
    """bool [length]: the scored steps of one episode (see the module docstring).

    >>> episode_score_mask("objectnav", 3).tolist()
    [True, True, True]
    >>> episode_score_mask("leave_and_return", 4, return_start=2).tolist()
    [False, False, True, True]
    """
    steps = np.arange(length)
    if task == "leave_and_return":
        if return_start is None or return_start < 0:
            raise DataError(f"{key or 'episode'}: leave_and_return episode has no return_start in its meta.json")
        return steps >= int(return_start)
    return np.ones(length, dtype=bool)


def score_mask(tasks: Sequence[str], mask: Tensor, return_start: Tensor | None, keys: Sequence[str] = ()) -> Tensor:
    """bool [B, T]: the scored steps of a padded batch (``mask`` are its real steps)."""
    out = mask.clone()
    steps = torch.arange(mask.shape[1], device=mask.device)
    for i, task in enumerate(tasks):
        if task == "leave_and_return":
            rs = int(return_start[i]) if return_start is not None else -1
            if rs < 0:
                key = keys[i] if i < len(keys) else f"episode {i}"
                raise DataError(f"{key}: leave_and_return episode has no return_start in its meta.json")
            out[i] &= steps >= rs
    return out
