from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from embodied_aux.losses.testing import AuxLossContract, FrozenBackbone, build_loss, make_agent, make_batch, run_loss
from embodied_aux_hindsight import GOAL_DIM, HindsightObsLoss, HindsightTrajLoss, sample_future_steps, sample_window_lengths


class TestHindsightObsContract(AuxLossContract):
    loss_cls = HindsightObsLoss


class TestHindsightTrajContract(AuxLossContract):
    loss_cls = HindsightTrajLoss


class TestHindsightTrajShortContract(AuxLossContract):
    loss_cls = HindsightTrajLoss
    loss_kwargs = {"max_length": 3}


def test_goal_size_is_eight() -> None:
    assert HindsightObsLoss.goal_dim == HindsightTrajLoss.goal_dim == GOAL_DIM == 8


@pytest.mark.parametrize("cap", [1, 3, 20])
def test_future_steps_stay_inside_episodes(cap: int) -> None:
    batch = make_batch((1, 4, 25, 9))
    steps = torch.arange(batch.max_len)[None, :]
    last = (batch.lengths - 1)[:, None]
    for seed in range(20):
        future = sample_future_steps(batch.mask, cap, torch.Generator().manual_seed(seed))
        real = batch.mask
        assert bool((future[real] <= last.expand_as(future)[real]).all())
        before_end = real & (steps < last)
        assert bool((future[before_end] > steps.expand_as(future)[before_end]).all())
        assert bool((future - steps)[real].le(cap).all())
        at_end = real & (steps == last)
        assert bool((future[at_end] == steps.expand_as(future)[at_end]).all())


def test_future_steps_cover_the_range() -> None:
    future = sample_future_steps(torch.ones(1, 300, dtype=torch.bool), 20, torch.Generator().manual_seed(0))
    d = (future - torch.arange(300))[0, :250]
    assert int(d.min()) == 1 and int(d.max()) == 20


@pytest.mark.parametrize("cap", [1, 5, 20])
def test_windows_stay_inside_episodes(cap: int) -> None:
    batch = make_batch((1, 4, 25, 9))
    steps = torch.arange(batch.max_len)[None, :]
    for seed in range(20):
        n = sample_window_lengths(batch.mask, cap, torch.Generator().manual_seed(seed))
        real = batch.mask
        assert bool(((steps + n) < batch.lengths[:, None])[real].all())
        assert bool((n[real] <= cap).all() and (n[~real] == 0).all())
        not_last = real & (steps < batch.lengths[:, None] - 1)
        assert bool((n[not_last] >= 1).all())


def test_window_lengths_cover_the_range() -> None:
    n = sample_window_lengths(torch.ones(1, 300, dtype=torch.bool), 20, torch.Generator().manual_seed(0))[0, :250]
    assert int(n.min()) == 1 and int(n.max()) == 20


def _goal(loss: HindsightObsLoss, agent, batch, backbone) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.no_grad():
        _, out = run_loss(loss, agent, batch, backbone=backbone, seed=11)
    return out.goal, out.goal_info["future"]


def test_hindsight_obs_goal_depends_on_future_frame_not_later_frames() -> None:
    loss = HindsightObsLoss(max_distance=3)
    agent = make_agent(loss.goal_dim)
    build_loss(loss, agent)
    backbone = FrozenBackbone(agent.in_channels)
    batch = make_batch((12, 9))
    goal, future = _goal(loss, agent, batch, backbone)
    t = 2
    tp = int(future[0, t])
    assert t < tp <= t + 3
    gen = torch.Generator().manual_seed(5)
    # frames after t' change: the goal at t must not
    later = batch.frames.clone()
    later[0, tp + 1 :] = torch.randint(0, 256, later[0, tp + 1 :].shape, generator=gen, dtype=torch.uint8)
    goal_later, future_later = _goal(loss, agent, replace(batch, frames=later), backbone)
    assert torch.equal(future_later, future)
    torch.testing.assert_close(goal_later[0, : t + 1], goal[0, : t + 1])
    # frame t' itself changes: the goal at t must
    at_tp = batch.frames.clone()
    at_tp[0, tp] = torch.randint(0, 256, at_tp[0, tp].shape, generator=gen, dtype=torch.uint8)
    goal_tp, _ = _goal(loss, agent, replace(batch, frames=at_tp), backbone)
    assert not torch.allclose(goal_tp[0, t], goal[0, t])


def test_hindsight_traj_goal_reads_only_its_window() -> None:
    loss = HindsightTrajLoss(max_length=3)
    agent = make_agent(loss.goal_dim)
    build_loss(loss, agent)
    backbone = FrozenBackbone(agent.in_channels)
    batch = make_batch((12,))
    with torch.no_grad():
        _, out = run_loss(loss, agent, batch, backbone=backbone, seed=4)
    t = 1
    end = t + int(out.goal_info["window"][0, t])
    later = batch.frames.clone()
    later[0, end + 1 :] = 0
    with torch.no_grad():
        _, out2 = run_loss(loss, agent, replace(batch, frames=later), backbone=backbone, seed=4)
    torch.testing.assert_close(out2.goal[0, : t + 1], out.goal[0, : t + 1])


def test_hindsight_traj_windows_cover_every_action() -> None:
    """Offsets are masked beyond each window, yet every action (incl. the last, done) is some step's target."""
    loss = HindsightTrajLoss(max_length=2)
    agent = make_agent(loss.goal_dim)
    build_loss(loss, agent)
    batch = make_batch((6,))
    with torch.no_grad():
        _, out = run_loss(loss, agent, batch, seed=2)
        n = out.goal_info["window"][0]
        used = {t + o for t in range(6) for o in range(max(int(n[t]), 1))}
        assert used == set(range(6))  # every action is a target of some window (incl. done)


def test_bad_caps_quote_value() -> None:
    with pytest.raises(ValueError, match="-2"):
        HindsightObsLoss(max_distance=-2)
    with pytest.raises(ValueError, match="0"):
        HindsightTrajLoss(max_length=0)
