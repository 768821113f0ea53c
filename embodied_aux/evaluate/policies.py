"""Policies a closed-loop rollout can run, all batched over the live episodes of one rollout.

A policy sees, at each step, the indices of the episodes still running, their current states and
(when ``needs_frames``) their first-person frames, and returns one action per episode. ``begin``
is called once per batch of episodes before the first step.

- `ProbePolicy`: the trained probe (frozen backbone, compressor, previous-action embedding and GRU
  from pretraining; trained goal encoder, goal fusion and readout), stepped one frame at a time
  with its GRU state carried, exactly the computation `ProbeNet.forward` does over a whole
  episode (tested). ``first_action`` executes the first action of the argmax plan every step;
  ``plan`` executes the whole k-step plan open-loop, then plans again (the GRU still reads every
  frame meanwhile, as it did in training). For LeaveAndReturn it first reads the expert's first
  phase: the goal G is built from it by the probe's own goal encoder, and the belief has read it
  with G fused, as in the probe.
- `ExpertPolicy`: the expert planner from wherever the agent is (success 1, SPL 1 by construction).
- `RandomPolicy`: uniform over the six move actions and ``done``, seeded per episode.
- `MoveAheadPolicy`: ``move_ahead`` forever (the probe's ``move_ahead`` baseline run closed-loop:
  it never stops, so it never succeeds).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor

from embodied_aux.data.schema import DONE, MOVE_ACTIONS, TASKS, Action
from embodied_aux.evaluate.episodes import EvalEpisode, HouseWorld
from embodied_aux.evaluate.settings import POLICIES, Mode
from embodied_aux.sim.nav import ACTION_COSTS

__all__ = ["ExpertPolicy", "MoveAheadPolicy", "Policy", "ProbePolicy", "RandomPolicy", "expert_action", "POLICIES"]



class Policy:
    """Base class: ``begin`` once per batch, then ``act`` every step for the live episodes."""

    name = "policy"
    needs_frames = False

    def begin(self, episodes: Sequence[EvalEpisode], worlds: dict[int, HouseWorld]) -> None:
        self.episodes, self.worlds = list(episodes), worlds

    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        raise NotImplementedError


def expert_action(nav: Any, dist: np.ndarray, state: int) -> int:
    """The expert's next action from ``state`` down the cost field ``dist`` (``done`` at a goal):
    the same tie-break as `Navigator.path`, so from the start it replays the recorded episode."""
    d = int(dist[state])
    if d == 0:
        return DONE
    if d < 0:  # cannot happen from a state the expert reached; stop rather than wander
        return DONE
    nxt = nav.trans[state]
    return int(np.flatnonzero((dist[nxt] >= 0) & (dist[nxt] + ACTION_COSTS == d))[0])


class ExpertPolicy(Policy):
    name = "expert"

    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        out = np.empty(len(idx), dtype=np.int64)
        for j, (i, s) in enumerate(zip(idx.tolist(), states.tolist())):
            ep = self.episodes[i]
            out[j] = expert_action(self.worlds[ep.house].nav, ep.dist, s)
        return out


class MoveAheadPolicy(Policy):
    name = "move_ahead"

    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        return np.full(len(idx), int(Action.MOVE_AHEAD), dtype=np.int64)


class RandomPolicy(Policy):
    """Uniform over the six move actions and ``done``; one generator per episode, seeded by
    (seed, house, task, episode), so a rollout does not depend on how episodes are batched."""

    name = "random"
    CHOICES = np.array([*MOVE_ACTIONS, DONE], dtype=np.int64)

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)

    def begin(self, episodes: Sequence[EvalEpisode], worlds: dict[int, HouseWorld]) -> None:
        super().begin(episodes, worlds)
        self.rngs = [np.random.default_rng([self.seed, ep.house, TASKS.index(ep.task), ep.episode]) for ep in self.episodes]

    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        return np.array([self.CHOICES[int(self.rngs[i].integers(len(self.CHOICES)))] for i in idx.tolist()], dtype=np.int64)


class ProbePolicy(Policy):
    """A trained probe run step by step (see the module docstring).

    Args:
        module: a `ProbeModule` (`load_probe_module` rebuilds one from a probe run's checkpoint).
        mode: ``first_action`` or ``plan``.
        device: where the networks run.
    """

    name = "probe"
    needs_frames = True

    def __init__(self, module: Any, mode: Mode = "first_action", device: str | torch.device = "cpu") -> None:
        if mode not in ("first_action", "plan"):
            raise ValueError(f"mode must be 'first_action' or 'plan', got {mode!r}")
        self.device = torch.device(device)
        self.module = module.to(self.device).eval()
        self.net = module.net
        self.backbone = module.backbone
        self.task = self.net.task
        self.mode = mode
        self.units = self.net.vocab.units

    @torch.no_grad()
    def features(self, frames: np.ndarray) -> Tensor:
        """Backbone features V [N, C, 7, 7] of uint8 frames [N, H, W, 3]."""
        return self.backbone(torch.from_numpy(np.ascontiguousarray(frames)).to(self.device)).float()

    @torch.no_grad()
    def begin(self, episodes: Sequence[EvalEpisode], worlds: dict[int, HouseWorld]) -> None:
        super().begin(episodes, worlds)
        n, agent = len(self.episodes), self.net.agent
        bad = [ep.key for ep in self.episodes if ep.task != self.task]
        if bad:
            raise ValueError(f"a {self.task} probe cannot run {bad[0]} (another task)")
        self.h = torch.zeros(n, agent.hidden_size, device=self.device)
        self.prev = torch.full((n,), -1, dtype=torch.long, device=self.device)
        self.queue: list[list[int]] = [[] for _ in range(n)]
        if self.task == "objectnav":
            goal_object = torch.tensor([int(ep.goal_object) for ep in self.episodes], device=self.device)  # type: ignore[arg-type]
            self.goal = self.net.goal_encoder(goal_object)
        else:
            self._read_first_phase()

    def _read_first_phase(self) -> None:
        """LeaveAndReturn: G from the expert's first phase (the probe's own goal encoder, on the
        same inputs as in training), and the belief after reading it with G fused."""
        agent, n = self.net.agent, len(self.episodes)
        rs = [int(ep.return_start or 0) for ep in self.episodes]
        t1 = max(max(r, 1) for r in rs)
        feats = torch.zeros(n, t1, agent.in_channels, 7, 7, device=self.device)
        actions = torch.zeros(n, t1, dtype=torch.long, device=self.device)
        for house in sorted({ep.house for ep in self.episodes}):
            rows = [i for i, ep in enumerate(self.episodes) if ep.house == house]
            states = np.concatenate([self.episodes[i].expert_states[:max(rs[i], 1)] for i in rows])
            v = self.features(self.worlds[house].render(states))
            at = 0
            for i in rows:
                m = max(rs[i], 1)
                feats[i, :m] = v[at:at + m]
                actions[i, :m] = torch.tensor(self.episodes[i].expert_actions[:m], device=self.device)
                at += m
        first = torch.tensor([max(r, 1) for r in rs], device=self.device)
        lengths = torch.tensor([len(ep.expert_actions) for ep in self.episodes], device=self.device)
        mask = torch.arange(t1, device=self.device)[None, :] < first[:, None]
        obs = agent.compress(feats, mask)
        goal = self.net.goal(obs, lengths, None, torch.tensor(rs, device=self.device), actions)
        out = agent(feats, first, mask, lambda o, m: (goal[:, None, :].expand(-1, o.shape[1], -1), {}), actions=actions)
        phase1 = torch.tensor([r > 0 for r in rs], device=self.device)
        self.goal = goal
        self.h = torch.where(phase1[:, None], out.belief_end, torch.zeros_like(out.belief_end))
        last = actions[torch.arange(n, device=self.device), (first - 1)]
        self.prev = torch.where(phase1, last, torch.full_like(last, -1))

    @torch.no_grad()
    def step_logits(self, idx: np.ndarray, frames: np.ndarray) -> Tensor:
        """Read one frame per live episode, advance their GRU states: readout logits [N, vocab]."""
        agent = self.net.agent
        rows = torch.from_numpy(np.asarray(idx, dtype=np.int64)).to(self.device)
        obs = agent.compressor(self.features(frames))
        fused = agent.goal_fusion(obs, self.goal[rows]) if agent.goal_fusion is not None else obs
        x = fused.flatten(1)
        if agent.action_embedding is not None:
            x = torch.cat([x, agent.action_embedding.previous(self.prev[rows]).to(x.dtype)], dim=-1)
        h = agent.state_encoder.step(x, self.h[rows])
        self.h[rows] = h
        return self.net.readout(h)

    @torch.no_grad()
    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        if frames is None:
            raise ValueError("the probe policy needs frames")
        plans = self.step_logits(idx, frames).argmax(-1).tolist()
        out = np.empty(len(idx), dtype=np.int64)
        for j, i in enumerate(idx.tolist()):
            if not self.queue[i]:
                plan = self.units[plans[j]]
                self.queue[i] = list(plan) if self.mode == "plan" else [plan[0]]
            out[j] = self.queue[i].pop(0)
        self.prev[torch.from_numpy(np.asarray(idx, dtype=np.int64)).to(self.device)] = torch.from_numpy(out).to(self.device)
        return out
