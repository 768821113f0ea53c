"""Each objective against its straightforward formulation (values and gradients on random inputs).

The references below are the implementations before the decoders were split per input: one
``nn.Linear`` on the concatenated [O_t, O_{t+1}, B_end] / [B_t, O_{t+1}] / [embed(a_t), O_t, B_end]
/ [B_t, embed(a_t)].
"""
from __future__ import annotations

import pytest
import torch
from torch import Tensor

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.losses import action_cross_entropy, masked_mean
from embodied_aux.losses.testing import build_loss, make_agent, single_thread
from embodied_aux.models import AgentOutput
from embodied_aux_dynamics import FwdDynLoss, InvDynLoss, SimpleFwdDynLoss, SimpleInvDynLoss, next_step_mask, subsample_mask
from embodied_aux_dynamics.fwd_dyn import next_feature_target


def reference_inv_dyn(loss: InvDynLoss, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
    obs = out.obs_flat
    b, t = obs.shape[:2]
    valid = subsample_mask(next_step_mask(out.mask), loss.subsample_rate, generator, min_count=loss.subsample_min)
    nxt = torch.cat([obs[:, 1:], torch.zeros_like(obs[:, :1])], dim=1)
    final = out.belief_end[:, None, :].expand(b, t, -1)
    logits = loss.decoder(torch.cat([obs, nxt, final], dim=-1))
    ce, acc = action_cross_entropy(logits, batch.actions.clamp(min=0), valid)
    return {"loss": ce, "action_acc": acc}


def reference_simple_inv_dyn(loss: SimpleInvDynLoss, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
    obs = out.obs_flat
    nxt = torch.cat([obs[:, 1:], torch.zeros_like(obs[:, :1])], dim=1)
    logits = loss.decoder(torch.cat([out.beliefs, nxt], dim=-1))
    ce, acc = action_cross_entropy(logits, batch.actions.clamp(min=0), next_step_mask(out.mask), label_smoothing=loss.label_smoothing)
    return {"loss": ce, "action_acc": acc}


def reference_fwd_dyn(loss: FwdDynLoss, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
    obs = out.obs_flat
    b, t = obs.shape[:2]
    valid = subsample_mask(next_step_mask(out.mask), loss.subsample_rate, generator)
    act = loss.action_embed(batch.actions.clamp(min=0))
    final = out.belief_end[:, None, :].expand(b, t, -1)
    pred = loss.decoder(torch.cat([act, obs, final], dim=-1))
    return {"loss": masked_mean((pred - next_feature_target(out)).pow(2).mean(-1), valid)}


def reference_simple_fwd_dyn(loss: SimpleFwdDynLoss, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:
    act = loss.action_embed(batch.actions.clamp(min=0))
    pred = loss.decoder(torch.cat([out.beliefs, act], dim=-1))
    return {"loss": masked_mean((pred - next_feature_target(out)).pow(2).mean(-1), next_step_mask(out.mask))}


def random_output(lengths: tuple[int, ...], channels: int, hidden: int, seed: int = 0) -> tuple[AgentOutput, TrajectoryBatch]:
    """An AgentOutput whose O and B are leaves (zero at padding), with its batch."""
    gen = torch.Generator().manual_seed(seed)
    lengths_t = torch.tensor(lengths)
    b, t = len(lengths), int(lengths_t.max())
    mask = torch.arange(t)[None, :] < lengths_t[:, None]
    features = torch.relu(torch.randn(b, t, channels, 7, 7, generator=gen)) * mask[..., None, None, None]
    obs = (torch.relu(torch.randn(b, t, 32, 7, 7, generator=gen)) * mask[..., None, None, None]).requires_grad_()
    beliefs = (torch.tanh(torch.randn(b, t, hidden, generator=gen)) * mask[..., None]).requires_grad_()
    actions = torch.randint(0, 7, (b, t), generator=gen).masked_fill(~mask, PAD_ACTION)
    batch = TrajectoryBatch(actions=actions, lengths=lengths_t, mask=mask, features=features)
    out = AgentOutput(features=features, obs=obs, fused_obs=obs, beliefs=beliefs, lengths=lengths_t, mask=mask)
    return out, batch


def compare(loss, reference, lengths: tuple[int, ...] = (20, 1, 7, 13, 2, 18)) -> None:
    """Same metrics and the same gradients (O, B and every parameter) as the reference, same generator seed."""
    agent = make_agent(loss.goal_dim)
    build_loss(loss, agent)
    with single_thread():
        results, grads = [], []
        for run in ("fast", "reference"):
            out, batch = random_output(lengths, agent.in_channels, agent.hidden_size)
            loss.zero_grad(set_to_none=True)
            gen = torch.Generator().manual_seed(3)
            result = loss(out, batch, gen) if run == "fast" else reference(loss, out, batch, gen)
            result["loss"].backward()
            results.append(result)
            grads.append({"obs": out.obs.grad, "beliefs": out.beliefs.grad, **{n: p.grad for n, p in loss.named_parameters()}})
    assert results[0].keys() == results[1].keys()
    for key in results[1]:
        torch.testing.assert_close(results[0][key].detach(), results[1][key].detach(), msg=f"{key} differs")
    for key, want in grads[1].items():
        if want is None:  # an input the objective does not read (simple_fwd_dyn and O)
            assert grads[0][key] is None, f"{key} gets a gradient the reference does not give it"
        else:
            torch.testing.assert_close(grads[0][key], want, msg=f"gradient of {key} differs")


@pytest.mark.parametrize("loss, reference", [
    (InvDynLoss(), reference_inv_dyn),
    (InvDynLoss(subsample_rate=0.3, subsample_min=2), reference_inv_dyn),
    (SimpleInvDynLoss(), reference_simple_inv_dyn),
    (SimpleInvDynLoss(label_smoothing=0.1), reference_simple_inv_dyn),
    (FwdDynLoss(), reference_fwd_dyn),
    (FwdDynLoss(subsample_rate=0.5), reference_fwd_dyn),
    (SimpleFwdDynLoss(), reference_simple_fwd_dyn),
], ids=["inv_dyn", "inv_dyn-subsampled", "simple_inv_dyn", "simple_inv_dyn-smoothed", "fwd_dyn", "fwd_dyn-subsampled", "simple_fwd_dyn"])
def test_objective_matches_reference(loss, reference) -> None:
    compare(loss, reference)
