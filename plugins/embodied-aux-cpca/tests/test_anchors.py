"""``anchor_fraction`` of ``cpca`` and ``cpca_softmax``: rollouts from a sample of each episode's queries,
an unbiased estimate of the full loss (checked against the full computation over many seeds)."""
from __future__ import annotations

import math

import pytest
import torch

import embodied_aux_cpca.cpca as cpca_module
from embodied_aux.losses.testing import AuxLossContract, assert_anchor_sampling_unbiased, build_loss, make_agent, make_batch, run_loss
from embodied_aux_cpca import CPCALoss, CPCASoftmaxLoss, future_targets, sample_queries


class TestCPCAAnchorsContract(AuxLossContract):
    loss_cls = CPCALoss
    loss_kwargs = {"horizon": 8, "anchor_fraction": 0.25}


class TestCPCASoftmaxAnchorsContract(AuxLossContract):
    loss_cls = CPCASoftmaxLoss
    loss_kwargs = {"horizon": 4, "anchor_fraction": 0.5}


@pytest.mark.parametrize("cls", [CPCALoss, CPCASoftmaxLoss])
def test_sampled_loss_and_gradients_average_to_the_full_ones(cls) -> None:  # type: ignore[no-untyped-def]
    assert_anchor_sampling_unbiased(cls, {"horizon": 3}, fraction=0.3)


def test_the_check_catches_an_estimate_without_the_inclusion_weights(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Dividing the kept terms by the full count without 1 / pi underestimates the loss ~3x: detected."""
    monkeypatch.setattr(cpca_module, "anchor_mean", lambda values, weight, total: values.sum() / total.clamp(min=1))
    with pytest.raises(AssertionError, match="biased"):
        assert_anchor_sampling_unbiased(CPCALoss, {"horizon": 3}, fraction=0.3, seeds=20)


@pytest.mark.parametrize("cls", [CPCALoss, CPCASoftmaxLoss])
def test_keeping_every_query_through_the_sampling_path_gives_the_full_loss(cls) -> None:  # type: ignore[no-untyped-def]
    """At 0.999 every episode shorter than 1,000 steps keeps all its queries with weight 1: the
    sampled path's denominator and weights then reproduce the full loss (to float rounding)."""
    agent = make_agent()
    full = build_loss(cls(horizon=3), agent, seed=1)
    nearly = build_loss(cls(horizon=3, anchor_fraction=0.999), agent, seed=1)
    nearly.load_state_dict(full.state_dict())
    batch = make_batch((12, 1, 5, 9, 17))
    for seed in range(3):
        a, _ = run_loss(full, agent, batch, seed=seed)
        b, _ = run_loss(nearly, agent, batch, seed=seed)
        torch.testing.assert_close(b["loss"], a["loss"], rtol=1e-6, atol=1e-7)


def test_the_rollout_runs_from_the_kept_queries_only() -> None:
    """The cost: ceil(fraction x Q) queries per episode, each with all its valid futures."""
    batch = make_batch((12, 1, 5, 9, 17, 40))
    ft = future_targets(batch.mask, 8)
    sub, weight, keep = sample_queries(ft, batch.mask, 0.25, torch.Generator().manual_seed(0))
    queries = (batch.lengths - 1).clamp(min=0).tolist()
    assert sub.query.numel() == sum(math.ceil(0.25 * q) for q in queries if q) == int(keep.sum())
    assert torch.equal(sub.valid, ft.valid[keep]) and torch.equal(sub.target, ft.target[keep])
    assert torch.equal(sub.positions, ft.positions)  # every real step stays a candidate frame
    t = batch.max_len
    per_episode = torch.bincount(sub.query // t, minlength=batch.batch_size)
    for b, q in enumerate(queries):
        if q:
            assert int(per_episode[b]) == math.ceil(0.25 * q)
            assert torch.equal(weight[sub.query // t == b], torch.full((int(per_episode[b]),), q / int(per_episode[b]), dtype=torch.float64))
