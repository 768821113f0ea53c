"""`PrevActionEmbedding`: a learnt embedding of the previous action a_{t-1}, a null token at t = 0."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from embodied_aux.data.schema import NUM_ACTIONS

#: the default embedding size: ProcTHOR-RL's ``add_prev_actions_embedding`` (GRU 1568 + 6 -> 512)
PREV_ACTION_EMBED = 6


class PrevActionEmbedding(nn.Module):
    """actions a_t [B, T] -> embed(a_{t-1}) [B, T, embed_dim] (AllenAct's ``FeatureEmbedding`` with a null token).

    Index 0 is the null token read at step 0 (and at padded steps, whose output is zeroed), so
    the output at t depends on a_0..a_{t-1} only: a recurrent model reading it never sees the
    action it is asked to predict. Padding values (``PAD_ACTION`` or any other) never matter.

    >>> emb = PrevActionEmbedding(6)
    >>> out = emb(torch.tensor([[0, 3, 7]]), torch.tensor([[True, True, True]]))
    >>> out.shape, torch.equal(out[0, 0], emb.embedding.weight[0]), torch.equal(out[0, 2], emb.embedding.weight[3 + 1])
    (torch.Size([1, 3, 6]), True, True)
    """

    def __init__(self, embed_dim: int, num_actions: int = NUM_ACTIONS) -> None:
        super().__init__()
        if embed_dim < 1:
            raise ValueError(f"embed_dim must be >= 1, got {embed_dim!r}")
        self.embed_dim = embed_dim
        self.num_actions = num_actions
        self.embedding = nn.Embedding(num_actions + 1, embed_dim)

    def forward(self, actions: Tensor, mask: Tensor) -> Tensor:
        actions = actions.to(mask.device)
        valid = mask & (actions >= 0) & (actions < self.num_actions)
        index = torch.where(valid, actions + 1, torch.zeros_like(actions))
        prev = torch.cat([torch.zeros_like(index[:, :1]), index[:, :-1]], dim=1)
        return self.embedding(prev) * mask[:, :, None].to(self.embedding.weight.dtype)

    def previous(self, prev_action: Tensor) -> Tensor:
        """embed(a_{t-1}) for one step of live episodes: prev_action long [B], -1 at t = 0 (null token) -> [B, embed_dim].

        The single-step form of `forward`, for rollouts that choose a_t only after embedding a_{t-1}.
        """
        valid = (prev_action >= 0) & (prev_action < self.num_actions)
        return self.embedding(torch.where(valid, prev_action + 1, torch.zeros_like(prev_action)))
