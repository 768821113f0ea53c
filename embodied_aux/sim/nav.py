"""Agent dynamics on a pose lattice and shortest-path planning over the pose graph.

Poses are ``(ix, iz, h)``: position on a lattice of pitch :data:`LATTICE` (0.125 m) and heading
``30 * h`` degrees (0 = +z, 90 = +x, so ``rotate_right`` adds). ``move_ahead`` displaces by the
0.25 m step along the heading rounded to the lattice: exact on the axes, (0.125, 0.25) m at
30 degrees (a 0.28 m step at 26.6 degrees). Quantising keeps the pose graph finite, so experts can
be exactly shortest; a finer lattice gives rounding errors that are no smaller until it is 3x finer
(9x the states). A move whose end pose is blocked (the 0.2 m agent disc would touch a wall or an
object) leaves the pose unchanged, as in AI2-THOR. ``subdone`` and ``done`` never move the agent.

Planning minimises the summed :data:`ACTION_COSTS`: 1 per action, except ``move_back``, which
costs :data:`MOVE_BACK_COST` (3). With unit costs a shortest-path expert walks backwards whenever
its goal is behind it (turning around costs two actions, walking backwards none), and ties
between "turn right, walk backwards" and "turn left, walk ahead" made it do so for ~43% of all
exploration actions, never turning left: a blind, degenerate expert whose next actions are
predictable from its last ones alone, and whose frames show where it has been, not where it goes.
At cost 3 it backs up at most one step at a time, where that beats turning round.

>>> from embodied_aux.sim.world import generate_house
>>> nav = Navigator(generate_house(0, 1))
>>> s = nav.states[0]
>>> nav.step_pose(nav.step_pose(nav.step_pose(s, 2), 2), 2) == nav.step_pose(s, 1)
True
"""
from __future__ import annotations

import numpy as np

from embodied_aux.data.schema import Action
from embodied_aux.sim.world import CELL, House, _rect_distance

__all__ = ["ACTION_COSTS", "AGENT_RADIUS", "DISPLACEMENT", "HEADINGS", "LATTICE", "MOVE_BACK_COST", "Navigator", "Pose"]

LATTICE = 0.125
AGENT_RADIUS = 0.2
HEADINGS = 12
_U = int(round(CELL / LATTICE))  # lattice points per cell side

Pose = tuple[int, int, int]

MOVE_BACK_COST = 3
#: planning cost of each move action (index = action): backing up blind is what experts avoid
ACTION_COSTS = np.array([MOVE_BACK_COST if a == int(Action.MOVE_BACK) else 1 for a in range(6)], dtype=np.int32)

#: lattice displacement of move_ahead for each heading index
DISPLACEMENT = np.array(
    [(int(np.round(2 * np.sin(np.radians(30 * h)))), int(np.round(2 * np.cos(np.radians(30 * h))))) for h in range(HEADINGS)],
    dtype=np.int64,
)
_ROT = {int(Action.ROTATE_RIGHT): 3, int(Action.SMALL_ROTATE_RIGHT): 1, int(Action.ROTATE_LEFT): -3, int(Action.SMALL_ROTATE_LEFT): -1}


def free_lattice(house: House, radius: float = AGENT_RADIUS) -> np.ndarray:
    """bool [LX, LZ]: lattice points where the agent disc touches no wall cell and no object."""
    nx, nz = house.wall.shape
    lx, lz = nx * _U + 1, nz * _U + 1
    px = (np.arange(lx) * LATTICE)[:, None] * np.ones((1, lz))
    pz = (np.arange(lz) * LATTICE)[None, :] * np.ones((lx, 1))
    free = np.ones((lx, lz), dtype=bool)
    cx = np.minimum((px / CELL).astype(np.int64), nx - 1)
    cz = np.minimum((pz / CELL).astype(np.int64), nz - 1)
    wall = house.wall
    for ox in (-1, 0, 1):
        for oz in (-1, 0, 1):
            gx, gz = cx + ox, cz + oz
            inside = (gx >= 0) & (gx < nx) & (gz >= 0) & (gz < nz)
            is_wall = np.where(inside, wall[np.clip(gx, 0, nx - 1), np.clip(gz, 0, nz - 1)], True)
            dx = np.maximum(np.maximum(gx * CELL - px, 0.0), px - (gx + 1) * CELL)
            dz = np.maximum(np.maximum(gz * CELL - pz, 0.0), pz - (gz + 1) * CELL)
            free &= ~(is_wall & (dx * dx + dz * dz < radius * radius))
    for o in house.objects:
        free &= _rect_distance(px, pz, o.x - o.w / 2, o.z - o.d / 2, o.x + o.w / 2, o.z + o.d / 2) >= radius
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    return free


