"""The embedded default world: procedural houses, a numpy ray-casting renderer, expert planners.

Public face: :func:`generate_house` / :func:`build_world` (houses), :class:`Navigator` (dynamics
and shortest paths), :class:`Renderer` (first-person RGB), :class:`HouseTasks` (expert episodes),
:func:`make_dataset` (shards). See ``docs/sim.md``.
"""
from __future__ import annotations

from embodied_aux.sim.experts import Episode, HouseTasks, build_world
from embodied_aux.sim.nav import Navigator
from embodied_aux.sim.render import Renderer
from embodied_aux.sim.world import OBJECT_TYPES, ROOM_TYPES, House, generate_house

__all__ = ["Episode", "HouseTasks", "build_world", "Navigator", "Renderer", "OBJECT_TYPES", "ROOM_TYPES", "House", "generate_house"]
