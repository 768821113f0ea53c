"""Batched closed-loop rollouts in the embedded simulator, and their scoring.

All episodes of a batch advance together, one action per step: the live episodes' frames are
rendered per house (`Renderer.render` takes a batch of poses), the policy chooses an action for
each at once (the probe: one backbone + GRU step for the whole batch), and the simulator applies
them on the pose graph (``Navigator.trans``: a blocked move leaves the pose unchanged, counted as
a collision). An episode ends at ``done`` (a success when its state is a success state) or after
``max_steps`` actions without it (a failure). Nothing here depends on the batch's composition,
so the same seed gives the same rollouts.
"""
from __future__ import annotations

import time
from typing import Any, Iterable, Sequence

import numpy as np

from embodied_aux.data.schema import DONE, Action
from embodied_aux.evaluate.episodes import EvalEpisode, HouseWorld
from embodied_aux.evaluate.policies import Policy
from embodied_aux.evaluate.result import EpisodeOutcome
from embodied_aux.evaluate.settings import DEFAULT_BATCH_EPISODES
from embodied_aux.sim.nav import ACTION_COSTS

__all__ = ["DEFAULT_BATCH_EPISODES", "rollout", "rollout_batch", "spl"]

_MOVES = (int(Action.MOVE_AHEAD), int(Action.MOVE_BACK))


def spl(success: bool, path_cost: int, expert_cost: int) -> float:
    """Success weighted by (normalised inverse) path length, Anderson et al. 2018, in planner costs.

    >>> spl(True, 12, 12), spl(True, 24, 12), spl(False, 12, 12), spl(True, 0, 0)
    (1.0, 0.5, 0.0, 1.0)
    """
    if not success:
        return 0.0
    if expert_cost <= 0:
        return 1.0
    return float(expert_cost / max(path_cost, expert_cost))


def rollout_batch(episodes: Sequence[EvalEpisode], worlds: dict[int, HouseWorld], policy: Policy, max_steps: int,
                  bar: Any = None) -> tuple[list[EpisodeOutcome], int]:
    """Roll out one batch of episodes together; returns their outcomes and the frames rendered."""
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    n = len(episodes)
    state = np.array([ep.start for ep in episodes], dtype=np.int64)
    house = np.array([ep.house for ep in episodes], dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    collisions = np.zeros(n, dtype=np.int64)
    cost = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    ended = ["max_steps"] * n
    frames_rendered = 0
    credited = 0  # whole episodes' worth shown on the bar: a running one counts steps / max_steps, an ended one 1
    policy.begin(episodes, worlds)
    while alive.any():
        idx = np.flatnonzero(alive)
        frames = None
        if policy.needs_frames:
            first = worlds[int(house[idx[0]])].renderer
            frames = np.empty((len(idx), first.h, first.w, 3), dtype=np.uint8)
            for h in np.unique(house[idx]).tolist():
                sel = house[idx] == h
                frames[sel] = worlds[h].render(state[idx[sel]])
            frames_rendered += len(idx)
        actions = np.asarray(policy.act(idx, state[idx], frames), dtype=np.int64)
        for i, a in zip(idx.tolist(), actions.tolist()):
            ep = episodes[i]
            steps[i] += 1
            if a == DONE:
                success[i] = bool(ep.goal[state[i]])
                alive[i] = False
                ended[i] = "done"
                continue
            if not 0 <= a < len(ACTION_COSTS):
                raise ValueError(f"policy {policy.name!r} chose action {a} (expected a move action or done)")
            nxt = int(worlds[ep.house].nav.trans[state[i], a])
            if a in _MOVES and nxt == state[i]:
                collisions[i] += 1
            cost[i] += int(ACTION_COSTS[a])
            state[i] = nxt
            if steps[i] >= max_steps:
                alive[i] = False
        if bar is not None:  # moves every step, not only when episodes end (a policy that never says done ends at max_steps)
            share = int(np.where(alive, steps / max_steps, 1.0).sum())
            bar.update(share - credited)
            credited = share
    if bar is not None:
        bar.update(n - credited)
    outcomes = [EpisodeOutcome(key=ep.key, house=ep.house, episode=ep.episode, success=bool(success[i]),
                               spl=spl(bool(success[i]), int(cost[i]), ep.expert_cost), steps=int(steps[i]),
                               collisions=int(collisions[i]), path_cost=int(cost[i]), expert_cost=int(ep.expert_cost),
                               ended=ended[i])
                for i, ep in enumerate(episodes)]
    return outcomes, frames_rendered


def rollout(houses: Iterable[tuple[HouseWorld, list[EvalEpisode]]], policy: Policy, max_steps: int, *,
            batch_episodes: int = DEFAULT_BATCH_EPISODES, total: int | None = None, progress: bool = True
            ) -> tuple[list[EpisodeOutcome], dict[str, Any]]:
    """Roll out every episode of ``houses`` (from `split_episodes`), ``batch_episodes`` at a time.

    Returns the outcomes in (house, episode) order and ``{"frames", "wall_time_s"}``. The bar
    (`embodied_aux.progress.progress_bar`: a bar on a terminal, a line every few seconds in a log)
    counts episodes' worth of work and moves during a batch, not only when its episodes end: a
    running episode counts as the share of ``max_steps`` it has used, so the time left it shows is
    an upper bound.
    """
    from embodied_aux.progress import progress_bar

    start = time.perf_counter()
    outcomes: list[EpisodeOutcome] = []
    frames = 0
    bar = progress_bar(enabled=progress, total=total, unit="episode", desc=f"evaluate {policy.name}")
    try:
        batch: list[EvalEpisode] = []
        worlds: dict[int, HouseWorld] = {}

        def flush() -> None:
            nonlocal frames, batch, worlds
            if batch:
                out, f = rollout_batch(batch, worlds, policy, max_steps, bar)
                outcomes.extend(out)
                frames += f
            batch, worlds = [], {}

        for world, eps in houses:
            for ep in eps:
                if len(batch) >= batch_episodes:
                    flush()
                batch.append(ep)
                worlds[world.index] = world
        flush()
    finally:
        bar.close()
    return outcomes, {"frames": frames, "wall_time_s": round(time.perf_counter() - start, 3)}
