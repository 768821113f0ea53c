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
        """V [B, T, C, 7, 7] -> O [B, T, 32, 7, 7], zeroed at padded steps (computed on real steps only)."""
        return _scatter(self._compress_rows(features, mask), mask)

    def _compress_rows(self, features: Tensor, mask: Tensor) -> Tensor:
        """O of the real steps [N, 32, 7, 7], batch-major (``x[mask]`` order), never computed for padding.

        V's real steps are gathered in one channels-last copy and compressed in one call. Running
        the compressor per episode on views of the padded tensor avoids that copy and was faster
        with one thread, but with two threads oneDNN spent seconds on the ~34 differently shaped
        small convolutions (docs/performance.md), so one call it is. Wide features (C >= 512, such
        as CLIP's 2048 channels) are the exception: there the copy costs more than the convolution,
        and the first convolution reads each episode's slab in place as one matmul
        (`Compressor.forward_padded`).
        """
        if self.compressor.reads_in_place(features):
            lengths = mask.sum(1)
            if bool((mask == (torch.arange(mask.shape[1], device=mask.device)[None, :] < lengths[:, None])).all()):
                return self.compressor.forward_padded(features, lengths.tolist())
        return self.compressor(_gather(features, mask))

    def fuse(self, obs: Tensor, goal: Tensor, mask: Tensor) -> Tensor:
        """O [B, T, 32, 7, 7] and goal [B, T, g] -> O' [B, T, 32, 7, 7] through ``goal_fusion``."""
        return _scatter(self._fuse_rows(obs[mask], goal[mask]), mask)

    def _fuse_rows(self, obs_rows: Tensor, goal_rows: Tensor) -> Tensor:
        if self.goal_fusion is None:
            raise ValueError("this agent was built with goal_dim=0 and has no goal fusion")
        return self.goal_fusion(obs_rows, goal_rows)

    def forward(self, features: Tensor, lengths: Tensor, mask: Tensor | None = None, goal_fn: GoalFn | None = None,
                actions: Tensor | None = None) -> AgentOutput:
        """V [B, T, C, 7, 7] -> beliefs. ``actions`` (a_t, long [B, T]) is needed with a previous-action embedding.

        Compressor, fusion and GRU run on the real steps only (``x[mask]``, batch-major rows);
        the padded tensors in the output are zero at padded steps.
        """
        if mask is None:
            mask = torch.arange(features.shape[1], device=features.device)[None, :] < lengths.to(features.device)[:, None]
        obs_rows = self._compress_rows(features, mask)
        obs = _scatter(obs_rows, mask)
        goal, info = None, {}
        fused, fused_rows = obs, obs_rows
        if goal_fn is not None:
            goal, info = goal_fn(obs, mask)
            fused_rows = self._fuse_rows(obs_rows, goal[mask])
            fused = _scatter(fused_rows, mask)
        gru_rows: Tensor | tuple[Tensor, Tensor] = fused_rows.flatten(1)
        if self.action_embedding is not None:
            if actions is None:
                raise ValueError(f"this agent embeds the previous action (prev_action_embed={self.prev_action_embed}); pass actions")
            prev = self.action_embedding(actions, mask)[mask]
            # as column blocks: a frozen embedding beside a trained fusion (a probe) gets no gradient
            gru_rows = (gru_rows, prev.to(gru_rows.dtype))
        beliefs = _scatter(self.state_encoder.forward_rows(gru_rows, lengths), mask)
        return AgentOutput(features=features, obs=obs, fused_obs=fused, beliefs=beliefs, lengths=lengths, mask=mask, goal=goal, goal_info=info)


def _gather(padded: Tensor, mask: Tensor) -> Tensor:
    """Padded [B, T, ...] -> its real-step rows [N, ...] (batch-major), keeping a channels-last layout.

    ``index_select`` on the flattened view copies whole rows in their memory order, so features
    that arrive channels-last (`TrajectoryBatch.collate` writes them so) stay channels-last for the
    compressor at the cost of one memcpy; boolean indexing would be slower and return NCHW.
    """
    index = mask.flatten().nonzero().squeeze(1)
    flat = padded.flatten(0, 1)
    if flat.dim() == 4:  # [BT, C, H, W]: gather in channels-last memory order, a plain row copy when it is so already
        return flat.permute(0, 2, 3, 1).index_select(0, index).permute(0, 3, 1, 2)
    return flat.index_select(0, index)


def _scatter(rows: Tensor, mask: Tensor) -> Tensor:
    """Real-step rows [N, ...] (batch-major, ``x[mask]`` order) -> padded [B, T, ...], zero at padded steps."""
    return rows.new_zeros((*mask.shape, *rows.shape[1:])).index_put((mask,), rows)
