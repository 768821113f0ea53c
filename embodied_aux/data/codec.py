"""Compact on-disk encoding of first-person frames (``frames.npz``).

Frames are stored as a deflate-compressed ``.npz`` (a zip holding one ``frames.npy``, uint8
[T, H, W, 3]). The embedded simulator's flat-shaded frames compress to about 0.5 KB per 64x64
frame (12 KB raw). The zip is written by hand with a fixed timestamp, fixed attributes and a fixed
compression level, so the same frames give the same bytes at any time on any machine. Decoding
uses ``np.load(allow_pickle=False)``: it never unpickles. See ``docs/data-format.md``.

>>> import numpy as np
>>> frames = np.zeros((2, 4, 4, 3), dtype=np.uint8)
>>> data = encode_frames(frames)
>>> data == encode_frames(frames.copy()) and decode_frames(data).shape == (2, 4, 4, 3)
True
"""
from __future__ import annotations

import io
import zipfile

import numpy as np

__all__ = ["encode_frames", "decode_frames"]

_ENTRY = "frames.npy"
_DATE = (1980, 1, 1, 0, 0, 0)
_LEVEL = 6


def encode_frames(frames: np.ndarray) -> bytes:
    """Encode uint8 frames [T, H, W, 3] to the bytes of ``frames.npz`` (deterministic)."""
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be uint8 [T, H, W, 3], got {frames.dtype} {frames.shape}")
    npy = io.BytesIO()
    np.lib.format.write_array(npy, np.ascontiguousarray(frames), allow_pickle=False)
    buf = io.BytesIO()
    info = zipfile.ZipInfo(_ENTRY, date_time=_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    info.create_system = 3
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr(info, npy.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=_LEVEL)
    return buf.getvalue()


def decode_frames(data: bytes) -> np.ndarray:
    """Decode the bytes of ``frames.npz`` back to uint8 frames [T, H, W, 3] (no unpickling)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return npz["frames"]
