"""The fast formulations against the straightforward ones they replaced (values and gradients).

``HindsightTrajLoss.goal`` and
``HindsightObsLoss.goal`` against their original implementations, kept below as references: for
``hindsight_traj`` every window gathered as a [N, span, 1568] tensor and run through the window
encoder (``StateEncoder.final``, ``nn.GRU`` with its input projection for every window and frame);
for ``hindsight_obs`` the goal net on the concatenation [O_t, O_t'] over the padded grid.
"""
from __future__ import annotations

import pytest
import torch
from torch import Tensor

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.losses.testing import build_loss, make_agent, single_thread
from embodied_aux_hindsight import HindsightObsLoss, HindsightTrajLoss, sample_future_steps, sample_window_lengths


def reference_goal(loss: HindsightTrajLoss, obs: Tensor, mask: Tensor, generator: torch.Generator) -> Tensor:
    """The goal as computed before the fast path."""
    flat = obs.flatten(2)
    b, t, d = flat.shape
    n = sample_window_lengths(mask, loss.max_length, generator)
    real = mask.flatten().nonzero().squeeze(1)
    rb, rt = real // t, real % t
    span = int(n.max()) + 1 if real.numel() else 1
    idx = rt[:, None] + torch.arange(span)[None, :]
    idx = torch.minimum(idx, (rt + n.flatten()[real])[:, None])
    windows = flat[rb[:, None], idx]
    final = loss.window_encoder.final(windows, n.flatten()[real] + 1)
    return flat.new_zeros(b * t, loss.goal_dim).index_copy(0, real, loss.goal_proj(final)).view(b, t, loss.goal_dim)


def reference_obs_goal(loss: HindsightObsLoss, obs: Tensor, mask: Tensor, generator: torch.Generator) -> Tensor:
    flat = obs.flatten(2)
    future = sample_future_steps(mask, loss.max_distance, generator)
    rows = torch.arange(flat.shape[0])[:, None]
    goal = loss.goal_net(torch.cat([flat, flat[rows, future]], dim=-1))
    return goal * mask[..., None].to(goal.dtype)


@pytest.mark.parametrize("loss, reference", [
    (HindsightTrajLoss(max_length=1), reference_goal),
    (HindsightTrajLoss(max_length=3), reference_goal),
    (HindsightTrajLoss(), reference_goal),
    (HindsightObsLoss(max_distance=3), reference_obs_goal),
    (HindsightObsLoss(), reference_obs_goal),
], ids=["traj-1", "traj-3", "traj-20", "obs-3", "obs-20"])
def test_goal_matches_reference(loss, reference) -> None:
    lengths = (30, 1, 7, 2, 25, 12)
    build_loss(loss, make_agent(loss.goal_dim))
    gen = torch.Generator().manual_seed(0)
    lengths_t = torch.tensor(lengths)
    mask = torch.arange(int(lengths_t.max()))[None, :] < lengths_t[:, None]
    obs0 = torch.relu(torch.randn(*mask.shape, 32, 7, 7, generator=gen)) * mask[..., None, None, None]
    weight = torch.randn(*mask.shape, loss.goal_dim, generator=gen)
    batch = TrajectoryBatch(actions=torch.zeros(mask.shape, dtype=torch.long).masked_fill(~mask, PAD_ACTION), lengths=lengths_t, mask=mask)
    with single_thread():
        goals, grads = [], []
        for run in ("fast", "reference"):
            obs = obs0.clone().requires_grad_()
            loss.zero_grad(set_to_none=True)
            generator = torch.Generator().manual_seed(5)
            goal = loss.goal(obs, mask, batch, generator)[0] if run == "fast" else reference(loss, obs, mask, generator)
            (goal * weight).sum().backward()
            goals.append(goal.detach())
            grads.append({"obs": obs.grad, **{n: p.grad for n, p in loss.named_parameters() if p.grad is not None}})
    torch.testing.assert_close(goals[0], goals[1])
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) > 2
    for key, want in grads[1].items():
        torch.testing.assert_close(grads[0][key], want, msg=f"gradient of {key} differs")


def test_traj_trains_under_bf16_autocast() -> None:
    """``--trainer.precision=bf16-mixed``: the window encoder's recurrence runs in float32 inside
    autocast (it used to fail on mixed dtypes); the loss is near float32's and every gradient finite."""
    from embodied_aux.losses.testing import assert_trains_under_bf16_autocast, make_batch

    loss = HindsightTrajLoss(max_length=4)
    agent = make_agent(loss.goal_dim)
    build_loss(loss, agent)
    assert_trains_under_bf16_autocast(loss, agent, make_batch((9, 4, 1, 6)))
