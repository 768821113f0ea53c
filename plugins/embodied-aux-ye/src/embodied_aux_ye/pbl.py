"""``pbl``: predictions of bootstrapped latents (Guo et al. 2020, as used by Ye et al. 2021)."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import AgentDims, AuxLoss, anchor_mean, check_anchor_fraction, check_range, masked_mean, sample_anchors
from embodied_aux.models import Agent, AgentOutput, Compressor, gru_rollout
from embodied_aux_ye.windows import window_mask

#: F.normalize's eps: a prediction shorter than this is divided by it instead of its norm
_EPS = 1e-12


class PBLLoss(AuxLoss):
    """PBL: a rollout from B_t over the actions predicts an EMA target encoder's embedding of O_{t+1..t+k}.

    Implements predictions of bootstrapped latents of Guo et al. (2020), "Bootstrap
    Latent-Predictive Representations for Multitask Reinforcement Learning" (ICML), in the form
    Ye et al. (2021), "Auxiliary Tasks and Exploration Enable ObjectGoal Navigation" (ICCV; code
    ``joel99/objectnav``, class ``PBL``) use beside CPC|A:

    * forward: an auxiliary GRU started from B_t reads embed(a_t) .. embed(a_{t+k-1}) and yields
      c_{t+1} .. c_{t+k}; an MLP (``hidden``) maps c_{t+j} to a unit vector that should match
      z_{t+j}, the L2-normalised embedding of V_{t+j} by the *target* compressor (no gradient):
      squared error ``||p - z||^2 = 2 - 2 cos`` over the pairs with t + j inside the episode;
    * reverse (``reverse_weight`` > 0): an MLP on the normalised online O_t predicts the detached
      belief B_t (mean squared error over the real steps), which trains the compressor directly.

    The target compressor is an exponential moving average of the agent's compressor. Its weights
    are frozen parameters of this module (so they are checkpointed and restored on resume, and
    the optimizer never sees them); :meth:`after_optimizer_step` updates them after every
    optimizer step, on every rank alike (each rank holds the same online weights after a DDP
    step, so each computes the same average). The first call copies the online compressor; until
    then the target is the online embedding, detached. Logs ``forward_loss``, ``reverse_loss``,
    ``cos`` and ``cos_h1 .. cos_hk`` (cosine between prediction and target per horizon).

    Args:
        horizon: k, how many steps ahead the rollout predicts (Ye et al. use 8).
        hidden: hidden width of both MLPs (32, as in Ye et al.).
        action_embed_dim: size of the rollout's action embedding (4, as in Ye et al.).
        ema_decay: tau in target <- tau * target + (1 - tau) * online; 0 makes the target the
            online compressor after each step (Ye et al.'s detached online target).
        reverse_weight: weight of the reverse (observation -> belief) term; 0 drops it.
        anchor_fraction: share of each episode's query steps the forward rollout starts from, in
            (0, 1]; below 1 the kept queries' terms are weighted by 1 / their inclusion
            probability, so the forward term is an unbiased estimate of the full one at about that
            share of the rollout's cost (`embodied_aux.losses.sample_anchors`). The reverse term
            always covers every real step. The metrics are the kept rows'.

    >>> from embodied_aux.losses.testing import make_agent, make_batch, build_loss, run_loss
    >>> agent = make_agent()
    >>> loss = build_loss(PBLLoss(horizon=2), agent)
    >>> result, _ = run_loss(loss, agent, make_batch((5, 1)))
    >>> sorted(result)
    ['cos', 'cos_h1', 'cos_h2', 'forward_loss', 'loss', 'reverse_loss']
    >>> loss.after_optimizer_step(agent)  # the trainer calls this after each optimizer step
    >>> bool(loss.ema_started)
    True
    """

    def __init__(self, *, horizon: int = 8, hidden: int = 32, action_embed_dim: int = 4, ema_decay: float = 0.99,
                 reverse_weight: float = 1.0, anchor_fraction: float = 1.0) -> None:
        super().__init__()
        for name, value in (("horizon", horizon), ("hidden", hidden), ("action_embed_dim", action_embed_dim)):
            check_range(name, value, 1)
        check_range("ema_decay", ema_decay, 0, 1, high_open=True)
        check_range("reverse_weight", reverse_weight, 0)
        self.horizon = horizon
        self.hidden = hidden
        self.action_embed_dim = action_embed_dim
        self.ema_decay = ema_decay
        self.reverse_weight = reverse_weight
        self.anchor_fraction = check_anchor_fraction(anchor_fraction)

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.action_embed = nn.Embedding(dims.num_actions, self.action_embed_dim)
        self.rollout = nn.GRU(self.action_embed_dim, dims.belief_dim, batch_first=True)
        self.forward_head = nn.Sequential(nn.Linear(dims.belief_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, dims.obs_dim))
        if self.reverse_weight > 0:
            self.reverse_head = nn.Sequential(nn.Linear(dims.obs_dim, self.hidden), nn.ReLU(), nn.Linear(self.hidden, dims.belief_dim))
        self.target = Compressor(dims.feature_channels, out_channels=dims.obs_channels)
        self.target.requires_grad_(False)
        self.register_buffer("ema_started", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def after_optimizer_step(self, agent: Agent) -> None:
        """target <- tau * target + (1 - tau) * online (a plain copy on the first call)."""
        online = list(agent.compressor.parameters())
        target = list(self.target.parameters())
        if len(online) != len(target) or any(o.shape != t.shape for o, t in zip(online, target)):
            raise ValueError("pbl: the agent's compressor and the target compressor differ in shape; "
                             f"online {[tuple(o.shape) for o in online]}, target {[tuple(t.shape) for t in target]}")
        # branch-free (no host sync): weight 1 copies before the first update, 1 - tau after it
        weight = torch.where(self.ema_started, 1.0 - self.ema_decay, 1.0).to(target[0].dtype)
        for t, o in zip(target, online):
            t.lerp_(o.detach().to(t.dtype), weight)
        self.ema_started.fill_(True)

    def target_embedding(self, out: AgentOutput) -> Tensor:
        """z: L2-normalised target embedding of every real step, [N, obs_dim] (no gradient)."""
        with torch.no_grad():
            online = out.obs_flat[out.mask]
            ema = self.target(out.features[out.mask].to(online.dtype)).flatten(1)
            return F.normalize(torch.where(self.ema_started, ema, online), dim=-1)

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
        k, mask = self.horizon, out.mask
        t_max = mask.shape[1]
        lengths = mask.sum(1)
        rank = torch.cumsum(mask.flatten().long(), 0) - 1  # row of each real step in the target embedding
        queries = window_mask(mask, 1)  # real steps with a next step
        offsets = torch.arange(k, device=mask.device)
        weight = pairs = None
        if self.anchor_fraction < 1.0:
            # the full objective's number of terms (the estimate's denominator): min(k, L - 1 - t) per query
            pairs = (lengths[:, None] - 1 - torch.arange(t_max, device=mask.device)[None, :]).clamp(min=0, max=k)[queries].sum()
            anchors = sample_anchors(queries, self.anchor_fraction, generator)
            queries, weight = anchors.keep, anchors.weight
        qb, qt = queries.nonzero(as_tuple=True)
        act_t = qt[:, None] + offsets[None, :]  # a_t .. a_{t+k-1}
        tgt_t = act_t + 1  # O_{t+1} .. O_{t+k}
        valid = tgt_t < lengths[qb][:, None]  # a prefix of each row
        # The rollout runs only the valid (t, j), one step per valid future (the GRU is causal, so the
        # zero inputs past an episode's end never reached a valid output), with the input projection
        # once per action (`embodied_aux.models.gru_rollout`, nn.GRU's arithmetic and parameters).
        acts = batch.actions[qb[:, None], act_t.clamp(max=t_max - 1)].clamp(min=0)
        gru = self.rollout
        gates = F.linear(self.action_embed.weight, gru.weight_ih_l0, gru.bias_ih_l0)  # [A, 3H]
        packed = gru_rollout(gates, acts, valid.sum(1), out.beliefs[qb, qt], gru.weight_hh_l0, gru.bias_hh_l0)
        row_q, row_j = packed.sequence_of_rows(), packed.step_of_rows()  # each valid (t, j), step-major
        # ||normalize(v) - z||^2 with v = W2 u + b2 the head's output (u = relu(W1 c + b1), `hidden`
        # wide) never materialises v ([P, 1568]): with A = [W2, b2] and u1 = [u, 1],
        #   ||v||^2 = u1 (A^T A) u1^T,  v . z = u1 . (z A),  ||v / max(||v||, eps) - z||^2
        #   = ||v||^2 / max(||v||, eps)^2 + ||z||^2 - 2 (v . z) / max(||v||, eps)
        # (same arithmetic as F.normalize and the squared error, up to float rounding).
        first, second = self.forward_head[0], self.forward_head[2]
        u = torch.relu(F.linear(packed.data, first.weight, first.bias))
        u1 = torch.cat([u, u.new_ones(u.shape[0], 1)], dim=1)  # [P, hidden + 1]
        head = torch.cat([second.weight, second.bias[:, None]], dim=1)  # A: [obs_dim, hidden + 1]
        z = self.target_embedding(out)  # [N, obs_dim], no gradient
        target = rank[qb[row_q] * t_max + tgt_t[row_q, row_j]]  # row of z for each valid (t, j)
        vv = ((u1 @ (head.t() @ head)) * u1).sum(1)
        vz = (u1 * (z @ head)[target]).sum(1)
        norm = vv.clamp(min=_EPS**2).sqrt()  # max(||v||, eps), as F.normalize
        sq_rows = vv / norm.square() + z.square().sum(1)[target] - 2.0 * vz / norm  # 2 - 2 cos
        sq = torch.zeros(valid.shape, dtype=sq_rows.dtype, device=sq_rows.device).index_put((row_q, row_j), sq_rows)
        forward_loss = masked_mean(sq, valid) if weight is None else anchor_mean(sq_rows, weight[qb, qt][row_q], pairs)
        cos = (1.0 - 0.5 * sq).detach()
        result = {"forward_loss": forward_loss.detach(), "cos": masked_mean(cos, valid)}
        loss = forward_loss
        if self.reverse_weight > 0:
            recon = self.reverse_head(F.normalize(out.obs_flat[mask], dim=-1))
            reverse_loss = (recon - out.beliefs[mask].detach()).pow(2).mean(-1).mean()
            loss = loss + self.reverse_weight * reverse_loss
            result["reverse_loss"] = reverse_loss.detach()
        result["loss"] = loss
        for j in range(k):
            result[f"cos_h{j + 1}"] = masked_mean(cos[:, j], valid[:, j])
        return result
