"""Which k-step windows (t, t+k) the objectives train on, and the actions inside them."""
from __future__ import annotations

import torch
from torch import Tensor

from embodied_aux.losses import check_range


def window_mask(mask: Tensor, horizon: int) -> Tensor:
    """True at (b, t) when t and t + ``horizon`` are both real steps of episode b.

    Computed from the mask's per-episode lengths, so a window never crosses an episode's end or
    reaches into padding (Ye et al.'s ``[z-k:z]`` slice silently masks nothing when an episode
    starts less than k steps into the window; here there is no such edge).

    >>> import torch
    >>> window_mask(torch.tensor([[True, True, True, True], [True, True, False, False]]), 2).tolist()
    [[True, True, False, False], [False, False, False, False]]
    """
    check_range("horizon", horizon, 1)
    lengths = mask.sum(1)
    steps = torch.arange(mask.shape[1], device=mask.device)
    return mask & (steps[None, :] + horizon < lengths[:, None])


def window_actions(actions: Tensor, qb: Tensor, qt: Tensor, horizon: int) -> Tensor:
    """a_t .. a_{t+k-1} for the query steps (qb, qt): long [Q, k].

    Callers pass queries from :func:`window_mask`, so every index is a real step.

    >>> import torch
    >>> window_actions(torch.tensor([[0, 1, 2, 3]]), torch.tensor([0, 0]), torch.tensor([0, 1]), 2).tolist()
    [[0, 1], [1, 2]]
    """
    idx = qt[:, None] + torch.arange(horizon, device=qt.device)[None, :]
    return actions[qb[:, None], idx]
