"""``pbl``'s ``anchor_fraction``: forward rollouts from a sample of each episode's queries, an unbiased
estimate of the full loss (checked against the full computation over many seeds)."""
from __future__ import annotations

import torch

from embodied_aux.losses.testing import AuxLossContract, assert_anchor_sampling_unbiased, build_loss, make_agent, make_batch, run_loss
from embodied_aux_ye import PBLLoss


class TestPBLAnchorsContract(AuxLossContract):
    loss_cls = PBLLoss
    loss_kwargs = {"anchor_fraction": 0.25}


def test_sampled_loss_and_gradients_average_to_the_full_ones() -> None:
    assert_anchor_sampling_unbiased(PBLLoss, {"horizon": 3}, fraction=0.3)


def test_keeping_every_query_through_the_sampling_path_gives_the_full_loss() -> None:
    """At 0.999 every short episode keeps all its queries with weight 1: the sampled path's count
    of the full objective's pairs (its denominator) then reproduces the full forward loss."""
    agent = make_agent()
    full = build_loss(PBLLoss(horizon=4), agent, seed=1)
    nearly = build_loss(PBLLoss(horizon=4, anchor_fraction=0.999), agent, seed=1)
    nearly.load_state_dict(full.state_dict())
    a, _ = run_loss(full, agent, make_batch((12, 1, 5, 9, 17)))
    b, _ = run_loss(nearly, agent, make_batch((12, 1, 5, 9, 17)))
    for key in ("loss", "forward_loss", "reverse_loss"):
        torch.testing.assert_close(b[key], a[key], rtol=1e-6, atol=1e-7)


def test_the_reverse_term_is_never_sampled() -> None:
    """Only the rollout is sampled: the reverse term (every real step, cheap) is the full one at any fraction."""
    agent = make_agent()
    full = build_loss(PBLLoss(horizon=4), agent, seed=1)
    sampled = build_loss(PBLLoss(horizon=4, anchor_fraction=0.2), agent, seed=1)
    sampled.load_state_dict(full.state_dict())
    a, _ = run_loss(full, agent, make_batch(), seed=2)
    b, _ = run_loss(sampled, agent, make_batch(), seed=2)
    assert torch.equal(a["reverse_loss"], b["reverse_loss"])
    assert not torch.equal(a["forward_loss"], b["forward_loss"])
