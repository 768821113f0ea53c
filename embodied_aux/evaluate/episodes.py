"""A split's evaluation episodes, rebuilt in the simulator from the dataset's recorded settings.

``dataset.json`` records the generator's `Settings` (``generator``): the world seed, which house
indices each split holds and how many episodes each house has. Every episode's random draws come
from a generator seeded by (seed, house, task, episode) (`regenerate_episode`, which also wrote the
shards), so the houses, starts and goals rebuilt here are those of the shards (tested against
them), without reading a frame.

Where the policy takes over and what counts as success:

- ``objectnav``: from the expert's start; success states are those ObjectNav's expert stops in
  (within ``SUCCESS_DISTANCE`` of an instance of the goal type, its centre in view, no wall
  between: `HouseTasks.objectnav_goal`).
- ``leave_and_return``: from B, the state where the expert's return phase starts
  (``return_start``), after the expert's first phase (which the probe's goal encoder reads);
  success states are within ``SUCCESS_DISTANCE`` of A, the set the expert's return plans to.

The shortest path of SPL is the expert's: the planner's least cost (`ACTION_COSTS`: 1 per action,
``move_back`` 3) from where the policy takes over to a success state.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.data import schema
from embodied_aux.data.shards import read_dataset_info, warn_unknown_keys
from embodied_aux.errors import OptionError, UserError

__all__ = ["EvalEpisode", "HouseWorld", "count_split_episodes", "dataset_settings", "eval_episode", "house_world", "split_episodes"]

EVAL_TASKS = PROBE_TASKS  # the closed loop runs the probe's tasks


@dataclass
class HouseWorld:
    """One house's simulator pieces: geometry, pose graph, expert tasks and a renderer."""

    index: int
    tasks: Any  # HouseTasks
    renderer: Any  # Renderer

    @property
    def nav(self) -> Any:
        return self.tasks.nav

    def poses(self, states: np.ndarray) -> np.ndarray:
        """float64 [N, 3] (x m, z m, heading deg) of pose-graph states, as the renderer takes them."""
        from embodied_aux.sim.nav import HEADINGS, LATTICE

        states = np.asarray(states, dtype=np.int64)
        pos = self.nav.positions[states // HEADINGS] * LATTICE
        return np.column_stack([pos[:, 0], pos[:, 1], (states % HEADINGS) * 30.0]).astype(np.float64)

    def render(self, states: np.ndarray) -> np.ndarray:
        """uint8 [N, H, W, 3] first-person frames of ``states``."""
        return self.renderer.render(self.poses(states))


@dataclass
class EvalEpisode:
    """One episode to roll out: where the policy starts, what success is, what the expert did.

    Attributes:
        key: the shard sample key (``h000123-e0004-objectnav``).
        house, episode: indices (the episode's index within its house and task).
        task: ``objectnav`` or ``leave_and_return``.
        expert_actions, expert_states: the whole expert episode (as in the shard).
        start: the state where the policy takes over (ObjectNav: the start; LeaveAndReturn: B).
        goal: bool [S], the success states (``done`` there succeeds).
        dist: int32 [S], the expert planner's cost from each state to ``goal``.
        expert_cost: ``dist[start]``, SPL's shortest path.
        goal_object: the ObjectNav target type (None otherwise).
        return_start: LeaveAndReturn's first return step r (None otherwise); the expert's first
            phase is ``expert_states[:r]`` / ``expert_actions[:r]``.
    """

    key: str
    house: int
    episode: int
    task: str
    expert_actions: list[int]
    expert_states: list[int]
    start: int
    goal: np.ndarray = field(repr=False)
    dist: np.ndarray = field(repr=False)
    expert_cost: int = 0
    goal_object: int | None = None
    return_start: int | None = None
    meta: dict[str, Any] = field(default_factory=dict, repr=False)


def dataset_settings(data_root: str | os.PathLike[str]) -> Any:
    """The generator `Settings` recorded in ``DATA_ROOT/dataset.json`` (a one-line error when absent)."""
    from embodied_aux.sim.dataset import Settings

    info = read_dataset_info(data_root)
    gen = info.get("generator")
    where = f"{data_root}/{schema.DATASET_JSON}"
    if not isinstance(gen, dict) or "house_ranges" not in gen:
        raise UserError(f"{where}: records no simulator settings ('generator'); closed-loop "
                        f"evaluation needs a dataset made by 'embodied-aux make-data'")
    # as tolerant as fit: keys a newer generator added are named once and ignored; missing ones are errors
    names = {f.name for f in dataclasses.fields(Settings)}
    warn_unknown_keys(f"{where} 'generator'", gen, names, what="setting")
    missing = sorted(f.name for f in dataclasses.fields(Settings) if f.name not in gen
                     and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    if missing:
        raise UserError(f"{where}: 'generator' lacks {', '.join(missing)}; remake the dataset with 'embodied-aux make-data'")
    try:
        return Settings(**{k: v for k, v in gen.items() if k in names})
    except (TypeError, ValueError) as exc:
        raise UserError(f"{where}: unreadable 'generator' settings ({exc})") from None


def house_world(house: Any, nav: Any = None, resolution: int = 64) -> HouseWorld:
    """A `HouseWorld` of a `House` (its navigator built when not given)."""
    from embodied_aux.sim.experts import HouseTasks
    from embodied_aux.sim.render import Renderer

    return HouseWorld(int(house.index), HouseTasks(house, nav), Renderer(house, resolution=resolution))


def _build_house(settings: Any, index: int) -> HouseWorld:
    from embodied_aux.sim.experts import build_world

    house, nav = build_world(settings.seed, index)
    return house_world(house, nav, settings.resolution)


def _episode(settings: Any, world: HouseWorld, task: str, e: int) -> EvalEpisode:
    from embodied_aux.sim.dataset import episode_key, regenerate_episode

    ep = regenerate_episode(settings, world.tasks, world.index, task, e)
    return eval_episode(world, ep, key=episode_key(world.index, e, task), episode=e)


def eval_episode(world: HouseWorld, ep: Any, key: str, episode: int = 0) -> EvalEpisode:
    """The `EvalEpisode` of an expert `Episode` of ``world`` (any house, a hand-built one too)."""
    from embodied_aux.sim.experts import SUCCESS_DISTANCE

    nav = world.nav
    if ep.task == "objectnav":
        goal_object = int(ep.meta["goal_object"])
        goal, dist = world.tasks.objectnav_goal(goal_object)
        start, return_start = int(ep.states[0]), None
    elif ep.task == "leave_and_return":
        goal_object, return_start = None, int(ep.meta["return_start"])
        ax, az = ep.meta["a_position"]
        goal = nav.states_near(ax, az, SUCCESS_DISTANCE)
        dist = nav.distances_to(goal)
        start = int(ep.states[return_start])
    else:
        raise ValueError(f"no closed-loop evaluation for task {ep.task!r}")
    return EvalEpisode(key=key, house=world.index, episode=episode, task=ep.task,
                       expert_actions=[int(a) for a in ep.actions], expert_states=[int(s) for s in ep.states], start=start,
                       goal=goal, dist=dist, expert_cost=int(dist[start]), goal_object=goal_object, return_start=return_start,
                       meta=dict(ep.meta))


def split_episodes(settings: Any, split: str, task: str, episodes: int | None = None
                   ) -> Iterator[tuple[HouseWorld, list[EvalEpisode]]]:
    """The first ``episodes`` (all when None) ``task`` episodes of ``split``, in (house, episode)
    order, grouped by house: one (world, its episodes) at a time, so a large split is never held whole."""
    if task not in EVAL_TASKS:
        raise OptionError(f"--task: expected one of {', '.join(EVAL_TASKS)}, got {task!r}")
    if task not in settings.tasks:
        raise UserError(f"--task: the dataset was made without {task!r} episodes (its tasks: {', '.join(settings.tasks)})")
    if split not in settings.house_ranges:
        raise OptionError(f"--split: expected one of {', '.join(settings.house_ranges)}, got {split!r}")
    if episodes is not None and episodes < 1:
        raise OptionError(f"--episodes must be >= 1, got {episodes}")
    return _split_episodes(settings, split, task, episodes)  # options checked now, houses built lazily


def _split_episodes(settings: Any, split: str, task: str, episodes: int | None) -> Iterator[tuple[HouseWorld, list[EvalEpisode]]]:
    lo, hi = settings.house_ranges[split]
    left = (hi - lo) * settings.episodes_per_house if episodes is None else episodes
    for index in range(lo, hi):
        if left <= 0:
            return
        world = _build_house(settings, index)
        eps = [_episode(settings, world, task, e) for e in range(min(settings.episodes_per_house, left))]
        left -= len(eps)
        yield world, eps


def count_split_episodes(settings: Any, split: str) -> int:
    lo, hi = settings.house_ranges[split]
    return (hi - lo) * settings.episodes_per_house
