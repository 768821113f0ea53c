"""The probe network (plain torch, no Lightning): frozen compressor + GRU, new goal path and readout.

After Li & Weihs 2023 ("Downstream evaluation", Agent): the pretrained compressor and GRU state
encoder are frozen; a new goal encoder, a new goal/observation fusion and a linear readout into the
k-step vocabulary are trained with softmax cross-entropy. With ``end_to_end`` nothing is frozen and
every module starts from random weights (the study's upper bound).

Goal encoders (both give G in R^32, fused into O at every step by `GoalFusion`):

- ``objectnav``: a learnable 32-d embedding per object type (``dataset.json``'s ``object_types``).
- ``leave_and_return``: an auxiliary GRU of the state encoder's shape reads the observation
  embeddings O_0..O_{r-1} of the first phase (r = ``return_start``), beside its own embedding of
  the previous actions when the agent has one (the state encoder's input), and its final state is
  mapped linearly to G. Return-phase frames and actions never reach it (the input is cut at r
  before the GRU). G is fused at every step, also in the first phase: the scored steps (t >= r)
  only ever see G built from frames in their past, so nothing leaks from the future.
"""
from __future__ import annotations

from typing import Any, Literal

import torch
from torch import Tensor, nn

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.models import PREV_ACTION_EMBED, Agent, AgentOutput, PrevActionEmbedding, StateEncoder
from embodied_aux.probe.vocab import KStepVocab

GOAL_DIM = 32
ProbeTask = Literal[PROBE_TASKS]  # type: ignore[valid-type]  # the names live in artifacts only

__all__ = ["GOAL_DIM", "ObjectGoalEncoder", "ProbeNet", "ReturnGoalEncoder"]


class ObjectGoalEncoder(nn.Module):
    """ObjectNav goal: a learnable ``goal_dim`` embedding per object type.

    >>> enc = ObjectGoalEncoder(num_object_types=5)
    >>> enc(torch.tensor([0, 4])).shape
    torch.Size([2, 32])
    """

    def __init__(self, num_object_types: int, goal_dim: int = GOAL_DIM) -> None:
        super().__init__()
        if num_object_types < 1:
            raise ValueError(f"num_object_types must be >= 1, got {num_object_types!r}")
        self.num_object_types = num_object_types
        self.embedding = nn.Embedding(num_object_types, goal_dim)

    def forward(self, goal_object: Tensor) -> Tensor:
        """goal_object long [B] -> G [B, goal_dim]."""
        if bool((goal_object < 0).any()) or bool((goal_object >= self.num_object_types).any()):
            raise ValueError(f"goal_object out of range 0..{self.num_object_types - 1}: {goal_object.tolist()}")
        return self.embedding(goal_object)


class ReturnGoalEncoder(nn.Module):
    """LeaveAndReturn goal: aux GRU (state encoder's shape) over the first phase, final state -> G.

    It reads what the agent's state encoder reads at each first-phase step: O_t and, when the agent
    embeds previous actions, its own (new, trained) embedding of a_{t-1}, so the path from A to B
    is available as the agent experienced it. Episodes whose ``return_start`` is 0 read their
    first frame only (a GRU needs one step).

    >>> enc = ReturnGoalEncoder(obs_dim=1568, hidden_size=8, prev_action_embed=6)
    >>> acts = torch.zeros(2, 5, dtype=torch.long)
    >>> enc(torch.zeros(2, 5, 32, 7, 7), torch.tensor([3, 1]), torch.tensor([5, 4]), acts).shape
    torch.Size([2, 32])
    """

    def __init__(self, obs_dim: int = 1568, hidden_size: int = 512, goal_dim: int = GOAL_DIM, prev_action_embed: int = 0) -> None:
        super().__init__()
        self.action_embedding = PrevActionEmbedding(prev_action_embed) if prev_action_embed > 0 else None
        self.encoder = StateEncoder(obs_dim + prev_action_embed, hidden_size)
        self.proj = nn.Linear(hidden_size, goal_dim)

    def forward(self, obs: Tensor, return_start: Tensor, lengths: Tensor, actions: Tensor | None = None) -> Tensor:
        """obs O [B, T, 32, 7, 7], return_start [B], lengths [B], actions a_t [B, T] -> G [B, goal_dim]."""
        first = torch.minimum(return_start.clamp(min=1), lengths.to(return_start.device)).to(torch.long)
        t1 = int(first.max())
        # return-phase frames and actions are cut off here, before the GRU
        inputs: Tensor | tuple[Tensor, Tensor] = obs[:, :t1].flatten(2)
        if self.action_embedding is not None:
            if actions is None:
                raise ValueError("this goal encoder embeds the previous action; pass actions")
            phase1 = torch.arange(t1, device=first.device)[None, :] < first[:, None]
            prev = self.action_embedding(actions[:, :t1].to(first.device), phase1)
            # as column blocks: under a frozen compressor only the embedding's 6 columns get a
            # gradient, not all 1574 of the GRU's input (StateEncoder / input_projection)
            inputs = (inputs, prev.to(device=inputs.device, dtype=inputs.dtype))
        return self.proj(self.encoder.final(inputs, first))


