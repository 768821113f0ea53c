"""Compact on-disk encoding of first-person frames (``frames.npz``).

Frames are stored as a compressed ``.npz`` holding one uint8 array ``frames`` [T, H, W, 3].
Decoding never unpickles (``allow_pickle=False``). See ``docs/data-format.md``.
"""
from __future__ import annotations

import io

import numpy as np


def encode_frames(frames: np.ndarray) -> bytes:
    """Encode uint8 frames [T, H, W, 3] to the bytes of ``frames.npz``."""
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be uint8 [T, H, W, 3], got {frames.dtype} {frames.shape}")
    buf = io.BytesIO()
    np.savez_compressed(buf, frames=frames)
    return buf.getvalue()


def decode_frames(data: bytes) -> np.ndarray:
    """Decode the bytes of ``frames.npz`` back to uint8 frames [T, H, W, 3]."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return npz["frames"]
