from __future__ import annotations

import pytest
import torch

from embodied_aux.losses.testing import AuxLossContract, build_loss, make_agent, make_batch, run_loss
from embodied_aux_dynamics import FwdDynLoss, InvDynLoss, SimpleFwdDynLoss, SimpleInvDynLoss, next_step_mask, subsample_mask


class TestInvDynContract(AuxLossContract):
    loss_cls = InvDynLoss


class TestInvDynSubsampledContract(AuxLossContract):
    loss_cls = InvDynLoss
    loss_kwargs = {"subsample_rate": 0.5, "subsample_min": 2}


class TestSimpleInvDynContract(AuxLossContract):
    loss_cls = SimpleInvDynLoss


class TestFwdDynContract(AuxLossContract):
    loss_cls = FwdDynLoss


class TestSimpleFwdDynContract(AuxLossContract):
    loss_cls = SimpleFwdDynLoss


def test_pairs_never_cross_episode_end() -> None:
    batch = make_batch((5, 1, 3, 2))
    valid = next_step_mask(batch.mask)
    for b, length in enumerate(batch.lengths.tolist()):
        ts = valid[b].nonzero().flatten().tolist()
        assert ts == list(range(length - 1)), (b, length, ts)


def test_subsample_keeps_only_valid_and_is_seeded() -> None:
    valid = next_step_mask(make_batch((30, 7, 1)).mask)
    a = subsample_mask(valid, 0.3, torch.Generator().manual_seed(1))
    b = subsample_mask(valid, 0.3, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert not (a & ~valid).any()
    assert 0 < int(a.sum()) < int(valid.sum())
    few = next_step_mask(make_batch((3,)).mask)
    assert torch.equal(subsample_mask(few, 0.01, torch.Generator().manual_seed(0)), few)  # below min_count: keep all


@pytest.mark.parametrize("cls", [InvDynLoss, FwdDynLoss])
def test_bad_subsample_rate_quotes_value(cls: type) -> None:
    with pytest.raises(ValueError, match="1.5"):
        cls(subsample_rate=1.5)


def test_last_step_does_not_contribute() -> None:
    """Changing the (done) action at each episode's last step must not change inverse dynamics."""
    agent = make_agent()
    loss = build_loss(SimpleInvDynLoss(), agent)
    batch = make_batch((6, 3))
    with torch.no_grad():
        first, _ = run_loss(loss, agent, batch)
        last = batch.lengths - 1
        batch.actions[torch.arange(2), last] = 0
        second, _ = run_loss(loss, agent, batch)
    torch.testing.assert_close(first["loss"], second["loss"])


def test_fwd_dyn_target_is_next_feature_mean() -> None:
    from embodied_aux_dynamics.fwd_dyn import next_feature_target

    agent = make_agent()
    batch = make_batch((4, 2))
    _, out = run_loss(build_loss(SimpleFwdDynLoss(), agent), agent, batch)
    target = next_feature_target(out)
    torch.testing.assert_close(target[0, 1], out.features[0, 2].mean(dim=(-1, -2)))
    assert not target.requires_grad
