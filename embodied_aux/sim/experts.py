"""Expert episodes for the four tasks, planned over the pose graph of one house.

Every leg is a cheapest action sequence: :meth:`Navigator.distances_to` runs Dijkstra (Dial's
buckets) backwards from the goal states over all (position, heading) states, with every action
costing 1 except ``move_back`` (3, see :mod:`embodied_aux.sim.nav`: a unit-cost expert walks
backwards blind whenever its goal is behind it), and the path descends that cost field one action
at a time, so its cost equals the planner's distance. Step-count thresholds below
(``MIN_OBJECTNAV_STEPS``) are in the same cost units.

- ``explore``: visit the centre of every room. The tour order minimises the sum of leg lengths
  over all permutations of the rooms, where a leg's length is taken from the nearest state of the
  previous centre region (ignoring the heading you arrive with, so the order is optimal up to a
  few turns); each leg itself is exactly shortest from the pose actually reached. ``subdone`` is
  emitted at the frame where a centre is reached, the agent stays put, then continues; the last
  centre gets ``done`` alone (no ``subdone`` before it), so an n-room house has n - 1 subdones.
- ``objectnav``: a target type present in the house; ends with ``done`` at the first pose within
  1.0 m of an instance of the type with the instance's centre inside the horizontal field of view
  and no wall in between (Batra et al. 2020).
- ``leave_and_return``: from A to a random reachable B at least 3 m away (straight line), then
  back to within 1.0 m of A, then ``done``; ``return_start`` is the first step of the return.
- ``random_walk``: uniformly random move actions (blocked moves included), then ``done``.

>>> import numpy as np
>>> from embodied_aux.sim.world import generate_house
>>> tasks = HouseTasks(generate_house(0, 2))
>>> ep = tasks.episode("objectnav", np.random.default_rng(0))
>>> ep.actions[-1] == 7 and len(ep.actions) == len(ep.states)
True
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from embodied_aux.data.schema import DONE, SUBDONE, Action
from embodied_aux.sim.nav import HEADINGS, LATTICE, Navigator
from embodied_aux.sim.world import CELL, OBJECT_TYPES, House, _rect_distance, generate_house

__all__ = [
    "Episode", "HouseTasks", "build_world", "CENTRE_RADIUS", "SUCCESS_DISTANCE", "MIN_AB_DISTANCE",
    "object_visible",
]

CENTRE_RADIUS = 0.3  #: a room centre is reached within this distance (metres)
SUCCESS_DISTANCE = 1.0  #: ObjectNav and LeaveAndReturn success radius
MIN_AB_DISTANCE = 3.0  #: LeaveAndReturn: straight-line distance from A to B
B_RADIUS = 0.2  #: B is reached within this distance
HFOV_DEG = 90.0
MIN_OBJECTNAV_STEPS = 6


@dataclass
class Episode:
    """An expert episode: ``actions[t]`` is taken after observing the frame at ``states[t]``."""

    task: str
    actions: list[int]
    states: list[int]
    meta: dict[str, Any] = field(default_factory=dict)


def build_world(seed: int, index: int) -> tuple[House, Navigator]:
    """House ``index`` and its navigator; regenerates (deterministically) until every centre is reachable."""
    for attempt in range(50):
        house = generate_house(seed, index, attempt=attempt)
        nav = Navigator(house)
        ok = all(nav.room_at((c[0], c[1], 0)) == r.index and math.dist((c[0] * LATTICE, c[1] * LATTICE), r.centre) < CENTRE_RADIUS
                 for c, r in zip(nav.centres, house.rooms))
        if ok:
            return house, nav
    raise RuntimeError(f"could not build a connected house for seed {seed} index {index}")


def _segment_clear(house: House, x0: np.ndarray, z0: np.ndarray, x1: float, z1: float, samples: int = 24) -> np.ndarray:
    """bool per start point: the straight line to (x1, z1) crosses no wall cell."""
    t = (np.arange(1, samples) / samples)[None, :]
    xs = x0[:, None] + (x1 - x0[:, None]) * t
    zs = z0[:, None] + (z1 - z0[:, None]) * t
    nx, nz = house.wall.shape
    cx = np.clip((xs / CELL).astype(np.int64), 0, nx - 1)
    cz = np.clip((zs / CELL).astype(np.int64), 0, nz - 1)
    return ~house.wall[cx, cz].any(axis=1)


def object_visible(house: House, x: np.ndarray, z: np.ndarray, heading_deg: np.ndarray, obj: int) -> np.ndarray:
    """Whether object ``obj`` is in view from poses (its centre inside the field of view, no wall between)."""
    o = house.objects[obj]
    bearing = np.degrees(np.arctan2(o.x - x, o.z - z))  # 0 = +z, 90 = +x, like headings
    rel = (bearing - heading_deg + 180.0) % 360.0 - 180.0
    return (np.abs(rel) <= HFOV_DEG / 2) & _segment_clear(house, np.asarray(x, float), np.asarray(z, float), o.x, o.z)


@lru_cache(maxsize=None)
def _permutations(n: int) -> np.ndarray:
    return np.array(list(itertools.permutations(range(n))), dtype=np.int64).reshape(-1, n)


class HouseTasks:
    """Generates expert episodes in one house; distance fields are cached per goal."""

    def __init__(self, house: House, nav: Navigator | None = None) -> None:
        self.house = house
        self.nav = nav if nav is not None else Navigator(house)
        self._centre_dist: list[np.ndarray] | None = None
        self._goal_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        px = self.nav.positions[:, 0] * LATTICE
        pz = self.nav.positions[:, 1] * LATTICE
        self._px, self._pz = px, pz

    # -- helpers ------------------------------------------------------------------------------
    def _rollout(self, start: int, actions: list[int]) -> list[int]:
        states, s = [], start
        for a in actions:
            states.append(s)
            if a < 6:
                s = int(self.nav.trans[s, a])
        return states

    def centre_goal(self, room: int) -> np.ndarray:
        c = self.nav.centres[room]
        return self.nav.states_near(c[0] * LATTICE, c[1] * LATTICE, CENTRE_RADIUS)

    def centre_distances(self) -> list[np.ndarray]:
        if self._centre_dist is None:
            self._centre_dist = [self.nav.distances_to(self.centre_goal(r)) for r in range(len(self.house.rooms))]
        return self._centre_dist

    def objectnav_goal(self, otype: int) -> tuple[np.ndarray, np.ndarray]:
        """(goal states bool [S], distance field) for object type ``otype``."""
        if otype not in self._goal_cache:
            goal = np.zeros(self.nav.num_states, dtype=bool)
            headings = np.arange(HEADINGS) * 30.0
            for k, o in enumerate(self.house.objects):
                if o.type != otype:
                    continue
                near = _rect_distance(self._px, self._pz, o.x - o.w / 2, o.z - o.d / 2, o.x + o.w / 2, o.z + o.d / 2) <= SUCCESS_DISTANCE
                idx = np.flatnonzero(near)
                if not len(idx):
                    continue
                xs = np.repeat(self._px[idx], HEADINGS)
                zs = np.repeat(self._pz[idx], HEADINGS)
                hs = np.tile(headings, len(idx))
                vis = object_visible(self.house, xs, zs, hs, k)
                goal[(idx[:, None] * HEADINGS + np.arange(HEADINGS)[None, :]).ravel()[vis]] = True
            self._goal_cache[otype] = (goal, self.nav.distances_to(goal) if goal.any() else np.full(self.nav.num_states, -1, np.int32))
        return self._goal_cache[otype]

    def _random_state(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.nav.num_states))

    def _world(self, s: int) -> list[float]:
        x, z, hd = self.nav.world(self.nav.pose(s))
        return [x, z, hd]

    # -- tasks --------------------------------------------------------------------------------
    def episode(self, task: str, rng: np.random.Generator, random_walk_length: int = 64) -> Episode:
        if task == "explore":
            return self.explore(rng)
        if task == "objectnav":
            return self.objectnav(rng)
        if task == "leave_and_return":
            return self.leave_and_return(rng)
        if task == "random_walk":
            return self.random_walk(rng, random_walk_length)
        raise ValueError(f"unknown task {task!r}")

    def explore(self, rng: np.random.Generator) -> Episode:
        dists = self.centre_distances()
        n = len(dists)
        s0 = self._random_state(rng)
        goals = [self.centre_goal(r) for r in range(n)]
        cost = np.array([[0 if i == j else int(dists[j][goals[i]].min()) for j in range(n)] for i in range(n)])
        start_cost = [int(dists[j][s0]) for j in range(n)]
        perms = _permutations(n)
        total = np.asarray(start_cost)[perms[:, 0]] + cost[perms[:, :-1], perms[:, 1:]].sum(axis=1)
        best_order = perms[int(np.argmin(total))]  # first minimum: deterministic
        actions: list[int] = []
        s = s0
        subdone_steps = []
        for k, room in enumerate(best_order):
            leg = self.nav.path(dists[room], s)
            for a in leg:
                s = int(self.nav.trans[s, a])
            actions += leg
            if k < n - 1:
                subdone_steps.append(len(actions))
                actions.append(SUBDONE)
            else:
                actions.append(DONE)
        states = self._rollout(s0, actions)
        centres = [[c[0] * LATTICE, c[1] * LATTICE] for c in self.nav.centres]
        meta = {"room_order": [int(r) for r in best_order], "room_centres": centres,
                "visited_centres": [centres[r] for r in best_order], "subdone_steps": subdone_steps,
                "centre_radius": CENTRE_RADIUS}
        return Episode("explore", actions, states, meta)

    def objectnav(self, rng: np.random.Generator) -> Episode:
        present = sorted({o.type for o in self.house.objects})
        order = [present[i] for i in rng.permutation(len(present))]
        for otype in order:
            goal, dist = self.objectnav_goal(otype)
            if not goal.any():
                continue
            cands = np.flatnonzero(dist >= MIN_OBJECTNAV_STEPS)
            if not len(cands):
                cands = np.flatnonzero(dist > 0)
            if not len(cands):
                continue
            s0 = int(cands[int(rng.integers(len(cands)))])
            path = self.nav.path(dist, s0)
            actions = path + [DONE]
            states = self._rollout(s0, actions)
            targets = [[o.x, o.z] for o in self.house.objects if o.type == otype]
            meta = {"goal_object": int(otype), "goal_object_name": OBJECT_TYPES[otype].name,
                    "target_positions": targets, "success_distance": SUCCESS_DISTANCE}
            return Episode("objectnav", actions, states, meta)
        raise RuntimeError(f"house {self.house.index}: no object type is reachable and visible")

    def leave_and_return(self, rng: np.random.Generator) -> Episode:
        s0 = self._random_state(rng)
        ax, az, _ = self._world(s0)
        d = np.hypot(self._px - ax, self._pz - az)
        far = np.flatnonzero(d >= MIN_AB_DISTANCE)
        if not len(far):
            far = np.flatnonzero(d >= 0.8 * d.max())
        b = int(far[int(rng.integers(len(far)))])
        bx, bz = float(self._px[b]), float(self._pz[b])
        leave = self.nav.path(self.nav.distances_to(self.nav.states_near(bx, bz, B_RADIUS)), s0)
        s = s0
        for a in leave:
            s = int(self.nav.trans[s, a])
        back = self.nav.path(self.nav.distances_to(self.nav.states_near(ax, az, SUCCESS_DISTANCE)), s)
        actions = leave + back + [DONE]
        states = self._rollout(s0, actions)
        meta = {"return_start": len(leave), "a_position": [ax, az], "b_position": [bx, bz],
                "success_distance": SUCCESS_DISTANCE}
        return Episode("leave_and_return", actions, states, meta)

    def random_walk(self, rng: np.random.Generator, length: int = 64) -> Episode:
        s0 = self._random_state(rng)
        moves = [int(a) for a in rng.integers(0, 6, size=max(length - 1, 0))]
        actions = moves + [DONE]
        return Episode("random_walk", actions, self._rollout(s0, actions), {"length_setting": int(length)})


def episode_meta(tasks: HouseTasks, ep: Episode, *, house: int, split: str, episode: int) -> dict[str, Any]:
    """The full ``meta.json`` of an episode (see docs/data-format.md)."""
    nav = tasks.nav
    poses = [list(nav.world(nav.pose(s))) for s in ep.states]
    meta: dict[str, Any] = {
        "task": ep.task, "house": int(house), "split": split, "episode": int(episode),
        "goal_object": None, "goal_object_name": None, "return_start": None,
        "length": len(ep.actions), "poses": poses, "rooms": [nav.room_at(nav.pose(s)) for s in ep.states],
        "house_room_types": [int(r.type) for r in tasks.house.rooms], "start": poses[0],
    }
    meta.update(ep.meta)
    return meta


del Action
