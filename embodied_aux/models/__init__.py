"""Plain torch modules of the agent (no Lightning here): compressor, goal fusion, previous-action
embedding, GRU, agent, and the batched GRU rollout objectives share."""
from __future__ import annotations

from embodied_aux.models.action_embedding import PREV_ACTION_EMBED, PrevActionEmbedding
from embodied_aux.models.agent import Agent, AgentOutput, GoalFn
from embodied_aux.models.compressor import Compressor
from embodied_aux.models.fusion import GoalFusion
from embodied_aux.models.rollout import PackedRollout, gru_rollout
from embodied_aux.models.state_encoder import StateEncoder

__all__ = ["PREV_ACTION_EMBED", "Agent", "AgentOutput", "Compressor", "GoalFn", "GoalFusion", "PackedRollout", "PrevActionEmbedding",
           "StateEncoder", "gru_rollout"]