def reachable_from(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """bool mask of lattice points reachable from ``start`` with the 12 move displacements."""
    reach = np.zeros_like(free)
    if not free[start]:
        return reach
    reach[start] = True
    lx, lz = free.shape
    while True:
        new = reach.copy()
        for dx, dz in DISPLACEMENT:
            src = reach[max(0, -dx):lx - max(0, dx), max(0, -dz):lz - max(0, dz)]
            new[max(0, dx):lx - max(0, -dx), max(0, dz):lz - max(0, -dz)] |= src
        new &= free
        if np.array_equal(new, reach):
            return reach
        reach = new


class Navigator:
    """The pose graph of one house: states, transitions, BFS distances and shortest paths.

    States are the reachable lattice points (from the first room's centre) times 12 headings,
    numbered ``position_index * 12 + h``. ``trans[s, a]`` is the state after move action ``a``.
    """

    def __init__(self, house: House, free: np.ndarray | None = None) -> None:
        self.house = house
        self.free = free_lattice(house) if free is None else free
        c0 = self.snap(*house.rooms[0].centre)
        self.reach = reachable_from(self.free, c0)
        self.positions = np.argwhere(self.reach)  # [P, 2] (ix, iz), row-major order
        lx, lz = self.reach.shape
        self.pos_index = np.full((lx, lz), -1, dtype=np.int64)
        self.pos_index[self.positions[:, 0], self.positions[:, 1]] = np.arange(len(self.positions))
        p = len(self.positions)
        h = np.arange(HEADINGS)
        trans = np.empty((p, HEADINGS, 6), dtype=np.int64)
        self_state = np.arange(p)[:, None] * HEADINGS + h[None, :]
        for a, sign in ((int(Action.MOVE_AHEAD), 1), (int(Action.MOVE_BACK), -1)):
            tx = self.positions[:, 0:1] + sign * DISPLACEMENT[None, :, 0]
            tz = self.positions[:, 1:2] + sign * DISPLACEMENT[None, :, 1]
            ok = (tx >= 0) & (tx < lx) & (tz >= 0) & (tz < lz)
            tp = np.where(ok, self.pos_index[np.clip(tx, 0, lx - 1), np.clip(tz, 0, lz - 1)], -1)
            trans[:, :, a] = np.where(tp >= 0, tp * HEADINGS + h[None, :], self_state)
        for a, dh in _ROT.items():
            trans[:, :, a] = np.arange(p)[:, None] * HEADINGS + (h[None, :] + dh) % HEADINGS
        self.trans = trans.reshape(p * HEADINGS, 6)
        self.num_states = p * HEADINGS
        # reverse edges in CSR form, for backward BFS (distance-to-goal of every state)
        flat = self.trans.ravel()
        order = np.argsort(flat, kind="stable")
        self._rev_src = order // 6
        self._rev_cost = ACTION_COSTS[order % 6]
        self._rev_ptr = np.searchsorted(flat[order], np.arange(self.num_states + 1))
        self.centres = [self.snap(*r.centre) for r in house.rooms]

    # -- poses ------------------------------------------------------------------------------
    @property
    def states(self) -> list[Pose]:
        """A few sample poses (for examples and tests)."""
        return [self.pose(s) for s in range(0, self.num_states, max(1, self.num_states // 8))]

    def snap(self, x: float, z: float) -> tuple[int, int]:
        """Nearest reachable lattice point to (x, z) metres (nearest free one if none is reachable)."""
        mask = self.reach if hasattr(self, "reach") and self.reach.any() else self.free
        pts = np.argwhere(mask)
        d = (pts[:, 0] * LATTICE - x) ** 2 + (pts[:, 1] * LATTICE - z) ** 2
        ix, iz = pts[int(np.argmin(d))]
        return int(ix), int(iz)

    def state(self, pose: Pose) -> int:
        return int(self.pos_index[pose[0], pose[1]]) * HEADINGS + int(pose[2]) % HEADINGS

    def pose(self, state: int) -> Pose:
        ix, iz = self.positions[state // HEADINGS]
        return int(ix), int(iz), int(state % HEADINGS)

    def step_pose(self, pose: Pose, action: int) -> Pose:
        """The simulator step: the next pose after ``action`` (blocked moves leave it unchanged)."""
        ix, iz, h = pose
        if action in _ROT:
            return ix, iz, (h + _ROT[action]) % HEADINGS
        if action in (int(Action.MOVE_AHEAD), int(Action.MOVE_BACK)):
            sign = 1 if action == int(Action.MOVE_AHEAD) else -1
            tx, tz = ix + sign * int(DISPLACEMENT[h, 0]), iz + sign * int(DISPLACEMENT[h, 1])
            lx, lz = self.free.shape
            if 0 <= tx < lx and 0 <= tz < lz and self.free[tx, tz]:
                return tx, tz, h
            return pose
        return pose

    @staticmethod
    def world(pose: Pose) -> tuple[float, float, float]:
        """(x, z, heading_deg) in metres and degrees."""
        return pose[0] * LATTICE, pose[1] * LATTICE, float(30 * (pose[2] % HEADINGS))

    def room_at(self, pose: Pose) -> int:
        cx = min(int(pose[0] * LATTICE / CELL), self.house.wall.shape[0] - 1)
        cz = min(int(pose[1] * LATTICE / CELL), self.house.wall.shape[1] - 1)
        return int(self.house.room_of_cell[cx, cz])

    # -- goal sets --------------------------------------------------------------------------
    def states_near(self, x: float, z: float, radius: float) -> np.ndarray:
        """bool [S]: states whose position is within ``radius`` metres of (x, z), any heading."""
        d = np.hypot(self.positions[:, 0] * LATTICE - x, self.positions[:, 1] * LATTICE - z)
        return np.repeat(d <= radius + 1e-9, HEADINGS)

    # -- planning ---------------------------------------------------------------------------
    def distances_to(self, goal: np.ndarray) -> np.ndarray:
        """int32 [S]: least total :data:`ACTION_COSTS` from each state to any goal state (-1: unreachable).

        Dial's algorithm (Dijkstra with a bucket per integer cost), run backwards from the goal over
        the reverse edges, one whole cost level at a time.
        """
        inf = np.iinfo(np.int32).max
        tent = np.full(self.num_states, inf, dtype=np.int64)
        tent[np.flatnonzero(goal)] = 0
        done = np.zeros(self.num_states, dtype=bool)
        ptr, src, cost = self._rev_ptr, self._rev_src, self._rev_cost
        d = 0
        while True:
            frontier = np.flatnonzero((tent == d) & ~done)
            if not len(frontier):
                pending = tent[~done]
                pending = pending[pending < inf]
                if not len(pending):
                    break
                d = int(pending.min())
                continue
            done[frontier] = True
            starts, ends = ptr[frontier], ptr[frontier + 1]
            lengths = ends - starts
            total = int(lengths.sum())
            if total:
                offs = np.repeat(starts - np.concatenate(([0], np.cumsum(lengths)[:-1])), lengths) + np.arange(total)
                cand, nd = src[offs], d + cost[offs]
                keep = ~done[cand]
                np.minimum.at(tent, cand[keep], nd[keep])
            d += 1
        return np.where(done, tent, -1).astype(np.int32)

    def path(self, dist: np.ndarray, state: int) -> list[int]:
        """A cheapest action sequence from ``state`` to the goal of ``dist`` (greedy descent).

        Among equally cheap next actions the lowest index wins, so ``move_back`` (the last) is
        taken only when it is strictly cheaper than every alternative.
        """
        d = int(dist[state])
        if d < 0:
            raise ValueError("goal unreachable from this state")
        actions = []
        while d > 0:
            nxt = self.trans[state]
            a = int(np.flatnonzero((dist[nxt] >= 0) & (dist[nxt] + ACTION_COSTS == d))[0])
            actions.append(a)
            state = int(nxt[a])
            d = int(dist[state])
        return actions
