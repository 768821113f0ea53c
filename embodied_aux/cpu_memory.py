"""A process setting for CPU training that changes speed, never results: huge pages for big tensors.

A training step allocates tens to hundreds of MB of fresh activations and gradients, and every one
of them is returned to the system when freed; with 4 KB pages the first touch of each page is a
fault, so filling a fresh 735 MB tensor took 312 ms here against 58 ms with 2 MB pages
(docs/performance.md). PyTorch's CPU allocator asks for transparent huge pages on large
allocations when ``THP_MEM_ALLOC_ENABLE=1`` (its own switch, read at the first allocation that
needs it, so it works after ``import torch``); Linux must allow them (``madvise`` or ``always`` in
``/sys/kernel/mm/transparent_hugepage/enabled``, the usual default). Elsewhere it is a no-op.
"""
from __future__ import annotations

import os

THP_ENV = "THP_MEM_ALLOC_ENABLE"

__all__ = ["THP_ENV", "enable_huge_pages"]


def enable_huge_pages() -> bool:
    """Turn PyTorch's huge-page allocation on unless ``THP_MEM_ALLOC_ENABLE`` is already set (a
    user's ``0`` wins). Children (study jobs, loader workers) inherit it. Returns whether it is on."""
    os.environ.setdefault(THP_ENV, "1")
    return os.environ[THP_ENV] == "1"
