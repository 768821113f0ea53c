"""Process settings for CPU training that change speed, never results: how big tensors get memory.

A training step allocates tens to hundreds of MB of fresh activations and gradients. Two things
make that slow on Linux, and each has a switch (docs/performance.md, "Memory"):

- **Huge pages for big tensors.** glibc serves allocations above its mmap threshold (32 MB at
  most) with fresh pages from the system and returns them when freed, so with 4 KB pages every
  first touch of a page is a fault: filling a fresh 735 MB tensor took 312 ms here against 58 ms
  with 2 MB pages. PyTorch's CPU allocator asks for transparent huge pages on allocations from 2 MB
  when ``THP_MEM_ALLOC_ENABLE=1`` (its own switch, read at the first allocation that needs it, so
  it works after ``import torch``); Linux must allow them (``madvise`` or ``always`` in
  ``/sys/kernel/mm/transparent_hugepage/enabled``, the usual default).
- **Keeping freed memory.** glibc hands the top of its heap back to the system once more than its
  trim threshold is free, and serves allocations from its mmap threshold up (32 MB at most) with
  fresh pages that it unmaps when they are freed, so with huge pages on a step's big tensors cost
  fresh 2 MB pages every step: a fresh 24 MB tensor filled in 7.1 ms against 1.0 ms when the heap
  keeps it, and at C=128 and 2,048 frames the compressor's [100K, 128] activation (51 MB) came out
  of its matmul in 83-101 ms against 27-31 ms into reused memory. ``keep_freed_heap`` raises the
  trim threshold to 1 GiB and turns glibc's mmap off (``M_MMAP_MAX`` 0) through ``mallopt``, so
  every step's tensors reuse the last step's memory. glibc still maps memory when its heap cannot
  grow, and for blocks beyond a thread's own 64 MB heap in threads other than the main one. The
  price is memory kept rather than returned: peak RSS of a training step +3-16 % (plateauing
  within ~60 steps of mixed batch shapes, docs/performance.md).

Both respect a user's choice: ``THP_MEM_ALLOC_ENABLE``, and glibc's ``MALLOC_TRIM_THRESHOLD_``,
``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_MMAP_MAX_`` or a ``glibc.malloc`` tunable in ``GLIBC_TUNABLES``,
set beforehand, win. Both export their setting in the environment, so study jobs and loader workers get it too.
Elsewhere (macOS, musl, Windows) they are no-ops.
"""
from __future__ import annotations

import ctypes
import os
import platform
import sys
from dataclasses import dataclass

THP_ENV = "THP_MEM_ALLOC_ENABLE"
TRIM_ENV = "MALLOC_TRIM_THRESHOLD_"
MMAP_ENV = "MALLOC_MMAP_THRESHOLD_"
MMAP_MAX_ENV = "MALLOC_MMAP_MAX_"
#: free memory glibc keeps at the top of its heap before handing it back (its default: 128 KB)
TRIM_THRESHOLD = 1 << 30
#: how many blocks glibc may serve with mmap at once (its default: 65,536); 0 serves all from the heap
MMAP_MAX = 0
#: a user's own glibc malloc settings: any of these set beforehand and ours are left out
USER_MALLOC_ENVS = (TRIM_ENV, MMAP_ENV, MMAP_MAX_ENV)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # <malloc.h>

__all__ = ["MemorySettings", "THP_ENV", "configure_cpu_memory", "enable_huge_pages", "keep_freed_heap"]


@dataclass(frozen=True)
class MemorySettings:
    """What `configure_cpu_memory` left in effect (the benchmarks print it)."""

    huge_pages: bool
    heap_kept: bool

    def __str__(self) -> str:
        return f"huge_pages={'on' if self.huge_pages else 'off'} heap={'kept' if self.heap_kept else 'default'}"


def configure_cpu_memory() -> MemorySettings:
    """Both settings below; call it first thing in a training process."""
    return MemorySettings(huge_pages=enable_huge_pages(), heap_kept=keep_freed_heap())


def enable_huge_pages() -> bool:
    """Turn PyTorch's huge-page allocation on unless ``THP_MEM_ALLOC_ENABLE`` is already set (a
    user's ``0`` wins). Children (study jobs, loader workers) inherit it. Returns whether it is on."""
    os.environ.setdefault(THP_ENV, "1")
    return os.environ[THP_ENV] == "1"


def keep_freed_heap() -> bool:
    """Have glibc keep up to 1 GiB of freed heap and serve every allocation from its heap.

    Returns whether these are the settings in effect: True when applied here, or when this
    process started with them exported by a parent; False on another C library or when the user
    set glibc's own malloc options (left as they are).
    """
    ours = {TRIM_ENV: str(TRIM_THRESHOLD), MMAP_MAX_ENV: str(MMAP_MAX)}
    preset = {name: os.environ.get(name) for name in USER_MALLOC_ENVS}
    if "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return False
    if any(value is not None for value in preset.values()):
        return {k: v for k, v in preset.items() if v is not None} == ours  # exported by a parent: read at its start
    libc = _glibc()
    if libc is None:
        return False
    if libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) != 1 or libc.mallopt(_M_MMAP_MAX, MMAP_MAX) != 1:
        return False
    os.environ.update(ours)  # child processes read them at start
    return True


def _glibc() -> ctypes.CDLL | None:
    """This process's C library when it is glibc (``mallopt`` and its option numbers are glibc's)."""
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL(None)
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        return libc
    except (OSError, AttributeError):
        return None
