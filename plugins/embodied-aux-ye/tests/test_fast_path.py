"""``pbl``'s fast forward against the straightforward one it replaced (values and gradients).

The reference below is the code before the fast path: ``nn.GRU`` over all k steps of every query
(zero inputs past the episode's end), the forward head's [Q, k, 1568] output normalised and
compared with the gathered target embeddings. The fast path runs only the valid (t, j) through
``embodied_aux.models.gru_rollout`` and scores them through the head's 33-wide factors.
"""
from __future__ import annotations

import pytest
import torch
from torch import Tensor
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.losses import masked_mean
from embodied_aux.losses.testing import FrozenBackbone, build_loss, make_agent, make_batch, single_thread
from embodied_aux_ye import PBLLoss, window_mask


def reference_forward(loss: PBLLoss, out, batch: TrajectoryBatch) -> dict[str, Tensor]:
    k, mask = loss.horizon, out.mask
    t_max = mask.shape[1]
    lengths = mask.sum(1)
    rank = torch.cumsum(mask.flatten().long(), 0) - 1
    qb, qt = window_mask(mask, 1).nonzero(as_tuple=True)
    offsets = torch.arange(k, device=mask.device)
    act_t = qt[:, None] + offsets[None, :]
    tgt_t = act_t + 1
    valid = tgt_t < lengths[qb][:, None]
    acts = batch.actions[qb[:, None], act_t.clamp(max=t_max - 1)].clamp(min=0)
    inputs = loss.action_embed(acts) * valid[..., None].to(out.beliefs.dtype)
    context, _ = loss.rollout(inputs, out.beliefs[qb, qt][None].contiguous())
    pred = F.normalize(loss.forward_head(context), dim=-1)
    z = loss.target_embedding(out)
    z_future = z[rank[qb[:, None] * t_max + torch.minimum(tgt_t, (lengths[qb] - 1)[:, None])]]
    sq = (pred - z_future).pow(2).sum(-1)
    forward_loss = masked_mean(sq, valid)
    cos = (1.0 - 0.5 * sq).detach()
    result = {"forward_loss": forward_loss.detach(), "cos": masked_mean(cos, valid)}
    total = forward_loss
    if loss.reverse_weight > 0:
        recon = loss.reverse_head(F.normalize(out.obs_flat[mask], dim=-1))
        reverse_loss = (recon - out.beliefs[mask].detach()).pow(2).mean(-1).mean()
        total = total + loss.reverse_weight * reverse_loss
        result["reverse_loss"] = reverse_loss.detach()
    result["loss"] = total
    for j in range(k):
        result[f"cos_h{j + 1}"] = masked_mean(cos[:, j], valid[:, j])
    return result


@pytest.mark.parametrize("horizon, ema", [(1, False), (3, False), (8, True)])
def test_pbl_matches_reference(horizon: int, ema: bool) -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(horizon=horizon), agent)
    if ema:  # a target compressor of its own, not the online embedding
        loss.after_optimizer_step(agent)
        for p in loss.target.parameters():
            p.add_(0.1 * torch.randn_like(p))
    batch = make_batch((12, 1, 5, 9, 2))
    features = FrozenBackbone(agent.in_channels)(batch.frames)
    with single_thread():
        results, grads = [], []
        for run in ("fast", "reference"):
            agent.zero_grad(set_to_none=True)
            loss.zero_grad(set_to_none=True)
            out = agent(features, batch.lengths, batch.mask, actions=batch.actions)
            result = loss(out, batch, torch.Generator().manual_seed(0)) if run == "fast" else reference_forward(loss, out, batch)
            result["loss"].backward()
            results.append(result)
            grads.append({n: p.grad for n, p in [*agent.named_parameters(), *loss.named_parameters()] if p.grad is not None})
    fast, ref = results
    assert fast.keys() == ref.keys()
    for key in ref:
        torch.testing.assert_close(fast[key].detach(), ref[key].detach(), msg=f"{key} differs")
    assert grads[0].keys() == grads[1].keys() and len(grads[1]) > 8
    for key, want in grads[1].items():
        torch.testing.assert_close(grads[0][key], want, msg=f"gradient of {key} differs")
