"""Procedural ProcTHOR-like houses: rooms from recursive splits, doorways, typed materials, objects.

A house is a pure function of ``(seed, index)``: every random draw comes from
``numpy.random.default_rng([seed, index, ...])``, so the same seed gives the same house on any
machine. Geometry lives on a grid of 0.25 m cells (a cell is wall or floor); walls are one cell
thick and 2.5 m high; doorways are 1 m gaps in the wall between two rooms.

>>> house = generate_house(seed=0, index=3)
>>> 2 <= len(house.rooms) <= 8 and len(house.objects) > 0
True
>>> generate_house(0, 3).wall.tobytes() == house.wall.tobytes()
True
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CELL", "WALL_HEIGHT", "CAMERA_HEIGHT", "ROOM_TYPES", "OBJECT_TYPES", "ObjectType", "Room",
    "PlacedObject", "House", "generate_house", "object_type_names",
]

CELL = 0.25  #: wall-grid cell size in metres
WALL_HEIGHT = 2.5
CAMERA_HEIGHT = 1.2  #: eye height; with the look-down shear of the renderer the floor 1 m ahead is in view
DOOR_CELLS = 4  #: doorway width: 1.0 m
MIN_ROOM_CELLS = 10  #: smallest interior side: 2.5 m
CENTRE_CLEAR = 0.55  #: no object footprint within this distance of a room centre (explore must reach it)
DOOR_CLEAR = 0.8  #: nor this close to a doorway

ROOM_TYPES: tuple[str, ...] = (
    "living_room", "kitchen", "bedroom", "bathroom", "office", "hallway", "dining_room", "kids_room",
)

#: room type -> (floor RGB, floor patterns to choose from, wall RGB, wall patterns)
#: floor patterns: 0 plain, 1 checker tiles, 2 planks, 3 small tiles with grout
#: wall patterns: 0 plain, 1 vertical stripes, 2 wainscot, 3 bricks, 4 wallpaper squares
_ROOM_STYLE: dict[str, tuple[tuple[int, int, int], tuple[int, ...], tuple[int, int, int], tuple[int, ...]]] = {
    "living_room": ((150, 105, 70), (2, 0), (210, 190, 150), (0, 2, 4)),
    "kitchen": ((200, 200, 190), (1, 3), (235, 225, 200), (3, 0)),
    "bedroom": ((120, 90, 120), (0, 2), (170, 180, 220), (1, 4, 0)),
    "bathroom": ((180, 220, 230), (3, 1), (230, 240, 240), (3, 0)),
    "office": ((90, 100, 110), (0, 2), (190, 200, 180), (0, 2)),
    "hallway": ((170, 150, 120), (1, 2), (200, 170, 140), (2, 1)),
    "dining_room": ((130, 80, 50), (2,), (220, 200, 170), (2, 4)),
    "kids_room": ((110, 170, 110), (0, 1), (240, 210, 120), (1, 4)),
}


@dataclass(frozen=True)
class ObjectType:
    """One object category: sprite shape, two colours, footprint and height (metres), room priors."""

    name: str
    shape: str
    colour: tuple[int, int, int]
    colour2: tuple[int, int, int]
    width: float  # footprint along the wall it stands against
    depth: float
    height: float
    rooms: tuple[str, ...]  # room types it usually appears in ("any" = anywhere, rarely)


_T = ObjectType
OBJECT_TYPES: tuple[ObjectType, ...] = (
    _T("bed", "bed", (60, 90, 170), (240, 240, 235), 1.4, 1.9, 0.6, ("bedroom", "kids_room")),
    _T("nightstand", "drawers", (140, 95, 55), (220, 200, 150), 0.5, 0.45, 0.55, ("bedroom",)),
    _T("wardrobe", "cabinet", (120, 75, 40), (200, 170, 120), 1.2, 0.6, 2.0, ("bedroom", "kids_room")),
    _T("dresser", "drawers", (200, 170, 130), (90, 60, 40), 1.0, 0.5, 0.9, ("bedroom",)),
    _T("teddy_bear", "bear", (170, 120, 70), (235, 210, 170), 0.35, 0.35, 0.45, ("kids_room", "bedroom")),
    _T("toilet", "toilet", (245, 245, 245), (170, 170, 180), 0.45, 0.65, 0.8, ("bathroom",)),
    _T("bathtub", "tub", (250, 250, 250), (140, 190, 230), 0.8, 1.7, 0.6, ("bathroom",)),
    _T("washbasin", "basin", (235, 235, 240), (120, 120, 130), 0.55, 0.45, 0.9, ("bathroom",)),
    _T("towel_rack", "rack", (190, 190, 200), (230, 90, 90), 0.6, 0.3, 1.1, ("bathroom",)),
    _T("fridge", "cabinet", (225, 230, 235), (90, 90, 100), 0.8, 0.7, 1.8, ("kitchen",)),
    _T("stove", "stove", (60, 60, 65), (200, 200, 200), 0.7, 0.6, 0.9, ("kitchen",)),
    _T("kitchen_counter", "counter", (110, 140, 110), (230, 225, 215), 1.4, 0.6, 0.9, ("kitchen",)),
    _T("dining_table", "table", (160, 110, 60), (100, 65, 35), 1.4, 0.9, 0.75, ("dining_room", "kitchen")),
    _T("chair", "chair", (180, 130, 70), (120, 80, 40), 0.45, 0.45, 0.95, ("dining_room", "kitchen", "office")),
    _T("trash_can", "cylinder", (80, 120, 80), (50, 70, 50), 0.35, 0.35, 0.6, ("kitchen", "office", "bathroom")),
    _T("sofa", "sofa", (150, 50, 50), (200, 90, 80), 2.0, 0.9, 0.85, ("living_room",)),
    _T("armchair", "armchair", (60, 130, 120), (100, 180, 160), 0.9, 0.9, 0.9, ("living_room", "office")),
    _T("coffee_table", "low_table", (90, 60, 35), (150, 110, 70), 1.0, 0.6, 0.45, ("living_room",)),
    _T("television", "tv", (30, 30, 35), (100, 110, 130), 1.2, 0.45, 1.2, ("living_room", "bedroom")),
    _T("floor_lamp", "lamp", (250, 230, 150), (60, 60, 60), 0.4, 0.4, 1.7, ("living_room", "bedroom", "office")),
    _T("bookshelf", "shelf", (130, 90, 50), (200, 60, 60), 1.0, 0.35, 1.9, ("living_room", "office")),
    _T("house_plant", "plant", (50, 150, 60), (170, 90, 50), 0.5, 0.5, 1.0, ("any", "living_room", "hallway")),
    _T("piano", "piano", (20, 20, 25), (245, 245, 245), 1.5, 0.6, 1.3, ("living_room",)),
    _T("desk", "desk", (170, 140, 100), (90, 70, 50), 1.3, 0.7, 0.75, ("office", "kids_room")),
    _T("office_chair", "office_chair", (40, 40, 90), (40, 40, 40), 0.55, 0.55, 1.05, ("office",)),
    _T("filing_cabinet", "drawers", (130, 135, 140), (60, 60, 65), 0.5, 0.6, 1.3, ("office",)),
    _T("printer", "printer", (215, 215, 210), (70, 70, 70), 0.5, 0.45, 0.4, ("office",)),
    _T("globe", "globe", (60, 110, 200), (90, 170, 80), 0.4, 0.4, 1.0, ("office", "kids_room")),
    _T("shoe_rack", "shoe_rack", (100, 70, 45), (200, 60, 40), 0.9, 0.35, 0.5, ("hallway",)),
    _T("coat_stand", "coat_stand", (90, 60, 35), (60, 80, 150), 0.5, 0.5, 1.8, ("hallway",)),
    _T("bench", "bench", (150, 120, 80), (80, 60, 40), 1.2, 0.4, 0.45, ("hallway",)),
    _T("umbrella_stand", "cylinder", (40, 60, 140), (220, 200, 60), 0.3, 0.3, 0.65, ("hallway",)),
    _T("washing_machine", "washer", (240, 240, 240), (60, 80, 110), 0.6, 0.6, 0.85, ("bathroom", "kitchen")),
    _T("cardboard_box", "box", (190, 150, 100), (150, 110, 70), 0.5, 0.5, 0.45, ("any",)),
    _T("basketball", "ball", (230, 120, 30), (40, 30, 20), 0.3, 0.3, 0.3, ("kids_room", "hallway")),
    _T("guitar", "guitar", (190, 110, 40), (40, 30, 20), 0.4, 0.3, 1.0, ("bedroom", "living_room")),
    _T("fan", "fan", (220, 220, 230), (120, 160, 200), 0.45, 0.45, 1.2, ("bedroom", "office")),
    _T("aquarium", "tank", (40, 40, 50), (70, 150, 220), 1.0, 0.4, 1.1, ("living_room",)),
    _T("laundry_basket", "basket", (200, 180, 130), (130, 110, 70), 0.5, 0.4, 0.5, ("bathroom", "bedroom")),
    _T("vase", "vase", (40, 110, 170), (240, 230, 200), 0.3, 0.3, 0.6, ("dining_room", "living_room")),
    _T("toy_chest", "box", (220, 60, 60), (250, 210, 60), 0.8, 0.5, 0.55, ("kids_room",)),
    _T("sideboard", "counter", (100, 70, 50), (170, 130, 90), 1.5, 0.5, 0.85, ("dining_room",)),
)
del _T

#: Objects every room of a type gets first (semantic anchors for ObjectNav).
_SIGNATURE: dict[str, tuple[str, ...]] = {
    "bedroom": ("bed",), "bathroom": ("toilet",), "kitchen": ("fridge", "stove"), "living_room": ("sofa",),
    "office": ("desk",), "dining_room": ("dining_table",), "kids_room": ("toy_chest",), "hallway": (),
}
_TYPE_INDEX = {t.name: i for i, t in enumerate(OBJECT_TYPES)}


def object_type_names() -> list[str]:
    """Names of the object types; the index is ``goal_object`` in episode metadata."""
    return [t.name for t in OBJECT_TYPES]


@dataclass
class Room:
    """A rectangular room; ``rect`` is (x0, z0, x1, z1) in cells including its bounding walls."""

    index: int
    type: int  # index into ROOM_TYPES
    rect: tuple[int, int, int, int]
    centre: tuple[float, float]  # metres; snapped to the pose lattice by the navigator
    floor_colour: tuple[int, int, int]
    floor_pattern: int
    wall_colour: tuple[int, int, int]
    wall_pattern: int
    ceiling_colour: tuple[int, int, int]

    @property
    def area(self) -> float:
        x0, z0, x1, z1 = self.rect
        return (x1 - x0 - 1) * (z1 - z0 - 1) * CELL * CELL


@dataclass
class PlacedObject:
    """An object instance: axis-aligned footprint centred at (x, z) of size (w along x, d along z)."""

    type: int
    x: float
    z: float
    w: float
    d: float
    height: float
    room: int


@dataclass
class House:
    """Grid geometry (``wall``, ``room_of_cell``, ``door`` indexed [x, z]) plus rooms and objects."""

    seed: int
    index: int
    wall: np.ndarray  # bool [nx, nz]
    room_of_cell: np.ndarray  # int16 [nx, nz]; -1 on walls; doorway cells belong to one adjacent room
    door: np.ndarray  # bool [nx, nz]
    rooms: list[Room]
    objects: list[PlacedObject] = field(default_factory=list)
    doors: list[tuple[int, int, int, int]] = field(default_factory=list)  # (room a, room b, cell x, cell z) of door middle

    @property
    def size_m(self) -> tuple[float, float]:
        return self.wall.shape[0] * CELL, self.wall.shape[1] * CELL


def _split_rects(rng: np.random.Generator, n_rooms: int, nx: int, nz: int) -> list[tuple[int, int, int, int]]:
    rects = [(0, 0, nx - 1, nz - 1)]
    for _ in range(200):
        if len(rects) == n_rooms:
            break
        areas = np.array([(r[2] - r[0]) * (r[3] - r[1]) for r in rects], dtype=float)
        i = int(rng.choice(len(rects), p=areas / areas.sum()))
        x0, z0, x1, z1 = rects[i]
        along_x = (x1 - x0) > (z1 - z0) if abs((x1 - x0) - (z1 - z0)) > 2 else bool(rng.integers(2))
        lo, hi = (x0, x1) if along_x else (z0, z1)
        if hi - lo < 2 * (MIN_ROOM_CELLS + 1):
            along_x = not along_x
            lo, hi = (x0, x1) if along_x else (z0, z1)
            if hi - lo < 2 * (MIN_ROOM_CELLS + 1):
                continue
        k = int(rng.integers(lo + MIN_ROOM_CELLS + 1, hi - MIN_ROOM_CELLS))
        k = int(np.clip(round(lo + (hi - lo) * rng.uniform(0.3, 0.7)), lo + MIN_ROOM_CELLS + 1, hi - MIN_ROOM_CELLS - 1)) if rng.random() < 0.8 else k
        rects[i:i + 1] = [(x0, z0, k, z1), (k, z0, x1, z1)] if along_x else [(x0, z0, x1, k), (x0, k, x1, z1)]
    return rects


def _assign_room_types(rng: np.random.Generator, rects: list[tuple[int, int, int, int]]) -> list[int]:
    n = len(rects)
    dims = [(r[2] - r[0] - 1, r[3] - r[1] - 1) for r in rects]
    order = sorted(range(n), key=lambda i: -dims[i][0] * dims[i][1])
    types: list[str | None] = [None] * n
    types[order[0]] = "living_room"
    for i in order[1:]:
        w, d = dims[i]
        if min(w, d) <= 11 and max(w, d) >= 2.2 * min(w, d) and "hallway" not in types:
            types[i] = "hallway"
    rest = [i for i in order if types[i] is None]
    wanted = ["kitchen", "bedroom", "bathroom"]
    if rest and n >= 3:
        types[rest[-1]] = "bathroom"  # the smallest room
        wanted.remove("bathroom")
        rest = rest[:-1]
    extra = ["bedroom", "office", "dining_room", "kids_room", "bathroom", "bedroom"]
    for i in rest:
        types[i] = wanted.pop(0) if wanted else extra[int(rng.integers(len(extra)))]
    return [ROOM_TYPES.index(t) for t in types]  # type: ignore[arg-type]


def _jitter(rng: np.random.Generator, colour: tuple[int, int, int], amount: int = 25) -> tuple[int, int, int]:
    c = np.clip(np.asarray(colour) + rng.integers(-amount, amount + 1, size=3), 20, 250)
    return (int(c[0]), int(c[1]), int(c[2]))


def _rect_distance(px: np.ndarray, pz: np.ndarray, x0: float, z0: float, x1: float, z1: float) -> np.ndarray:
    dx = np.maximum(np.maximum(x0 - px, 0.0), px - x1)
    dz = np.maximum(np.maximum(z0 - pz, 0.0), pz - z1)
    return np.hypot(dx, dz)


def _place_objects(rng: np.random.Generator, house: House) -> None:
    door_pts = np.array([((cx + 0.5) * CELL, (cz + 0.5) * CELL) for _, _, cx, cz in house.doors]).reshape(-1, 2)
    for room in house.rooms:
        rtype = ROOM_TYPES[room.type]
        x0, z0, x1, z1 = room.rect
        ix0, iz0, ix1, iz1 = (x0 + 1) * CELL, (z0 + 1) * CELL, x1 * CELL, z1 * CELL  # interior in metres
        n_target = int(np.clip(round(room.area / 3.5), 2, 7))
        pool = [i for i, t in enumerate(OBJECT_TYPES) if rtype in t.rooms]
        generic = [i for i, t in enumerate(OBJECT_TYPES) if "any" in t.rooms]
        chosen = [_TYPE_INDEX[s] for s in _SIGNATURE[rtype]]
        while len(chosen) < n_target:
            cands = pool if (rng.random() < 0.85 or not generic) else generic
            chosen.append(int(cands[int(rng.integers(len(cands)))]))
        placed: list[PlacedObject] = []
        n_sig = len(_SIGNATURE[rtype])
        for j, t in enumerate(chosen):
            ot = OBJECT_TYPES[t]
            for _attempt in range(400 if j < n_sig else 25):
                w, d = ot.width, ot.depth
                if rng.random() < 0.75:  # against a wall, facing into the room
                    side = int(rng.integers(4))
                    if rng.random() < 0.4:  # sometimes the other way round
                        w, d = d, w
                    if side in (1, 3):
                        w, d = d, w
                    if side == 0:
                        x, z = rng.uniform(ix0 + w / 2, ix1 - w / 2), iz0 + d / 2 + 0.02
                    elif side == 2:
                        x, z = rng.uniform(ix0 + w / 2, ix1 - w / 2), iz1 - d / 2 - 0.02
                    elif side == 1:
                        x, z = ix0 + w / 2 + 0.02, rng.uniform(iz0 + d / 2, iz1 - d / 2)
                    else:
                        x, z = ix1 - w / 2 - 0.02, rng.uniform(iz0 + d / 2, iz1 - d / 2)
                else:
                    if rng.random() < 0.5:
                        w, d = d, w
                    if ix1 - ix0 < w + 0.1 or iz1 - iz0 < d + 0.1:
                        continue
                    x, z = rng.uniform(ix0 + w / 2 + 0.05, ix1 - w / 2 - 0.05), rng.uniform(iz0 + d / 2 + 0.05, iz1 - d / 2 - 0.05)
                if not (ix0 <= x - w / 2 and x + w / 2 <= ix1 and iz0 <= z - d / 2 and z + d / 2 <= iz1):
                    continue
                box = (x - w / 2, z - d / 2, x + w / 2, z + d / 2)
                if _rect_distance(np.array(room.centre[0]), np.array(room.centre[1]), *box) < CENTRE_CLEAR:
                    continue
                if len(door_pts) and _rect_distance(door_pts[:, 0], door_pts[:, 1], *box).min() < DOOR_CLEAR:
                    continue
                if any(abs(x - o.x) < (w + o.w) / 2 + 0.5 and abs(z - o.z) < (d + o.d) / 2 + 0.5 for o in placed):
                    continue  # keep a 0.5 m gap so the agent (0.4 m wide) can pass between objects
                placed.append(PlacedObject(t, float(x), float(z), float(w), float(d), ot.height, room.index))
                break
        house.objects.extend(placed)


def generate_house(seed: int, index: int, attempt: int = 0) -> House:
    """The house ``index`` of the dataset with ``seed``; 2 to 8 rooms, all connected by doorways.

    ``attempt`` selects another draw for the same index (used when a layout is rejected).
    """
    rng = np.random.default_rng([int(seed), int(index), 0x40053, int(attempt)])
    n_rooms = int(rng.integers(2, 9))
    area_cells = n_rooms * rng.uniform(12.0, 20.0) / (CELL * CELL)
    aspect = rng.uniform(0.7, 1.45)
    nx = max(int(round(np.sqrt(area_cells * aspect))), 2 * MIN_ROOM_CELLS + 3)
    nz = max(int(round(area_cells / nx)), 2 * MIN_ROOM_CELLS + 3) if n_rooms > 2 else MIN_ROOM_CELLS + 5
    nx, nz = nx + 1, nz + 1
    rects = _split_rects(rng, n_rooms, nx, nz)
    wall = np.zeros((nx, nz), dtype=bool)
    room_of_cell = np.full((nx, nz), -1, dtype=np.int16)
    for i, (x0, z0, x1, z1) in enumerate(rects):
        wall[x0, z0:z1 + 1] = wall[x1, z0:z1 + 1] = True
        wall[x0:x1 + 1, z0] = wall[x0:x1 + 1, z1] = True
        room_of_cell[x0 + 1:x1, z0 + 1:z1] = i
    types = _assign_room_types(rng, rects)
    rooms = []
    for i, (x0, z0, x1, z1) in enumerate(rects):
        fcol, fpats, wcol, wpats = _ROOM_STYLE[ROOM_TYPES[types[i]]]
        rooms.append(Room(
            index=i, type=types[i], rect=(x0, z0, x1, z1),
            centre=((x0 + x1 + 1) / 2 * CELL, (z0 + z1 + 1) / 2 * CELL),
            floor_colour=_jitter(rng, fcol), floor_pattern=int(fpats[int(rng.integers(len(fpats)))]),
            wall_colour=_jitter(rng, wcol), wall_pattern=int(wpats[int(rng.integers(len(wpats)))]),
            ceiling_colour=_jitter(rng, (235, 235, 230), 10),
        ))
    # doorway candidates: shared wall segments long enough for a door plus one cell each side
    cands: list[tuple[int, int, int, int, int]] = []  # (a, b, axis, line, lo..hi packed)
    for a in range(len(rects)):
        for b in range(a + 1, len(rects)):
            ra, rb = rects[a], rects[b]
            for axis in (0, 1):
                lo_i, hi_i = (0, 2) if axis == 0 else (1, 3)
                o_lo, o_hi = (1, 3) if axis == 0 else (0, 2)
                if ra[hi_i] == rb[lo_i] or rb[hi_i] == ra[lo_i]:
                    line = ra[hi_i] if ra[hi_i] == rb[lo_i] else ra[lo_i]
                    lo, hi = max(ra[o_lo], rb[o_lo]) + 2, min(ra[o_hi], rb[o_hi]) - 1 - DOOR_CELLS
                    if hi >= lo:
                        cands.append((a, b, axis, line, lo * 1000 + hi))
    order = rng.permutation(len(cands))
    parent = list(range(len(rects)))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    doors = []
    for ci in order:
        a, b, axis, line, packed = cands[int(ci)]
        join = find(a) != find(b)
        if not join and rng.random() > 0.2:
            continue
        if join:
            parent[find(a)] = find(b)
        lo, hi = divmod(packed, 1000)
        start = int(rng.integers(lo, hi + 1))
        cells = range(start, start + DOOR_CELLS)
        owner = a
        for c in cells:
            xy = (line, c) if axis == 0 else (c, line)
            wall[xy] = False
            room_of_cell[xy] = owner
        mid = start + DOOR_CELLS // 2
        doors.append((a, b, line if axis == 0 else mid, mid if axis == 0 else line))
    # mark doorway cells (floor cells lying on a wall line of the partition)
    line_x = np.zeros(nx, dtype=bool)
    line_z = np.zeros(nz, dtype=bool)
    for x0, z0, x1, z1 in rects:
        line_x[[x0, x1]] = True
        line_z[[z0, z1]] = True
    on_line = line_x[:, None] | line_z[None, :]
    for x0, z0, x1, z1 in rects:
        on_line[x0 + 1:x1, z0 + 1:z1] = False
    door = on_line & ~wall
    house = House(seed=int(seed), index=int(index), wall=wall, room_of_cell=room_of_cell, door=door,
                  rooms=rooms, doors=doors)
    _place_objects(rng, house)
    return house
