"""World, dynamics, renderer and expert optimality of the embedded simulator."""
from __future__ import annotations

import heapq

import numpy as np

from embodied_aux.data.schema import Action
from embodied_aux.sim.experts import CENTRE_RADIUS, SUCCESS_DISTANCE, HouseTasks, build_world, object_visible
from embodied_aux.sim.nav import ACTION_COSTS, LATTICE, Navigator, free_lattice
from embodied_aux.sim.render import Renderer
from embodied_aux.sim.world import OBJECT_TYPES, ROOM_TYPES, generate_house, _rect_distance


def _small_house_index(max_rooms: int = 2) -> int:
    return next(i for i in range(100) if len(build_world(0, i)[0].rooms) <= max_rooms)


def test_houses_are_deterministic_and_varied() -> None:
    a, b = generate_house(7, 11), generate_house(7, 11)
    assert a.wall.tobytes() == b.wall.tobytes() and [(o.type, o.x, o.z) for o in a.objects] == [(o.type, o.x, o.z) for o in b.objects]
    sizes = {len(build_world(0, i)[0].rooms) for i in range(40)}
    assert min(sizes) >= 2 and max(sizes) <= 8 and len(sizes) >= 4
    assert len(OBJECT_TYPES) >= 30 and len({t.name for t in OBJECT_TYPES}) == len(OBJECT_TYPES)


def test_room_type_priors() -> None:
    names = [t.name for t in OBJECT_TYPES]
    hits: dict[str, list[bool]] = {"bathroom": [], "bedroom": [], "kitchen": []}
    anchor = {"bathroom": "toilet", "bedroom": "bed", "kitchen": "fridge"}
    for i in range(80):
        house = generate_house(0, i)
        for room in house.rooms:
            kinds = {names[o.type] for o in house.objects if o.room == room.index}
            rtype = ROOM_TYPES[room.type]
            x0, z0, x1, z1 = room.rect
            if rtype in hits and min(x1 - x0, z1 - z0) * 0.25 > 3.0 and room.area >= 10:  # room for the anchor
                hits[rtype].append(anchor[rtype] in kinds)
            assert not ({"toilet", "bathtub"} & kinds) or rtype == "bathroom"
            assert "bed" not in kinds or rtype in ("bedroom", "kids_room")
    for rtype, h in hits.items():
        assert len(h) >= 5 and np.mean(h) >= 0.6, (rtype, h)  # anchors go in where they fit


def test_every_room_centre_is_reachable() -> None:
    for i in range(20):
        house, nav = build_world(3, i)
        for c in nav.centres:
            assert nav.reach[c]


def test_rotate_90_equals_three_small_rotates() -> None:
    _, nav = build_world(0, 0)
    for s in range(0, nav.num_states, 97):
        p = nav.pose(s)
        for big, small in ((Action.ROTATE_RIGHT, Action.SMALL_ROTATE_RIGHT), (Action.ROTATE_LEFT, Action.SMALL_ROTATE_LEFT)):
            q = p
            for _ in range(3):
                q = nav.step_pose(q, int(small))
            assert q == nav.step_pose(p, int(big))
            assert int(nav.trans[s, int(big)]) == nav.state(q)
        assert nav.step_pose(nav.step_pose(p, int(Action.ROTATE_RIGHT)), int(Action.ROTATE_LEFT)) == p


def test_blocked_moves_leave_the_pose_unchanged() -> None:
    house, nav = build_world(0, 0)
    free = nav.free
    blocked = 0
    for s in range(0, nav.num_states, 13):
        p = nav.pose(s)
        for a in (Action.MOVE_AHEAD, Action.MOVE_BACK):
            q = nav.step_pose(p, int(a))
            if q == p:
                blocked += 1
            else:
                assert free[q[0], q[1]] and q[2] == p[2]
                assert abs(np.hypot(q[0] - p[0], q[1] - p[1]) * LATTICE - 0.25) < 0.04
    assert blocked > 0
    # walking straight into a wall stops at it and stays there
    p = nav.pose(0)
    for _ in range(200):
        p = nav.step_pose(p, int(Action.MOVE_AHEAD))
    assert nav.step_pose(p, int(Action.MOVE_AHEAD)) == p
    for a in (Action.SUBDONE, Action.DONE):
        assert nav.step_pose(p, int(a)) == p


def test_agent_disc_never_overlaps_walls_or_objects() -> None:
    house, nav = build_world(0, 4)
    px = nav.positions[:, 0] * LATTICE
    pz = nav.positions[:, 1] * LATTICE
    for o in house.objects:
        assert (_rect_distance(px, pz, o.x - o.w / 2, o.z - o.d / 2, o.x + o.w / 2, o.z + o.d / 2) >= 0.2 - 1e-9).all()
    wx, wz = np.nonzero(house.wall)
    for x, z in zip(wx, wz):
        assert (_rect_distance(px, pz, x * 0.25, z * 0.25, (x + 1) * 0.25, (z + 1) * 0.25) >= 0.2 - 1e-9).all()
    assert free_lattice(house).sum() >= len(nav.positions)


def _bfs_length(nav: Navigator, start: tuple[int, int, int], is_goal) -> int:  # type: ignore[no-untyped-def]
    """Brute force: Dijkstra with a heap over the simulator's own step function and action costs."""
    best = {start: 0}
    heap = [(0, start)]
    while heap:
        d, p = heapq.heappop(heap)
        if d > best[p]:
            continue
        if is_goal(p):
            return d
        for a in range(6):
            q, nd = nav.step_pose(p, a), d + int(ACTION_COSTS[a])
            if nd < best.get(q, 1 << 30):
                best[q] = nd
                heapq.heappush(heap, (nd, q))
    raise AssertionError("goal unreachable")


