"""`Agent`: compressor -> (optional goal fusion) -> GRU belief, over padded episodes."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import torch
from torch import Tensor, nn

from embodied_aux.models.action_embedding import PrevActionEmbedding
from embodied_aux.models.compressor import Compressor
from embodied_aux.models.fusion import GoalFusion
from embodied_aux.models.state_encoder import StateEncoder

#: ``goal_fn(obs, mask) -> (goal [B, T, g], info)``: how a goal-supplying objective plugs in.
GoalFn = Callable[[Tensor, Tensor], "tuple[Tensor, dict[str, Any]]"]


@dataclass
class AgentOutput:
    """Everything an objective may read after one forward pass of the agent.

    Attributes:
        features: V, backbone features [B, T, C, 7, 7] (no gradient: the backbone is frozen).
        obs: O, compressor output [B, T, 32, 7, 7]; zero at padded steps.
        fused_obs: O', the visual GRU input after goal fusion [B, T, 32, 7, 7] (``obs`` when no goal);
            with a previous-action embedding the GRU reads it concatenated with that embedding.
        beliefs: B, GRU output [B, T, hidden]; zero at padded steps.
        lengths: long [B].
        mask: bool [B, T].
        goal: [B, T, g] or None, the goal the objective supplied.
        goal_info: whatever the objective's goal function returned beside the goal.
    """

    features: Tensor
    obs: Tensor
    fused_obs: Tensor
    beliefs: Tensor
    lengths: Tensor
    mask: Tensor
    goal: Tensor | None = None
    goal_info: dict[str, Any] = field(default_factory=dict)

    @property
    def obs_flat(self) -> Tensor:
        """O flattened: [B, T, 32 * 49] (1568)."""
        return self.obs.flatten(2)

    @property
    def belief_end(self) -> Tensor:
        """B_end, the belief at each episode's last real step: [B, hidden]."""
        idx = (self.lengths - 1).clamp(min=0).to(self.beliefs.device)
        return self.beliefs[torch.arange(self.beliefs.shape[0], device=self.beliefs.device), idx]


class Agent(nn.Module):
    """The shared agent backbone of DESIGN.md (after EmbCLIP): compressor, goal fusion, GRU.

    The frozen visual backbone is *not* part of the agent: callers pass its features, so the same
    agent trains on raw frames or on precomputed features.

    Args:
        in_channels: channels C of the backbone features [C, 7, 7].
        goal_dim: size of the goal embedding an objective supplies; 0 means no goal fusion.
        hidden_size: GRU hidden size (512).
        obs_channels: channels of O (32; O flattened is 1568).
        grid: spatial size of the feature map (7).
        residual_fusion: goal fusion as a zero-initialised residual on O (see `GoalFusion`).
        prev_action_embed: size of a learnt embedding of the previous action a_{t-1} that the GRU
            reads beside O' (ProcTHOR-RL's ``add_prev_actions_embedding``, size 6: GRU 1574->512);
            0 gives the plain 1568-d input. Step 0 of every episode reads a null token, so the
            belief B_t depends on a_0..a_{t-1} only, never on a_t. Objectives still see O
            without it (``obs`` / ``obs_flat``), as AllenAct's ``obs_embeds`` exclude it.

    >>> import torch
    >>> agent = Agent(in_channels=16, hidden_size=8)
    >>> out = agent(torch.zeros(2, 4, 16, 7, 7), torch.tensor([4, 1]))
    >>> out.beliefs.shape, out.obs_flat.shape
    (torch.Size([2, 4, 8]), torch.Size([2, 4, 1568]))
    """

    def __init__(self, in_channels: int, goal_dim: int = 0, hidden_size: int = 512, obs_channels: int = 32, grid: int = 7,
                 residual_fusion: bool = False, prev_action_embed: int = 0) -> None:
        super().__init__()
        if prev_action_embed < 0:
            raise ValueError(f"prev_action_embed must be >= 0, got {prev_action_embed!r}")
        self.in_channels = in_channels
        self.goal_dim = goal_dim
        self.hidden_size = hidden_size
        self.prev_action_embed = prev_action_embed
        self.obs_dim = obs_channels * grid * grid
        self.compressor = Compressor(in_channels, out_channels=obs_channels)
        self.goal_fusion = GoalFusion(goal_dim, obs_channels, residual=residual_fusion) if goal_dim > 0 else None
        self.action_embedding = PrevActionEmbedding(prev_action_embed) if prev_action_embed > 0 else None
        self.state_encoder = StateEncoder(self.obs_dim + prev_action_embed, hidden_size)

    def state_modules(self) -> list[nn.Module]:
        """The modules that make the belief from O' (what a frozen probe keeps from pretraining)."""
        return [m for m in (self.compressor, self.action_embedding, self.state_encoder) if m is not None]

    def compress(self, features: Tensor, mask: Tensor) -> Tensor:
        """V [B, T, C, 7, 7] -> O [B, T, 32, 7, 7], zeroed at padded steps."""
        b, t = features.shape[:2]
        obs = self.compressor(features.flatten(0, 1)).unflatten(0, (b, t))
        return obs * mask[:, :, None, None, None].to(obs.dtype)

    def fuse(self, obs: Tensor, goal: Tensor, mask: Tensor) -> Tensor:
        """O [B, T, 32, 7, 7] and goal [B, T, g] -> O' [B, T, 32, 7, 7] through ``goal_fusion``."""
        if self.goal_fusion is None:
            raise ValueError("this agent was built with goal_dim=0 and has no goal fusion")
        b, t = obs.shape[:2]
        fused = self.goal_fusion(obs.flatten(0, 1), goal.flatten(0, 1)).unflatten(0, (b, t))
        return fused * mask[:, :, None, None, None].to(fused.dtype)

    def forward(self, features: Tensor, lengths: Tensor, mask: Tensor | None = None, goal_fn: GoalFn | None = None,
                actions: Tensor | None = None) -> AgentOutput:
        """V [B, T, C, 7, 7] -> beliefs. ``actions`` (a_t, long [B, T]) is needed with a previous-action embedding."""
        if mask is None:
            mask = torch.arange(features.shape[1], device=features.device)[None, :] < lengths.to(features.device)[:, None]
        obs = self.compress(features, mask)
        goal, info = None, {}
        fused = obs
        if goal_fn is not None:
            goal, info = goal_fn(obs, mask)
            fused = self.fuse(obs, goal, mask)
        gru_in = fused.flatten(2)
        if self.action_embedding is not None:
            if actions is None:
                raise ValueError(f"this agent embeds the previous action (prev_action_embed={self.prev_action_embed}); pass actions")
            gru_in = torch.cat([gru_in, self.action_embedding(actions, mask).to(gru_in.dtype)], dim=-1)
        beliefs = self.state_encoder(gru_in, lengths)
        return AgentOutput(features=features, obs=obs, fused_obs=fused, beliefs=beliefs, lengths=lengths, mask=mask, goal=goal, goal_info=info)
