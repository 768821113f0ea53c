"""What a decoding probe asks of a belief: per-step targets from ``meta.json`` and the rebuilt house.

Every target is defined once here, in `TARGETS` (docs/decode.md explains each). An episode's poses
``(x, z, heading)`` (metres, degrees; 0 = +z, 90 = +x) come from its ``meta.json``; targets that
need the house's geometry (what is in view, the free space around the agent, where the house
ends) rebuild it from the dataset's generator settings and the episode's ``house`` index, as
``embodied-aux evaluate`` does. Every target is per step; a step where a target is undefined
(the position 25 steps ago at step 3) is left out of that target's fit and score.

Frames: "egocentric" is the agent's current frame (right, forward), "start frame" the frame of
the episode's first pose. The agent has no compass: absolute world coordinates mean nothing to
it, so none of the targets uses them.

>>> sorted(t.name for t in TARGETS.values() if t.kind == "map")
['reachability', 'visited_map']
>>> np.round(ego(np.array([[0.0, 1.0]]), np.array([90.0])), 6) + 0.0  # a metre along +z, seen facing +x: on the left
array([[-1.,  0.]])
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.errors import DataError

__all__ = ["EpisodeTargets", "HouseGeometry", "MAP_CELL", "MAP_SIZE", "PAST_OFFSETS", "REACH_STEPS", "TARGETS", "Target",
           "TargetKind", "ego", "episode_targets", "house_geometry", "targets_for"]

TargetKind = Literal["regression", "classification", "map"]
#: offsets k of "the position k steps ago" (Wijmans et al. 2023 decode such past positions)
PAST_OFFSETS: tuple[int, ...] = (1, 5, 10, 25)
#: the visited map: MAP_SIZE x MAP_SIZE egocentric cells of MAP_CELL metres, the agent in the centre cell
MAP_SIZE = 9
MAP_CELL = 0.5
#: reachability: a direction is open when this many ``move_ahead`` steps along it are unblocked (~1 m)
REACH_STEPS = 4
#: the 12 directions of reachability, clockwise from the heading, 30 degrees apart (the simulator's headings)
DIRECTIONS = 12


@dataclass(frozen=True)
class Target:
    """One decoding target.

    Args:
        name: the name in tables, files and docs/decode.md.
        kind: ``regression`` (R² and an error in ``unit``), ``classification`` (balanced accuracy) or
            ``map`` (binary cells: IoU and balanced accuracy over the cells inside the house).
        tasks: the probe tasks whose episodes define it.
        unit: what the error of a regression target is measured in (``m``, ``deg``, ``steps``, ``rooms``).
        error: how that error is computed: ``euclidean`` (a 2-d position), ``angle`` (a direction
            as (sin, cos)), ``absolute`` (a scalar).
        needs_house: computed from the rebuilt house (needs the dataset's generator settings).
        classes: number of classes of a classification target.
        doc: one line on what it is.
    """

    name: str
    kind: TargetKind
    tasks: tuple[str, ...]
    unit: str = ""
    error: Literal["euclidean", "angle", "absolute", ""] = ""
    needs_house: bool = False
    classes: int = 0
    doc: str = ""


def _room_types() -> int:
    from embodied_aux.sim.world import ROOM_TYPES

    return len(ROOM_TYPES)


_BOTH = tuple(PROBE_TASKS)
TARGETS: dict[str, Target] = {t.name: t for t in [
    Target("position", "regression", _BOTH, "m", "euclidean", doc="position relative to the start, in the start's frame"),
    Target("heading", "regression", _BOTH, "deg", "angle", doc="heading relative to the start's, as (sin, cos)"),
    *[Target(f"past_position_{k}", "regression", _BOTH, "m", "euclidean",
             doc=f"the position {k} step{'s' if k > 1 else ''} ago, in the current frame") for k in PAST_OFFSETS],
    Target("steps", "regression", _BOTH, "steps", "absolute", doc="steps since the start"),
    Target("room_type", "classification", _BOTH, classes=_room_types(), doc="type of the current room"),
    Target("rooms_seen", "regression", _BOTH, "rooms", "absolute", doc="distinct rooms the path has been in so far"),
    Target("target_distance", "regression", ("objectnav",), "m", "absolute", doc="distance to the nearest goal-type instance"),
    Target("target_bearing", "regression", ("objectnav",), "deg", "angle",
           doc="direction of the nearest goal-type instance relative to the heading, as (sin, cos)"),
    Target("target_in_view", "classification", ("objectnav",), needs_house=True, classes=2,
           doc="a goal-type instance is in view (centre in the field of view, no wall between)"),
    Target("a_distance", "regression", ("leave_and_return",), "m", "absolute", doc="distance to A, where the episode started"),
    Target("a_bearing", "regression", ("leave_and_return",), "deg", "angle", doc="direction of A relative to the heading, as (sin, cos)"),
    Target("visited_map", "map", _BOTH, needs_house=True,
           doc=f"which of {MAP_SIZE}x{MAP_SIZE} egocentric {MAP_CELL} m cells the path has crossed"),
    Target("reachability", "map", _BOTH, needs_house=True,
           doc=f"for each of {DIRECTIONS} directions, whether {REACH_STEPS} steps along it are unblocked"),
]}


def targets_for(task: str, have_house: bool = True) -> list[Target]:
    """The targets defined on ``task``'s episodes (without those that need the house when it cannot be rebuilt)."""
    return [t for t in TARGETS.values() if task in t.tasks and (have_house or not t.needs_house)]


def ego(offsets: np.ndarray, heading_deg: np.ndarray) -> np.ndarray:
    """World offsets ``[..., 2]`` (x, z) in the frame of ``heading_deg`` ``[...]``: (right, forward)."""
    h = np.radians(heading_deg)
    dx, dz = offsets[..., 0], offsets[..., 1]
    return np.stack([dx * np.cos(h) - dz * np.sin(h), dx * np.sin(h) + dz * np.cos(h)], axis=-1)


def _direction(angle_deg: np.ndarray) -> np.ndarray:
    a = np.radians(angle_deg)
    return np.stack([np.sin(a), np.cos(a)], axis=-1)


def _bearing(frm: np.ndarray, heading_deg: np.ndarray, to: np.ndarray) -> np.ndarray:
    """Angle (deg) of ``to`` seen from ``frm`` relative to the heading: 0 ahead, 90 to the right."""
    d = to - frm
    return np.degrees(np.arctan2(d[..., 0], d[..., 1])) - heading_deg


@dataclass
class HouseGeometry:
    """What the house-level targets need of a rebuilt house: its walls, objects and free lattice."""

    house: Any  # embodied_aux.sim.world.House
    free: np.ndarray  # bool [LX, LZ], the navigator's free lattice

    @property
    def size(self) -> tuple[float, float]:
        return self.house.size_m


def house_geometry(seed: int, index: int, room_types: Sequence[int] | None = None) -> HouseGeometry:
    """House ``index`` of the dataset with generator ``seed``, as `build_world` makes it.

    `build_world` regenerates a house whose room centres are unreachable (rarely) and needs a full
    navigator to tell; that costs ~10x the house itself. The first draw is taken when it matches the
    room types the episode recorded, else `build_world` decides.
    """
    from embodied_aux.sim.nav import free_lattice
    from embodied_aux.sim.world import generate_house

    house = generate_house(seed, index)
    if room_types is None or [int(r.type) for r in house.rooms] != [int(t) for t in room_types]:
        from embodied_aux.sim.experts import build_world

        house, nav = build_world(seed, index)
        return HouseGeometry(house, nav.free)
    return HouseGeometry(house, free_lattice(house))


@dataclass
class EpisodeTargets:
    """One episode's targets: ``values[name]`` float [T, d] (class index for classification) and
    ``valid[name]`` bool [T] (map targets: bool [T, cells], the cells that are scored)."""

    values: dict[str, np.ndarray]
    valid: dict[str, np.ndarray]


def _poses(meta: Mapping[str, Any], where: str, length: int) -> np.ndarray:
    poses = meta.get("poses")
    try:
        p = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError):
        p = np.zeros((0,))
    if p.ndim != 2 or p.shape != (length, 3):
        raise DataError(f"{where}: meta.json 'poses' must be [T, 3] (x, z, heading) with T = {length}; decoding needs a "
                        f"dataset made by 'embodied-aux make-data' (got {np.shape(poses) if poses is not None else 'none'})")
    return p


