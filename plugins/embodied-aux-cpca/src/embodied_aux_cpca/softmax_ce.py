"""Cross-entropy over ``queries @ keys.T`` without keeping the [M, N] logits: row blocks, recomputed in backward.

Why: ``cpca_softmax`` scores every rollout prediction (M ~ 14,000 at horizon 16 on 1,024 frames)
against every frame of the batch (N). ``F.cross_entropy(q @ k.T, target)`` writes the logits,
their log-softmax and, backward, a zero-filled one-hot gradient and the softmax gradient: four
fresh [M, N] tensors (56 MB each at k = 16), each paid for in page faults when first written and
in passes over memory. Here the logits are made one block of rows at a time into one reused
buffer that stays in cache: forward keeps only each row's log-sum-exp; backward makes the block
again (a cheap matmul: the factors are ~33 wide, see ``CPCASoftmaxLoss``), turns it into
``softmax - onehot`` in place and multiplies it out. Same values as ``F.cross_entropy``, up to
float rounding (the plugin's tests compare values and gradients).
"""
from __future__ import annotations

from typing import Iterator

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

#: elements of one block of logits (4 MB in float32: it stays in cache)
_BLOCK = 1 << 20


def _logit_blocks(queries: Tensor, keys: Tensor) -> Iterator[tuple[int, int, Tensor]]:
    """``(start, stop, queries[start:stop] @ keys.T)`` for consecutive row blocks of about `_BLOCK`
    elements, each written into the same reused buffer (valid until the next block is made)."""
    m, n = queries.shape[0], keys.shape[0]
    rows = max(1, _BLOCK // max(n, 1))
    buf = queries.new_empty(min(rows, m), n)
    keys_t = keys.t()
    for start in range(0, m, rows):
        stop = min(start + rows, m)
        yield start, stop, torch.mm(queries[start:stop], keys_t, out=buf[: stop - start])


class _BlockedCrossEntropy(torch.autograd.Function):
    @staticmethod
    def forward(ctx, queries: Tensor, keys: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        m = queries.shape[0]
        lse = queries.new_empty(m)
        picked = queries.new_empty(m)
        hit = torch.empty(m, dtype=torch.bool, device=queries.device)
        for start, stop, block in _logit_blocks(queries, keys):
            tgt = target[start:stop]
            torch.logsumexp(block, 1, out=lse[start:stop])
            picked[start:stop] = block.gather(1, tgt[:, None]).squeeze(1)
            hit[start:stop] = block.argmax(1) == tgt
        ctx.save_for_backward(queries, keys, target, lse)
        ctx.mark_non_differentiable(hit)
        return lse - picked, hit

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_ce: Tensor, _grad_hit: Tensor | None) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        queries, keys, target, lse = ctx.saved_tensors
        grad_q = torch.empty_like(queries)
        grad_k = torch.zeros_like(keys)
        for start, stop, block in _logit_blocks(queries, keys):
            g = grad_ce[start:stop]
            # d ce / d logits = g * (softmax - onehot(target))
            block.sub_(lse[start:stop, None]).exp_().mul_(g[:, None])
            block[torch.arange(stop - start, device=block.device), target[start:stop]] -= g
            torch.mm(block, keys, out=grad_q[start:stop])
            grad_k.addmm_(block.t(), queries[start:stop])
        return grad_q, grad_k, None


def blocked_cross_entropy(queries: Tensor, keys: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
    """Per-row ``F.cross_entropy(queries @ keys.T, target, reduction="none")`` and whether each row's arg-max is its target.

    Args:
        queries: [M, D]; keys: [N, D]; target: long [M] in [0, N).

    Returns:
        ce [M] (differentiable in ``queries`` and ``keys``) and hit, bool [M] (no gradient).

    >>> import torch
    >>> q, k, t = torch.randn(5, 3), torch.randn(4, 3), torch.tensor([0, 1, 2, 3, 0])
    >>> ce, hit = blocked_cross_entropy(q, k, t)
    >>> torch.allclose(ce, torch.nn.functional.cross_entropy(q @ k.T, t, reduction="none"), atol=1e-6)
    True
    """
    # in float32 (or wider) whatever the factors' precision: under autocast the reference's
    # cross-entropy runs in float32 too
    dtype = torch.promote_types(torch.promote_types(queries.dtype, keys.dtype), torch.float32)
    with torch.autocast(device_type=queries.device.type, enabled=False):
        return _BlockedCrossEntropy.apply(queries.to(dtype), keys.to(dtype), target)
