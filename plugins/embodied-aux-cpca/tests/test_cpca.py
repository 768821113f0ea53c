from __future__ import annotations

import pytest
import torch

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.losses.testing import AuxLossContract, build_loss, make_agent, make_batch, run_loss, single_thread
from embodied_aux_cpca import CPCALoss, CPCASoftmaxLoss, future_targets, sample_negatives


class TestCPCAContract(AuxLossContract):
    loss_cls = CPCALoss


class TestCPCAHorizon8Contract(AuxLossContract):
    loss_cls = CPCALoss
    loss_kwargs = {"horizon": 8}


class TestCPCASoftmaxContract(AuxLossContract):
    loss_cls = CPCASoftmaxLoss


class TestCPCASoftmaxHorizon1Contract(AuxLossContract):
    loss_cls = CPCASoftmaxLoss
    loss_kwargs = {"horizon": 1}


@pytest.mark.parametrize("horizon", [1, 3, 8])
def test_futures_never_cross_episode_end(horizon: int) -> None:
    batch = make_batch((6, 1, 3, 10, 2))
    t_max = batch.max_len
    ft = future_targets(batch.mask, horizon)
    lengths = batch.lengths
    qb, qt = ft.query // t_max, ft.query % t_max
    assert bool(batch.mask.flatten()[ft.query].all())
    assert bool((qt + 1 < lengths[qb]).all())  # every query has at least one future
    target_pos = ft.positions[ft.target]
    tb, tt = target_pos // t_max, target_pos % t_max
    assert bool((tb == qb[:, None]).all())  # same episode
    for j in range(horizon):
        v = ft.valid[:, j]
        assert bool((tt[:, j][v] == qt[v] + j + 1).all())
        assert bool((qt[v] + j + 1 < lengths[qb[v]]).all())
        assert not bool(((qt + j + 1 < lengths[qb]) & ~v).any())  # and nothing valid is dropped
    expected_queries = int((lengths - 1).clamp(min=0).sum())
    assert ft.query.numel() == expected_queries


def test_negatives_are_never_the_positive() -> None:
    for n in (2, 3, 17):
        target = torch.randint(0, n, (500, 4), generator=torch.Generator().manual_seed(n))
        for seed in range(5):
            neg = sample_negatives(target, n, torch.Generator().manual_seed(seed))
            assert bool((neg != target).all())
            assert bool(((neg >= 0) & (neg < n)).all())
    # and every other candidate can be drawn
    neg = sample_negatives(torch.zeros(2000, 1, dtype=torch.long), 5, torch.Generator().manual_seed(0))
    assert sorted(neg.unique().tolist()) == [1, 2, 3, 4]


def test_negatives_in_loss_are_not_the_positive_frame() -> None:
    """Through the loss: with distinct frames, a negative embedding never equals its positive."""
    batch = make_batch((7, 4, 1))
    ft = future_targets(batch.mask, 3)
    neg = sample_negatives(ft.target, ft.positions.numel(), torch.Generator().manual_seed(0))
    assert bool((ft.positions[neg] != ft.positions[ft.target]).all())


def test_per_horizon_accuracy_metrics() -> None:
    agent = make_agent()
    for cls in (CPCALoss, CPCASoftmaxLoss):
        result, _ = run_loss(build_loss(cls(horizon=3), agent), agent, make_batch())
        assert {"acc_h1", "acc_h2", "acc_h3"} <= set(result)


def _easy_batch(num_episodes: int = 4, length: int = 8, channels: int = 8) -> TrajectoryBatch:
    gen = torch.Generator().manual_seed(0)
    features = torch.rand(num_episodes, length, channels, 7, 7, generator=gen) * 2.0
    actions = torch.randint(0, 6, (num_episodes, length), generator=gen)
    actions[:, -1] = 7
    lengths = torch.full((num_episodes,), length)
    lengths[-1] = length - 3
    mask = torch.arange(length)[None, :] < lengths[:, None]
    features = features * mask[:, :, None, None, None]
    return TrajectoryBatch(actions=actions.masked_fill(~mask, PAD_ACTION), lengths=lengths, mask=mask, features=features)


def test_cpca_softmax_reaches_near_perfect_accuracy_on_easy_batch() -> None:
    """Distinct, fixed frames: the true future frame is identifiable, so InfoNCE accuracy -> ~1."""
    batch = _easy_batch()
    agent = make_agent(hidden_size=64)
    loss = build_loss(CPCASoftmaxLoss(horizon=2), agent)
    opt = torch.optim.Adam(list(agent.parameters()) + list(loss.parameters()), lr=3e-3)
    with single_thread():
        for _ in range(150):
            opt.zero_grad()
            result, _ = run_loss(loss, agent, batch)
            result["loss"].backward()
            opt.step()
        with torch.no_grad():
            result, _ = run_loss(loss, agent, batch)
    assert float(result["acc"]) >= 0.95, {k: round(float(v), 3) for k, v in result.items()}


def test_bad_horizon_quotes_value() -> None:
    with pytest.raises(ValueError, match="-1"):
        CPCALoss(horizon=-1)
    with pytest.raises(ValueError, match="0"):
        CPCASoftmaxLoss(horizon=0)
