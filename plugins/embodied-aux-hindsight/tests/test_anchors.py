"""``hindsight_traj``'s ``anchor_fraction``: every goal stays exact, the window encoder is
back-propagated through a sample of each episode's windows; the gradient averages to the full one."""
from __future__ import annotations

import torch

from embodied_aux.losses.testing import AuxLossContract, assert_anchor_sampling_unbiased, build_loss, make_agent, make_batch, run_loss
from embodied_aux_hindsight import HindsightTrajLoss


class TestHindsightTrajAnchorsContract(AuxLossContract):
    loss_cls = HindsightTrajLoss
    loss_kwargs = {"anchor_fraction": 0.25}


def test_loss_is_exact_and_gradients_average_to_the_full_ones() -> None:
    check = assert_anchor_sampling_unbiased(HindsightTrajLoss, {"max_length": 4}, fraction=0.3, exact_value=True)
    # sampled: the window encoder's path (the objective's window GRU, and through it the compressor);
    # exact: everything the goal's value decides (the agent's GRU and goal fusion)
    assert check.gradient_rel["state_encoder"] < 1e-5 and check.gradient_rel["goal_fusion"] < 1e-5
    assert check.gradient_z["objective"] > 0 and check.gradient_z["compressor"] > 0


def _window_grads(loss: HindsightTrajLoss, seed: int) -> dict[str, torch.Tensor]:
    agent = make_agent(loss.goal_dim)
    build_loss(loss, agent, seed=1)
    result, out = run_loss(loss, agent, make_batch((12, 1, 5, 9, 17)), seed=seed)
    result["loss"].backward()
    return {"goal": out.goal.detach(), **{n: p.grad.clone() for n, p in loss.named_parameters()}}


def test_goals_are_exact_and_only_the_window_encoder_gradient_is_sampled() -> None:
    full, sampled = _window_grads(HindsightTrajLoss(max_length=4), 3), _window_grads(HindsightTrajLoss(max_length=4, anchor_fraction=0.3), 3)
    torch.testing.assert_close(sampled["goal"], full["goal"], rtol=1e-6, atol=1e-7)
    for name in ("readout.weight", "goal_proj.weight", "goal_proj.bias"):  # they read exact values
        torch.testing.assert_close(sampled[name], full[name], rtol=1e-5, atol=1e-7)
    for name in ("window_encoder.gru.weight_ih_l0", "window_encoder.gru.weight_hh_l0"):
        assert not torch.allclose(sampled[name], full[name], rtol=1e-3, atol=1e-6), name


def test_keeping_every_window_gives_the_full_gradient() -> None:
    """At 0.999 every short episode keeps all its windows with weight 1: the split rollout (kept
    with a graph, the rest without) then gives the full gradient."""
    full, nearly = _window_grads(HindsightTrajLoss(max_length=4), 1), _window_grads(HindsightTrajLoss(max_length=4, anchor_fraction=0.999), 1)
    for name, value in full.items():
        torch.testing.assert_close(nearly[name], value, rtol=1e-5, atol=1e-6)
