"""``simple_temp_dist`` against its straightforward formulation (values and gradients on random inputs).

The reference below is the implementation before the heads ran on the weighted steps only: the
projection and the MLP over the whole padded [B, T] grid, then masked.
"""
from __future__ import annotations

import torch
from torch import Tensor

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.losses import masked_mean
from embodied_aux.losses.testing import build_loss, make_agent, single_thread
from embodied_aux.models import AgentOutput
from embodied_aux_tempdist import SimpleTempDistLoss, sample_past_offsets


def reference_simple_temp_dist(loss: SimpleTempDistLoss, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
    obs = out.obs_flat
    b, t = obs.shape[:2]
    d, valid = sample_past_offsets(out.mask, loss.max_distance, generator)
    past = (torch.arange(t)[None, :] - d).clamp(min=0)
    past_obs = obs[torch.arange(b)[:, None], past]
    pred = loss.mlp(loss.project(past_obs) * out.beliefs).squeeze(-1)
    return {"loss": masked_mean((pred - d.to(pred.dtype) / loss.max_distance).pow(2), valid)}


def test_simple_temp_dist_matches_reference() -> None:
    lengths = (30, 1, 7, 2, 25, 12)
    loss = build_loss(SimpleTempDistLoss(max_distance=5), make_agent())
    gen = torch.Generator().manual_seed(0)
    lengths_t = torch.tensor(lengths)
    mask = torch.arange(int(lengths_t.max()))[None, :] < lengths_t[:, None]
    obs0 = torch.relu(torch.randn(*mask.shape, 32, 7, 7, generator=gen)) * mask[..., None, None, None]
    beliefs0 = torch.tanh(torch.randn(*mask.shape, 32, generator=gen)) * mask[..., None]
    batch = TrajectoryBatch(actions=torch.zeros(mask.shape, dtype=torch.long).masked_fill(~mask, PAD_ACTION), lengths=lengths_t, mask=mask)
    with single_thread():
        values, grads = [], []
        for run in ("fast", "reference"):
            obs, beliefs = obs0.clone().requires_grad_(), beliefs0.clone().requires_grad_()
            out = AgentOutput(features=obs, obs=obs, fused_obs=obs, beliefs=beliefs, lengths=lengths_t, mask=mask)
            loss.zero_grad(set_to_none=True)
            generator = torch.Generator().manual_seed(4)
            value = (loss(out, batch, generator) if run == "fast" else reference_simple_temp_dist(loss, out, batch, generator))["loss"]
            value.backward()
            values.append(value.detach())
            grads.append({"obs": obs.grad, "beliefs": beliefs.grad, **{n: p.grad for n, p in loss.named_parameters()}})
    torch.testing.assert_close(values[0], values[1])
    for key, want in grads[1].items():
        torch.testing.assert_close(grads[0][key], want, msg=f"gradient of {key} differs")
