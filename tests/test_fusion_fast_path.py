"""`GoalFusion`'s CPU fast path (`_FusionMLP`) against the plain tile + concatenate + two 1x1 convs."""
from __future__ import annotations

import pytest
import torch

from embodied_aux.models import GoalFusion
from embodied_aux.models import fusion


@pytest.mark.parametrize("block", [1 << 20, 300, 1])  # one block, several frames a block, one frame a block
@pytest.mark.parametrize("residual", [False, True])
@pytest.mark.parametrize("channels_last", [False, True])
def test_fast_path_matches_plain(monkeypatch, block: int, residual: bool, channels_last: bool) -> None:
    """Values and the gradients of O, G and every parameter, in float64."""
    monkeypatch.setattr(fusion, "_BLOCK", block)
    torch.manual_seed(0)
    net = GoalFusion(goal_dim=3, obs_channels=5, hidden_channels=6, residual=residual).double()
    if residual:  # a zero last conv would hide most of the gradient
        torch.nn.init.normal_(net.net[2].weight)
    obs0 = torch.randn(7, 5, 4, 3, dtype=torch.double)
    obs0 = obs0.contiguous(memory_format=torch.channels_last) if channels_last else obs0
    goal0 = torch.randn(7, 3, dtype=torch.double)
    weight = torch.randn(7, 5, 4, 3, dtype=torch.double)
    results = []
    for path in (net._fast, net._plain):
        obs, goal = obs0.clone().requires_grad_(), goal0.clone().requires_grad_()
        net.zero_grad(set_to_none=True)
        out = path(obs, goal)
        out = obs + out if residual else out
        (out * weight).sum().backward()
        results.append((out.detach(), obs.grad, goal.grad, [p.grad for p in net.parameters()]))
    (fast, *fast_grads), (plain, *plain_grads) = results
    torch.testing.assert_close(fast, plain)
    torch.testing.assert_close(fast_grads[0], plain_grads[0])
    torch.testing.assert_close(fast_grads[1], plain_grads[1])
    for got, want in zip(fast_grads[2], plain_grads[2]):
        torch.testing.assert_close(got, want)


def test_forward_takes_the_fast_path_only_where_it_applies() -> None:
    net = GoalFusion(goal_dim=2, obs_channels=3, hidden_channels=4)
    obs, goal = torch.randn(2, 3, 7, 7), torch.randn(2, 2)
    assert net._fast_path(obs, goal)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not net._fast_path(obs, goal)
    assert not net._fast_path(obs.half(), goal.half())
    torch.testing.assert_close(net(obs, goal), net._plain(obs, goal))


def test_fast_path_gradcheck() -> None:
    torch.manual_seed(1)
    cells = torch.randn(6, 3, dtype=torch.double, requires_grad=True)
    per_goal = torch.randn(2, 4, dtype=torch.double, requires_grad=True)
    w1 = torch.randn(4, 3, dtype=torch.double, requires_grad=True)
    w2 = torch.randn(5, 4, dtype=torch.double, requires_grad=True)
    b2 = torch.randn(5, dtype=torch.double, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: fusion._FusionMLP.apply(*a, 3), (cells, per_goal, w1, w2, b2))


def test_fast_path_without_frames() -> None:
    net = GoalFusion(goal_dim=2, obs_channels=3, hidden_channels=4)
    obs, goal = torch.zeros(0, 3, 7, 7, requires_grad=True), torch.zeros(0, 2, requires_grad=True)
    out = net(obs, goal)
    assert out.shape == (0, 3, 7, 7)
    out.sum().backward()
    assert obs.grad.shape == obs.shape
