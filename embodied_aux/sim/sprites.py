"""Object sprites: one palette-index image per shape, drawn once and cached.

A sprite is a billboard standing on the floor; its pixels hold 0 (transparent), 1 (the type's
main colour), 2 (its second colour) or 3 (a dark accent). Shapes are written as masks over
(u, v) in [0, 1]^2 with v pointing up, so objects differ by silhouette as well as colour and size.

>>> tex = sprite_texture("chair")
>>> tex.shape, int(tex.max()) <= 3, bool((tex == 0).any())
((32, 32), True, True)
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from embodied_aux.sim.world import OBJECT_TYPES

__all__ = ["TEXTURE_SIZE", "sprite_texture", "sprite_atlas"]

TEXTURE_SIZE = 32


def _ellipse(u: np.ndarray, v: np.ndarray, cu: float, cv: float, ru: float, rv: float) -> np.ndarray:
    return ((u - cu) / ru) ** 2 + ((v - cv) / rv) ** 2 <= 1.0


def _box(u: np.ndarray, v: np.ndarray, u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    return (u >= u0) & (u < u1) & (v >= v0) & (v < v1)


def _draw(shape: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    t = np.zeros(u.shape, dtype=np.uint8)

    def put(mask: np.ndarray, value: int) -> None:
        t[mask] = value

    if shape == "box":
        put(_box(u, v, 0, 0, 1, 1), 1); put(_box(u, v, 0, 0.82, 1, 1), 2); put(_box(u, v, 0.47, 0.35, 0.53, 1), 3)
    elif shape == "cabinet":
        put(_box(u, v, 0, 0, 1, 1), 1); put(_box(u, v, 0.48, 0.02, 0.52, 0.98), 3)
        put(_box(u, v, 0.38, 0.45, 0.44, 0.6) | _box(u, v, 0.56, 0.45, 0.62, 0.6), 2); put(_box(u, v, 0, 0, 1, 0.03), 3)
    elif shape == "drawers":
        put(_box(u, v, 0, 0, 1, 1), 1)
        for k in (0.33, 0.66):
            put(_box(u, v, 0.02, k - 0.02, 0.98, k + 0.02), 3)
        for k in (0.17, 0.5, 0.83):
            put(_box(u, v, 0.42, k - 0.05, 0.58, k + 0.05), 2)
    elif shape == "counter":
        put(_box(u, v, 0, 0, 1, 0.88), 1); put(_box(u, v, 0, 0.86, 1, 1), 2)
        for k in (0.33, 0.66):
            put(_box(u, v, k - 0.015, 0.05, k + 0.015, 0.84), 3)
    elif shape == "stove":
        put(_box(u, v, 0, 0, 1, 0.9), 1); put(_box(u, v, 0.15, 0.15, 0.85, 0.6), 3)
        put(_box(u, v, 0, 0.9, 1, 1), 2); put(_box(u, v, 0.1, 0.7, 0.9, 0.8), 2)
    elif shape in ("table", "low_table", "desk"):
        put(_box(u, v, 0, 0.82, 1, 1), 1); put(_box(u, v, 0.04, 0, 0.12, 0.82) | _box(u, v, 0.88, 0, 0.96, 0.82), 2)
        if shape == "desk":
            put(_box(u, v, 0.62, 0.05, 0.96, 0.82), 1); put(_box(u, v, 0.62, 0.42, 0.96, 0.46), 3)
        if shape == "low_table":
            put(_box(u, v, 0.3, 0.5, 0.7, 0.55), 3)
    elif shape == "chair":
        put(_box(u, v, 0.1, 0.45, 0.9, 0.55), 1); put(_box(u, v, 0.15, 0.55, 0.85, 1.0), 1)
        put(_box(u, v, 0.25, 0.65, 0.75, 0.9), 2); put(_box(u, v, 0.12, 0, 0.22, 0.45) | _box(u, v, 0.78, 0, 0.88, 0.45), 3)
    elif shape == "office_chair":
        put(_box(u, v, 0.1, 0, 0.9, 0.06), 3); put(_box(u, v, 0.45, 0.06, 0.55, 0.42), 3)
        put(_box(u, v, 0.12, 0.4, 0.88, 0.5), 1); put(_ellipse(u, v, 0.5, 0.73, 0.33, 0.24), 1)
    elif shape in ("sofa", "armchair"):
        put(_box(u, v, 0, 0, 1, 0.5), 1); put(_box(u, v, 0.08, 0.5, 0.92, 0.95), 1)
        put(_box(u, v, 0, 0, 0.14, 0.68) | _box(u, v, 0.86, 0, 1, 0.68), 2); put(_box(u, v, 0, 0, 1, 0.06), 3)
        if shape == "sofa":
            put(_box(u, v, 0.49, 0.1, 0.51, 0.9), 3)
    elif shape == "bed":
        put(_box(u, v, 0, 0, 1, 0.25), 3); put(_box(u, v, 0, 0.25, 1, 0.6), 1)
        put(_box(u, v, 0.05, 0.6, 0.4, 0.75), 2); put(_box(u, v, 0, 0, 0.05, 1), 3)
    elif shape == "tv":
        put(_box(u, v, 0.05, 0, 0.95, 0.3), 2); put(_box(u, v, 0.45, 0.3, 0.55, 0.38), 3)
        put(_box(u, v, 0, 0.38, 1, 1), 3); put(_box(u, v, 0.05, 0.43, 0.95, 0.95), 1)
    elif shape == "lamp":
        put(_box(u, v, 0.46, 0, 0.54, 0.75), 2); put(_box(u, v, 0.25, 0, 0.75, 0.04), 2)
        w = 0.2 + 0.25 * (1 - (v - 0.72) / 0.28)
        put((v >= 0.72) & (np.abs(u - 0.5) < w), 1)
    elif shape == "shelf":
        put(_box(u, v, 0, 0, 1, 1), 1); put(_box(u, v, 0.06, 0.04, 0.94, 0.96), 3)
        for k in range(4):
            lo = 0.04 + k * 0.24
            books = _box(u, v, 0.1, lo + 0.03, 0.9, lo + 0.19) & ((np.floor(u * 14) + k) % 3 != 0)
            put(books, 2)
            put(_box(u, v, 0.06, lo + 0.2, 0.94, lo + 0.24), 1)
    elif shape == "plant":
        put((v < 0.35) & (np.abs(u - 0.5) < 0.15 + 0.15 * v), 2); put(_ellipse(u, v, 0.5, 0.66, 0.45, 0.33), 1)
        put(_ellipse(u, v, 0.35, 0.72, 0.08, 0.08) | _ellipse(u, v, 0.62, 0.58, 0.07, 0.07), 3)
    elif shape == "piano":
        put(_box(u, v, 0, 0.1, 1, 1), 1); put(_box(u, v, 0.02, 0.52, 0.98, 0.62), 2)
        put(_box(u, v, 0.02, 0.52, 0.98, 0.62) & (np.floor(u * 30) % 2 == 0) & (v > 0.57), 3)
        put(_box(u, v, 0.05, 0, 0.12, 0.1) | _box(u, v, 0.88, 0, 0.95, 0.1), 1)
    elif shape == "toilet":
        put(_box(u, v, 0.05, 0.5, 0.45, 0.98), 1); put(_ellipse(u, v, 0.6, 0.42, 0.38, 0.14), 1)
        put(_box(u, v, 0.4, 0, 0.7, 0.4), 1); put(_box(u, v, 0.22, 0.52, 0.98, 0.57), 2); put(_box(u, v, 0.1, 0.85, 0.4, 0.9), 2)
    elif shape == "tub":
        put(_box(u, v, 0, 0.08, 1, 0.85) | _ellipse(u, v, 0.5, 0.4, 0.5, 0.45), 1)
        put(_box(u, v, 0.06, 0.7, 0.94, 0.82), 2); put(_box(u, v, 0.05, 0, 0.12, 0.1) | _box(u, v, 0.88, 0, 0.95, 0.1), 3)
    elif shape == "basin":
        put(_box(u, v, 0.38, 0, 0.62, 0.7), 1); put(_ellipse(u, v, 0.5, 0.78, 0.5, 0.12), 1)
        put(_box(u, v, 0.45, 0.86, 0.55, 1), 2)
    elif shape == "rack":
        put(_box(u, v, 0.05, 0, 0.12, 1) | _box(u, v, 0.88, 0, 0.95, 1), 3)
        put(_box(u, v, 0.05, 0.9, 0.95, 0.95), 1); put(_box(u, v, 0.15, 0.35, 0.85, 0.9), 2)
    elif shape == "cylinder":
        put(_box(u, v, 0.1, 0, 0.9, 0.9) | _ellipse(u, v, 0.5, 0.9, 0.4, 0.08), 1)
        put(_ellipse(u, v, 0.5, 0.9, 0.4, 0.08), 2); put(_box(u, v, 0.1, 0, 0.22, 0.9), 3)
    elif shape == "ball":
        put(_ellipse(u, v, 0.5, 0.5, 0.5, 0.5), 1); put(_ellipse(u, v, 0.5, 0.5, 0.5, 0.5) & (np.abs(u - 0.5) < 0.05), 2)
    elif shape == "bear":
        put(_ellipse(u, v, 0.5, 0.3, 0.4, 0.3), 1); put(_ellipse(u, v, 0.5, 0.72, 0.3, 0.22), 1)
        put(_ellipse(u, v, 0.25, 0.92, 0.1, 0.08) | _ellipse(u, v, 0.75, 0.92, 0.1, 0.08), 1)
        put(_ellipse(u, v, 0.5, 0.66, 0.12, 0.08) | _ellipse(u, v, 0.5, 0.3, 0.2, 0.16), 2)
    elif shape == "globe":
        put(_box(u, v, 0.3, 0, 0.7, 0.05) | _box(u, v, 0.46, 0.05, 0.54, 0.3), 3)
        put(_ellipse(u, v, 0.5, 0.62, 0.45, 0.33), 1)
        put(_ellipse(u, v, 0.35, 0.7, 0.12, 0.1) | _ellipse(u, v, 0.62, 0.52, 0.14, 0.09), 2)
    elif shape == "coat_stand":
        put(_box(u, v, 0.46, 0, 0.54, 1), 3); put(_box(u, v, 0.2, 0, 0.8, 0.04), 3)
        put(_ellipse(u, v, 0.3, 0.7, 0.18, 0.22), 2); put(_ellipse(u, v, 0.72, 0.75, 0.15, 0.18), 1)
    elif shape == "bench":
        put(_box(u, v, 0, 0.72, 1, 0.9), 1); put(_box(u, v, 0.05, 0, 0.13, 0.72) | _box(u, v, 0.87, 0, 0.95, 0.72), 2)
    elif shape == "shoe_rack":
        put(_box(u, v, 0, 0, 1, 1), 3); put(_box(u, v, 0.04, 0.05, 0.96, 0.95), 0)
        put(_box(u, v, 0, 0.45, 1, 0.52), 3)
        for k in (0.2, 0.5, 0.8):
            put(_ellipse(u, v, k, 0.14, 0.1, 0.09), 2); put(_ellipse(u, v, k, 0.62, 0.1, 0.09), 1)
    elif shape == "washer":
        put(_box(u, v, 0, 0, 1, 1), 1); put(_ellipse(u, v, 0.5, 0.45, 0.33, 0.33), 3)
        put(_ellipse(u, v, 0.5, 0.45, 0.25, 0.25), 2); put(_box(u, v, 0, 0.85, 1, 0.88), 3)
    elif shape == "guitar":
        put(_ellipse(u, v, 0.5, 0.22, 0.45, 0.22) | _ellipse(u, v, 0.5, 0.45, 0.33, 0.16), 1)
        put(_box(u, v, 0.44, 0.5, 0.56, 1), 2); put(_ellipse(u, v, 0.5, 0.33, 0.12, 0.07), 2)
    elif shape == "fan":
        put(_box(u, v, 0.46, 0, 0.54, 0.6), 3); put(_box(u, v, 0.25, 0, 0.75, 0.05), 3)
        put(_ellipse(u, v, 0.5, 0.76, 0.45, 0.23), 1); put(_ellipse(u, v, 0.5, 0.76, 0.32, 0.16), 2)
    elif shape == "tank":
        put(_box(u, v, 0, 0, 1, 0.55), 1); put(_box(u, v, 0, 0.55, 1, 1), 3); put(_box(u, v, 0.04, 0.58, 0.96, 0.95), 2)
        put(_ellipse(u, v, 0.3, 0.75, 0.07, 0.04) | _ellipse(u, v, 0.7, 0.68, 0.07, 0.04), 1)
    elif shape == "basket":
        put((v < 0.9) & (np.abs(u - 0.5) < 0.36 + 0.12 * v), 1); put((v < 0.9) & (np.abs(u - 0.5) < 0.4) & (np.floor(v * 8) % 2 == 0), 2)
    elif shape == "vase":
        put(np.abs(u - 0.5) < 0.1 + 0.32 * np.sin(np.pi * np.clip(v, 0, 1) * 0.9), 1)
        put((np.abs(u - 0.5) < 0.4) & _box(u, v, 0, 0.4, 1, 0.5), 2)
        t[~(np.abs(u - 0.5) < 0.1 + 0.32 * np.sin(np.pi * np.clip(v, 0, 1) * 0.9))] = 0
    elif shape == "printer":
        put(_box(u, v, 0, 0, 1, 0.75), 1); put(_box(u, v, 0.15, 0.75, 0.85, 1), 2); put(_box(u, v, 0.1, 0.3, 0.9, 0.36), 3)
    else:
        raise ValueError(f"unknown sprite shape {shape!r}")
    return t


@lru_cache(maxsize=None)
def sprite_texture(shape: str) -> np.ndarray:
    """uint8 [32, 32] palette indices (row 0 is the top) for ``shape``."""
    n = TEXTURE_SIZE
    c = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(c, c[::-1])
    return _draw(shape, u, v)


@lru_cache(maxsize=None)
def sprite_atlas() -> tuple[np.ndarray, np.ndarray]:
    """(textures uint8 [K, 32, 32], palettes uint8 [K, 4, 3]) for every object type, by index."""
    tex = np.stack([sprite_texture(t.shape) for t in OBJECT_TYPES])
    pal = np.zeros((len(OBJECT_TYPES), 4, 3), dtype=np.uint8)
    for i, t in enumerate(OBJECT_TYPES):
        pal[i, 1], pal[i, 2] = t.colour, t.colour2
        pal[i, 3] = (np.asarray(t.colour) * 0.35).astype(np.uint8)
    return tex, pal
