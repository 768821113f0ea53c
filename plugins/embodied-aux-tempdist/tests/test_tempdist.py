from __future__ import annotations

import pytest
import torch

from embodied_aux.losses.testing import AuxLossContract, build_loss, make_agent, make_batch, run_loss
from embodied_aux_tempdist import SimpleTempDistLoss, TempDistLoss, sample_pairs, sample_past_offsets


class TestTempDistContract(AuxLossContract):
    loss_cls = TempDistLoss


class TestSimpleTempDistContract(AuxLossContract):
    loss_cls = SimpleTempDistLoss


class TestSimpleTempDistShortCapContract(AuxLossContract):
    loss_cls = SimpleTempDistLoss
    loss_kwargs = {"max_distance": 3, "hidden": 16}


def test_pairs_stay_inside_episodes() -> None:
    lengths = torch.tensor([1, 2, 7, 30])
    for seed in range(20):
        i, j = sample_pairs(lengths, 16, torch.Generator().manual_seed(seed))
        assert i.shape == j.shape == (4, 16)
        assert bool((i >= 0).all() and (j >= 0).all())
        assert bool((i < lengths[:, None]).all() and (j < lengths[:, None]).all())


def test_pairs_cover_both_signs() -> None:
    i, j = sample_pairs(torch.tensor([50]), 200, torch.Generator().manual_seed(0))
    assert (j > i).any() and (j < i).any()


def test_past_offsets_stay_inside_episodes() -> None:
    batch = make_batch((1, 4, 25, 9))
    for seed in range(20):
        d, valid = sample_past_offsets(batch.mask, 20, torch.Generator().manual_seed(seed))
        steps = torch.arange(batch.max_len)[None, :]
        assert not (valid & ~batch.mask).any()
        assert not valid[:, 0].any()
        assert bool(((steps - d) >= 0)[valid].all())
        assert bool((d[valid] >= 1).all() and (d[valid] <= 20).all())
        assert bool((d[~valid] == 0).all())


def test_past_offsets_reach_the_cap() -> None:
    d, valid = sample_past_offsets(torch.ones(1, 200, dtype=torch.bool), 20, torch.Generator().manual_seed(0))
    assert int(d[valid].max()) == 20 and int(d[valid].min()) == 1


@pytest.mark.parametrize("lengths", [(1,), (1, 1), (2, 3, 6)])
def test_temp_dist_short_episodes_carry_no_weight(lengths: tuple[int, ...]) -> None:
    agent = make_agent()
    loss = build_loss(TempDistLoss(), agent)
    result, _ = run_loss(loss, agent, make_batch(lengths))
    assert float(result["loss"].detach()) == 0.0
    assert float(result["weighted_fraction"]) == 0.0
    result["loss"].backward()
    for p in list(agent.parameters()) + list(loss.parameters()):
        assert p.grad is None or torch.isfinite(p.grad).all()


def test_temp_dist_short_episode_does_not_change_long_ones() -> None:
    """Replacing a short episode by another short one (different length and content) changes nothing."""
    agent = make_agent()
    loss = build_loss(TempDistLoss(), agent)
    a = make_batch((9, 3), seed=0)
    b = make_batch((9, 5), seed=1)
    b.frames[0], b.actions[0] = a.frames[0], a.actions[0]
    with torch.no_grad():
        ra, _ = run_loss(loss, agent, a)
        rb, _ = run_loss(loss, agent, b)
    torch.testing.assert_close(rb["loss"], ra["loss"])
    assert float(ra["loss"]) > 0


def test_bad_arguments_quote_value() -> None:
    with pytest.raises(ValueError, match="-3"):
        TempDistLoss(num_pairs=-3)
    with pytest.raises(ValueError, match="0"):
        SimpleTempDistLoss(max_distance=0)