def _visited_map(xz: np.ndarray, heading: np.ndarray, geometry: HouseGeometry | None) -> tuple[np.ndarray, np.ndarray]:
    """[T, M*M] visited cells of the egocentric map at each step, and the cells scored (inside the house,
    not the agent's own cell, which is always visited)."""
    t = len(xz)
    m = MAP_SIZE
    half = m * MAP_CELL / 2
    rel = ego(xz[None, :, :] - xz[:, None, :], heading[:, None])  # [t, s, 2]: pose s in the frame of step t
    col = np.floor((rel[..., 0] + half) / MAP_CELL).astype(np.int64)  # right
    row = np.floor((half - rel[..., 1]) / MAP_CELL).astype(np.int64)  # forward is up
    past = np.tril(np.ones((t, t), dtype=bool))  # s <= t
    inside = past & (col >= 0) & (col < m) & (row >= 0) & (row < m)
    visited = np.zeros((t, m * m), dtype=bool)
    ti, si = np.nonzero(inside)
    visited[ti, row[ti, si] * m + col[ti, si]] = True
    # cell centres in world coordinates, per step
    centres = (np.arange(m) + 0.5) * MAP_CELL - half
    right, forward = np.meshgrid(centres, -centres)  # [row, col]
    h = np.radians(heading)[:, None]
    r, f = right.ravel()[None, :], forward.ravel()[None, :]
    wx = xz[:, 0:1] + r * np.cos(h) + f * np.sin(h)
    wz = xz[:, 1:2] - r * np.sin(h) + f * np.cos(h)
    scored = np.ones((t, m * m), dtype=bool)
    if geometry is not None:
        sx, sz = geometry.size
        scored &= (wx >= 0) & (wx <= sx) & (wz >= 0) & (wz <= sz)
    scored[:, (m // 2) * m + m // 2] = False
    return visited, scored


def _reachability(xz: np.ndarray, heading: np.ndarray, geometry: HouseGeometry) -> np.ndarray:
    """[T, 12]: direction k (30k degrees clockwise from the heading) is open when `REACH_STEPS`
    ``move_ahead`` steps along it land on free lattice points (the simulator's own dynamics)."""
    from embodied_aux.sim.nav import DISPLACEMENT, HEADINGS, LATTICE

    free = geometry.free
    lx, lz = free.shape
    ix = np.rint(xz[:, 0] / LATTICE).astype(np.int64)
    iz = np.rint(xz[:, 1] / LATTICE).astype(np.int64)
    h = np.rint(heading / 30.0).astype(np.int64) % HEADINGS
    dirs = (h[:, None] + np.arange(DIRECTIONS)[None, :]) % HEADINGS  # [T, 12]
    open_ = np.ones(dirs.shape, dtype=bool)
    for step in range(1, REACH_STEPS + 1):
        px = ix[:, None] + step * DISPLACEMENT[dirs, 0]
        pz = iz[:, None] + step * DISPLACEMENT[dirs, 1]
        ok = (px >= 0) & (px < lx) & (pz >= 0) & (pz < lz)
        open_ &= ok & free[np.clip(px, 0, lx - 1), np.clip(pz, 0, lz - 1)]
    return open_


def _in_view(xz: np.ndarray, heading: np.ndarray, geometry: HouseGeometry, goal_object: int) -> np.ndarray:
    from embodied_aux.sim.experts import object_visible

    seen = np.zeros(len(xz), dtype=bool)
    for k, o in enumerate(geometry.house.objects):
        if o.type == goal_object:
            seen |= object_visible(geometry.house, xz[:, 0], xz[:, 1], heading, k)
    return seen


def episode_targets(meta: Mapping[str, Any], length: int, geometry: HouseGeometry | None = None,
                    targets: Sequence[Target] | None = None, where: str = "episode") -> EpisodeTargets:
    """Every target of `targets` (default: those of the episode's task) at each of its ``length`` steps.

    Args:
        meta: the episode's ``meta.json``.
        length: T.
        geometry: its rebuilt house (`house_geometry`); None leaves out the targets that need it.
        targets: which targets.
        where: names the episode in errors (``shard/key``).
    """
    task = str(meta.get("task"))
    chosen = list(targets) if targets is not None else targets_for(task, geometry is not None)
    p = _poses(meta, where, length)
    xz, heading = p[:, :2], p[:, 2]
    steps = np.arange(length)
    all_steps = np.ones(length, dtype=bool)
    values: dict[str, np.ndarray] = {}
    valid: dict[str, np.ndarray] = {}
    for t in chosen:
        name = t.name
        if t.needs_house and geometry is None:
            raise ValueError(f"target {name!r} needs the rebuilt house")
        if name == "position":
            values[name], valid[name] = ego(xz - xz[0], np.full(length, heading[0])), all_steps
        elif name == "heading":
            values[name], valid[name] = _direction(heading - heading[0]), all_steps
        elif name.startswith("past_position_"):
            k = int(name.rsplit("_", 1)[1])
            v = np.zeros((length, 2))
            if length > k:
                v[k:] = ego(xz[:-k] - xz[k:], heading[k:])
            values[name], valid[name] = v, steps >= k
        elif name == "steps":
            values[name], valid[name] = steps[:, None].astype(np.float64), all_steps
        elif name in ("room_type", "rooms_seen"):
            rooms = np.asarray(meta.get("rooms", []), dtype=np.int64)
            types = np.asarray(meta.get("house_room_types", []), dtype=np.int64)
            if rooms.shape != (length,) or (name == "room_type" and types.size == 0):
                raise DataError(f"{where}: meta.json needs 'rooms' [T] and 'house_room_types' for {name}")
            if name == "room_type":
                known = (rooms >= 0) & (rooms < types.size)
                values[name] = np.where(known, types[np.clip(rooms, 0, max(types.size - 1, 0))], 0)[:, None].astype(np.float64)
                valid[name] = known
            else:
                seen = np.array([len({int(r) for r in rooms[: i + 1] if r >= 0}) for i in range(length)], dtype=np.float64)
                values[name], valid[name] = seen[:, None], all_steps
        elif name in ("target_distance", "target_bearing"):
            pts = np.asarray(meta.get("target_positions") or [], dtype=np.float64).reshape(-1, 2)
            if not len(pts):
                raise DataError(f"{where}: meta.json has no 'target_positions' (an objectnav episode)")
            d = np.linalg.norm(xz[:, None, :] - pts[None, :, :], axis=-1)
            nearest = pts[np.argmin(d, axis=1)]
            values[name] = (d.min(axis=1)[:, None] if name == "target_distance"
                            else _direction(_bearing(xz, heading, nearest)))
            valid[name] = all_steps
        elif name == "target_in_view":
            assert geometry is not None
            values[name] = _in_view(xz, heading, geometry, int(meta.get("goal_object", -1)))[:, None].astype(np.float64)
            valid[name] = all_steps
        elif name in ("a_distance", "a_bearing"):
            a = np.asarray(meta.get("a_position") or [], dtype=np.float64)
            if a.shape != (2,):
                raise DataError(f"{where}: meta.json has no 'a_position' [x, z] (a leave_and_return episode)")
            values[name] = (np.linalg.norm(xz - a, axis=1)[:, None] if name == "a_distance"
                            else _direction(_bearing(xz, heading, np.broadcast_to(a, xz.shape))))
            valid[name] = all_steps
        elif name == "visited_map":
            values[name], valid[name] = _visited_map(xz, heading, geometry)
            values[name] = values[name].astype(np.float64)
        elif name == "reachability":
            assert geometry is not None
            values[name] = _reachability(xz, heading, geometry).astype(np.float64)
            valid[name] = np.ones((length, DIRECTIONS), dtype=bool)
        else:  # a name in TARGETS without a definition here is a bug
            raise KeyError(f"no definition for target {name!r}")
    return EpisodeTargets(values, valid)