def _cost(actions) -> int:  # type: ignore[no-untyped-def]
    return sum(int(ACTION_COSTS[a]) for a in actions if a < 6)


def test_experts_are_shortest_against_brute_force_bfs() -> None:
    house, nav = build_world(0, _small_house_index())
    tasks = HouseTasks(house, nav)
    rng = np.random.default_rng(0)
    for _ in range(3):
        ep = tasks.objectnav(rng)
        otype = ep.meta["goal_object"]
        insts = [k for k, o in enumerate(house.objects) if o.type == otype]

        def on_goal(p):  # type: ignore[no-untyped-def]
            x, z, hd = nav.world(p)
            for k in insts:
                o = house.objects[k]
                if _rect_distance(np.array(x), np.array(z), o.x - o.w / 2, o.z - o.d / 2, o.x + o.w / 2, o.z + o.d / 2) <= SUCCESS_DISTANCE \
                        and object_visible(house, np.array([x]), np.array([z]), np.array([hd]), k)[0]:
                    return True
            return False

        assert _cost(ep.actions) == _bfs_length(nav, nav.pose(ep.states[0]), on_goal)
    for _ in range(3):
        ep = tasks.leave_and_return(rng)
        (ax, az), (bx, bz), rs = ep.meta["a_position"], ep.meta["b_position"], ep.meta["return_start"]
        near = lambda p, x, z, r: np.hypot(p[0] * LATTICE - x, p[1] * LATTICE - z) <= r + 1e-9  # noqa: E731
        assert _cost(ep.actions[:rs]) == _bfs_length(nav, nav.pose(ep.states[0]), lambda p: near(p, bx, bz, 0.2))
        assert _cost(ep.actions[rs:]) == _bfs_length(nav, nav.pose(ep.states[rs]), lambda p: near(p, ax, az, 1.0))
    for _ in range(2):
        ep = tasks.explore(rng)
        stops = ep.meta["subdone_steps"] + [len(ep.actions) - 1]
        begin = 0
        for room, stop in zip(ep.meta["room_order"], stops):
            cx, cz = ep.meta["room_centres"][room]
            leg = _cost(ep.actions[begin:stop])
            assert leg == _bfs_length(nav, nav.pose(ep.states[begin]),
                                      lambda p: np.hypot(p[0] * LATTICE - cx, p[1] * LATTICE - cz) <= CENTRE_RADIUS + 1e-9)
            begin = stop + 1


def test_renderer_shapes_determinism_and_occlusion() -> None:
    house, nav = build_world(0, 1)
    r = Renderer(house, resolution=64)
    poses = np.array([nav.world(nav.pose(s)) for s in range(0, nav.num_states, nav.num_states // 16)])
    a, b = r.render(poses), r.render(poses)
    assert a.dtype == np.uint8 and a.shape == (len(poses), 64, 64, 3) and np.array_equal(a, b)
    assert Renderer(house, resolution=224).render(poses[:2]).shape == (2, 224, 224, 3)
    # an object the agent faces from close by fills the middle of the view with its colours;
    # a wall between hides it (the view is then the same as with no objects at all)
    o = house.objects[0]
    k = 0
    for k, obj in enumerate(house.objects):
        if obj.height > 0.7:
            o = obj
            break
    x, z = nav.world((*nav.snap(o.x, o.z), 0))[:2]
    bare = Renderer(house, resolution=64)
    bare.otype = bare.otype[:0]
    pose = None
    for s in range(nav.num_states):
        px, pz, hd = nav.world(nav.pose(s))
        dist = np.hypot(o.x - px, o.z - pz)
        if 1.0 < dist < 2.0 and object_visible(house, np.array([px]), np.array([pz]), np.array([hd]), k)[0]:
            bearing = np.degrees(np.arctan2(o.x - px, o.z - pz))
            if abs((bearing - hd + 180) % 360 - 180) < 10:
                pose = (px, pz, hd)
                break
    assert pose is not None
    with_obj, without = r.render(np.array([pose])), bare.render(np.array([pose]))
    assert (with_obj != without).any(axis=-1)[0, :, 28:36].mean() > 0.1


def test_experts_back_up_only_single_steps_and_turn_both_ways() -> None:
    """move_back costs 3: never two in a row (turning round is cheaper), and turns go both ways."""
    house, nav = build_world(0, _small_house_index())
    tasks = HouseTasks(house, nav)
    rng = np.random.default_rng(1)
    counts = np.zeros(8, dtype=np.int64)
    for task in ("explore", "objectnav", "leave_and_return") * 3:
        acts = tasks.episode(task, rng).actions
        counts += np.bincount(acts, minlength=8)
        backs = np.asarray(acts) == int(Action.MOVE_BACK)
        assert not (backs[1:] & backs[:-1]).any(), task
    moves = counts[:6].sum()
    assert counts[int(Action.MOVE_BACK)] / moves < 0.1
    assert counts[int(Action.MOVE_AHEAD)] / moves > 0.5
    assert counts[int(Action.ROTATE_LEFT)] + counts[int(Action.SMALL_ROTATE_LEFT)] > 0
    assert counts[int(Action.ROTATE_RIGHT)] + counts[int(Action.SMALL_ROTATE_RIGHT)] > 0