class ProbeNet(nn.Module):
    """Agent (compressor, new goal fusion, GRU) + goal encoder + linear k-step readout.

    Args:
        task: ``objectnav`` or ``leave_and_return`` (chooses the goal encoder).
        in_channels: backbone feature channels C.
        hidden_size: GRU size (must match a pretrained checkpoint).
        num_object_types: ObjectNav embedding table size (from ``dataset.json``).
        k: plan horizon of the readout.
        prev_action_embed: the agent's previous-action embedding size (must match a pretrained
            checkpoint; the embedding is frozen with the GRU, as it is part of the GRU's input).

    >>> net = ProbeNet("objectnav", in_channels=8, hidden_size=16, num_object_types=3)
    >>> logits, _ = net(torch.zeros(2, 4, 8, 7, 7), torch.tensor([4, 2]), goal_object=torch.tensor([0, 2]),
    ...                 actions=torch.zeros(2, 4, dtype=torch.long))
    >>> logits.shape
    torch.Size([2, 4, 259])
    """

    def __init__(self, task: ProbeTask, in_channels: int, hidden_size: int = 512, num_object_types: int = 1, k: int = 3,
                 prev_action_embed: int = PREV_ACTION_EMBED) -> None:
        super().__init__()
        if task not in PROBE_TASKS:
            raise ValueError(f"task must be one of {', '.join(PROBE_TASKS)}, got {task!r}")
        self.task = task
        self.vocab = KStepVocab(k)
        # Residual, zero-initialised fusion: the frozen GRU first sees exactly the O it was pretrained
        # on, and the goal's contribution is learnt on top. With the plain fusion the probe starts
        # from out-of-distribution GRU inputs and, on `small` with 50K probe frames, never left the
        # move_ahead solution (ObjectNav acc3 0.389 vs 0.466 with the residual form; docs/probe.md).
        self.agent = Agent(in_channels, goal_dim=GOAL_DIM, hidden_size=hidden_size, residual_fusion=True,
                           prev_action_embed=prev_action_embed)
        self.goal_encoder: nn.Module
        if task == "objectnav":
            self.goal_encoder = ObjectGoalEncoder(num_object_types)
        else:
            self.goal_encoder = ReturnGoalEncoder(self.agent.obs_dim, hidden_size, prev_action_embed=prev_action_embed)
        self.readout = nn.Linear(hidden_size, self.vocab.size)
        self.frozen = False

    # -- freezing --------------------------------------------------------------------------------
    def frozen_modules(self) -> list[nn.Module]:
        """The pretrained modules a frozen probe must leave untouched: compressor, previous-action
        embedding (when the agent has one) and GRU."""
        return self.agent.state_modules()

    def load_pretrained(self, pretrained: Agent) -> None:
        """Copy compressor, previous-action embedding and GRU weights from a pretrained agent (its
        goal fusion is *not* reused). Freezing is `freeze`'s, called by the probe Trainer's
        `~embodied_aux.probe.module.FreezePretrained`."""
        mine = (self.agent.in_channels, self.agent.hidden_size, self.agent.prev_action_embed)
        theirs = (pretrained.in_channels, pretrained.hidden_size, pretrained.prev_action_embed)
        if mine != theirs:
            raise ValueError(f"pretrained agent has in_channels, hidden_size, prev_action_embed = {theirs}; probe built with {mine}")
        for dst, src in zip(self.agent.state_modules(), pretrained.state_modules()):
            dst.load_state_dict(src.state_dict())

    def freeze(self) -> None:
        """No gradient for, and eval mode of, the pretrained modules (kept through ``.train()``)."""
        for m in self.frozen_modules():
            m.requires_grad_(False)
            m.eval()
        self.frozen = True

    def train(self, mode: bool = True) -> "ProbeNet":
        super().train(mode)
        if self.frozen:
            for m in self.frozen_modules():
                m.eval()
        return self

    # -- forward ---------------------------------------------------------------------------------
    def goal(self, obs: Tensor, lengths: Tensor, goal_object: Tensor | None, return_start: Tensor | None,
             actions: Tensor | None = None) -> Tensor:
        """G [B, 32] for a batch (see the module docstring)."""
        if self.task == "objectnav":
            if goal_object is None:
                raise ValueError("objectnav probe needs goal_object")
            return self.goal_encoder(goal_object.to(obs.device))
        if return_start is None:
            raise ValueError("leave_and_return probe needs return_start")
        return self.goal_encoder(obs, return_start.to(obs.device), lengths.to(obs.device), actions)

    def forward(self, features: Tensor, lengths: Tensor, mask: Tensor | None = None, goal_object: Tensor | None = None,
                return_start: Tensor | None = None, actions: Tensor | None = None) -> tuple[Tensor, AgentOutput]:
        """Backbone features V [B, T, C, 7, 7] -> (logits [B, T, vocab], agent output).

        ``actions`` (the expert's a_t) feed the previous-action embedding: the logits at step t
        depend on a_0..a_{t-1} only, so the k-step target a_t..a_{t+k-1} never leaks in.
        """

        def goal_fn(obs: Tensor, m: Tensor) -> tuple[Tensor, dict[str, Any]]:
            g = self.goal(obs, lengths, goal_object, return_start, actions)
            return g[:, None, :].expand(-1, obs.shape[1], -1), {"goal": g}

        # cuDNN refuses backward through an RNN in eval mode, and the frozen GRU is in eval mode
        # while gradients flow through it to the goal path: run RNNs without cuDNN when training.
        no_cudnn = features.is_cuda and torch.is_grad_enabled() and self.frozen
        with torch.backends.cudnn.flags(enabled=not no_cudnn):
            out = self.agent(features, lengths, mask, goal_fn, actions=actions)
        return self.readout(out.beliefs), out
