"""The embedded default world: procedural houses, a numpy ray-casting renderer, expert planners.

Public face: :func:`generate_house` / :func:`build_world` (houses), :class:`Navigator` (dynamics
and shortest paths), :class:`Renderer` (first-person RGB), :class:`HouseTasks` (expert episodes),
:func:`make_dataset` (shards). See ``docs/sim.md``.
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {"Episode": "embodied_aux.sim.experts", "HouseTasks": "embodied_aux.sim.experts", "build_world": "embodied_aux.sim.experts",
            "Navigator": "embodied_aux.sim.nav", "Renderer": "embodied_aux.sim.render", "OBJECT_TYPES": "embodied_aux.sim.world",
            "ROOM_TYPES": "embodied_aux.sim.world", "House": "embodied_aux.sim.world", "generate_house": "embodied_aux.sim.world"}
__all__ = ["Episode", "HouseTasks", "build_world", "Navigator", "Renderer", "OBJECT_TYPES", "ROOM_TYPES", "House", "generate_house"]


def __getattr__(name: str) -> Any:
    """The public names, imported when first used (a command's parser imports none of them)."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'embodied_aux.sim' has no attribute {name!r}")
