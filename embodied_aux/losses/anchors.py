"""Anchor sampling: roll an objective out from a random subset of each episode's steps, unbiasedly.

Why: the rollout objectives (``cpca``, ``cpca_softmax``, ``pbl``, ``hindsight_traj``) run an
auxiliary GRU from every real step (an *anchor*) of every episode, which costs 2-3x the agent's
whole training step. Rolling out from a fraction of the anchors cuts that cost in proportion;
weighting each kept anchor's terms by the inverse of its inclusion probability (Horvitz-Thompson)
keeps the expected sampled loss equal to the full one, so the option trades gradient noise for
compute without changing what is optimised.

Design: per episode with Q candidate anchors, keep m = ceil(fraction * Q) of them uniformly
without replacement (every episode keeps at least one). Each candidate is then kept with
probability pi = m / Q, and a loss written as a sum over anchors, sum_t l_t / D with D fixed by the
batch (the *full* count of terms, not the sampled one), is estimated by
sum_{t kept} (l_t / pi) / D, whose expectation is the full loss exactly. A fixed count per episode
(rather than an independent coin per anchor) makes every step cost the same, which is what lets a
study match CPU time by frames. ``docs/pretraining.md`` (*Rolling out from fewer anchors*) explains the choice.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from embodied_aux.losses.base import check_range

__all__ = ["AnchorSample", "anchor_mean", "check_anchor_fraction", "sample_anchors"]


def check_anchor_fraction(value: float) -> float:
    """``value`` as a float when it is in (0, 1]; else a one-line ``ValueError`` naming the option.

    >>> check_anchor_fraction(0.25)
    0.25
    >>> check_anchor_fraction(0)
    Traceback (most recent call last):
    ...
    ValueError: anchor_fraction must be in (0, 1] (the share of each episode's steps a rollout starts from), got 0
    """
    check_range("anchor_fraction", value, 0, 1, low_open=True, why="the share of each episode's steps a rollout starts from")
    return float(value)


@dataclass(frozen=True)
class AnchorSample:
    """Which candidate anchors a step keeps, and the weight of each kept anchor's terms.

    Attributes:
        keep: bool [B, T]: kept anchors (a subset of the candidates).
        weight: float64 [B, T]: 1 / pi at kept anchors (pi = m / Q, the episode's inclusion
            probability), 0 elsewhere. Multiply each kept anchor's loss terms by it and divide by
            the full number of terms.
    """

    keep: Tensor
    weight: Tensor


def sample_anchors(candidates: Tensor, fraction: float, generator: torch.Generator) -> AnchorSample:
    """Keep ceil(``fraction`` x Q) of each episode's Q candidate anchors, uniformly without replacement.

    Args:
        candidates: bool [B, T]: the steps an objective would roll out from (e.g. the real steps
            with a next step); row b is episode b.
        fraction: in (0, 1] (`check_anchor_fraction`); 1 keeps every candidate with weight 1 and
            draws nothing from ``generator``.
        generator: the step's generator. The draw has the shape of ``candidates``, so it depends
            only on the batch's shape (what is at padded steps never changes which anchors are kept).

    >>> import torch
    >>> cand = torch.tensor([[True, True, True, True, False], [True, True, False, False, False]])
    >>> s = sample_anchors(cand, 0.5, torch.Generator().manual_seed(0))
    >>> s.keep.sum(1).tolist(), s.weight.max(1).values.tolist()
    ([2, 1], [2.0, 2.0])
    >>> bool((s.keep <= cand).all()), sample_anchors(cand, 1.0, torch.Generator()).weight.sum().item()
    (True, 6.0)
    """
    fraction = check_anchor_fraction(fraction)
    candidates = candidates.bool()
    count = candidates.sum(1)  # Q per episode
    if fraction == 1.0:
        return AnchorSample(keep=candidates, weight=candidates.double())
    # m = ceil(fraction * Q); the tolerance keeps 0.3 * 10 = 3.0000000000000004 at 3
    kept = torch.ceil(count.double() * fraction - 1e-9).long().clamp(min=1)
    kept = torch.minimum(kept, count)
    draw = torch.rand(candidates.shape, generator=generator, device=generator.device).to(candidates.device).double()
    draw = draw.masked_fill(~candidates, math.inf)  # non-candidates rank last
    rank = draw.argsort(dim=1).argsort(dim=1)  # each step's place in a uniform random order of its episode
    keep = candidates & (rank < kept[:, None])
    weight = torch.where(keep, (count.double() / kept.clamp(min=1).double())[:, None], torch.zeros((), dtype=torch.float64,
                                                                                                  device=candidates.device))
    return AnchorSample(keep=keep, weight=weight)


def anchor_mean(values: Tensor, weight: Tensor, total: Tensor) -> Tensor:
    """The full objective's mean over its ``total`` terms, estimated from the kept terms (Horvitz-Thompson).

    Args:
        values: [P] the loss terms of the kept anchors.
        weight: [P] each term's anchor weight (`AnchorSample.weight` at its anchor).
        total: how many terms the full objective averages (its denominator, a tensor so that no
            host sync is needed); 0 gives 0 with gradient, as ``masked_mean`` does.

    >>> import torch
    >>> anchor_mean(torch.tensor([1.0, 3.0]), torch.tensor([2.0, 2.0]), torch.tensor(4))
    tensor(2.)
    """
    return (values * weight.to(values.dtype)).sum() / total.clamp(min=1).to(values.dtype)
