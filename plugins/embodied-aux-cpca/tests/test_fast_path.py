"""The fast formulations against the straightforward ones they replaced (values and gradients).

``CPCALoss`` / ``CPCASoftmaxLoss`` against the
original implementations kept below as references: ``nn.GRU`` run for all k steps of every query
(zero inputs past the episode's end), every [Q, k] output scored, invalid entries masked out, and
the binary classifier applied to the concatenation [c, O].
"""
from __future__ import annotations

import pytest
import torch
from torch import Tensor
from torch.nn import functional as F

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.losses import masked_mean
from embodied_aux.losses.testing import build_loss, make_agent, single_thread
from embodied_aux_cpca import CPCALoss, CPCASoftmaxLoss, future_targets, sample_negatives
from embodied_aux_cpca.rollout import ActionRollout


# -- references: the code before the fast path ------------------------------------------------------
def reference_rollout(rollout: ActionRollout, beliefs: Tensor, actions: Tensor, mask: Tensor, query: Tensor, horizon: int) -> Tensor:
    """c [Q, k, H] from ``nn.GRU`` over all k steps of every query."""
    b, t = actions.shape
    qb, qt = query // t, query % t
    idx = qt[:, None] + torch.arange(horizon)[None, :]
    inside = (idx < t) & mask[qb[:, None], idx.clamp(max=t - 1)]
    acts = actions[qb[:, None], idx.clamp(max=t - 1)].clamp(min=0)
    inputs = rollout.action_embed(acts) * inside[..., None].to(beliefs.dtype)
    h0 = beliefs.flatten(0, 1)[query][None].contiguous()
    out, _ = rollout.gru(inputs, h0)
    return out


def reference_cpca(loss: CPCALoss, obs_flat: Tensor, beliefs: Tensor, mask: Tensor, actions: Tensor, generator: torch.Generator) -> dict[str, Tensor]:
    ft = future_targets(mask, loss.horizon)
    candidates = obs_flat.flatten(0, 1)[ft.positions]
    context = reference_rollout(loss.rollout, beliefs, actions, mask, ft.query, loss.horizon)
    negatives = sample_negatives(ft.target, candidates.shape[0], generator)
    pos = loss.classifier(torch.cat([context, candidates[ft.target]], dim=-1)).squeeze(-1)
    neg = loss.classifier(torch.cat([context, candidates[negatives]], dim=-1)).squeeze(-1)
    pos_loss = masked_mean(F.binary_cross_entropy_with_logits(pos, torch.ones_like(pos), reduction="none"), ft.valid)
    neg_loss = masked_mean(F.binary_cross_entropy_with_logits(neg, torch.zeros_like(neg), reduction="none"), ft.valid)
    win = (pos > neg).float().detach()
    result = {"loss": pos_loss + neg_loss, "positive_loss": pos_loss.detach(), "negative_loss": neg_loss.detach(), "acc": masked_mean(win, ft.valid)}
    for j in range(loss.horizon):
        result[f"acc_h{j + 1}"] = masked_mean(win[:, j], ft.valid[:, j])
    return result


def reference_cpca_softmax(loss: CPCASoftmaxLoss, obs_flat: Tensor, beliefs: Tensor, mask: Tensor, actions: Tensor, generator: torch.Generator) -> dict[str, Tensor]:
    ft = future_targets(mask, loss.horizon)
    keys = loss.visual_mlp(obs_flat.flatten(0, 1)[ft.positions])
    context = reference_rollout(loss.rollout, beliefs, actions, mask, ft.query, loss.horizon)
    queries = loss.belief_mlp(context)
    horizon_of = torch.arange(loss.horizon).expand_as(ft.valid)[ft.valid]
    logits = queries[ft.valid] @ keys.T
    target = ft.target[ft.valid]
    ce = F.cross_entropy(logits, target, reduction="none")
    hit = (logits.argmax(-1) == target).float().detach()
    ones = torch.ones_like(ce, dtype=torch.bool)
    anchor = 0.0 * (queries.sum() + keys.sum())
    result = {"loss": masked_mean(ce, ones) + anchor, "acc": masked_mean(hit, ones)}
    for j in range(loss.horizon):
        result[f"acc_h{j + 1}"] = masked_mean(hit, horizon_of == j)
    return result


# -- the objectives -------------------------------------------------------------------------------------
def _random_batch(lengths: tuple[int, ...], seed: int = 0) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """obs_flat [B, T, 1568] and beliefs [B, T, H] leaves (zero at padding), mask, actions."""
    gen = torch.Generator().manual_seed(seed)
    lengths_t = torch.tensor(lengths)
    b, t = len(lengths), int(lengths_t.max())
    mask = torch.arange(t)[None, :] < lengths_t[:, None]
    obs = torch.relu(torch.randn(b, t, 1568, generator=gen)) * mask[..., None]
    beliefs = torch.tanh(torch.randn(b, t, 32, generator=gen)) * mask[..., None]
    actions = torch.randint(0, 7, (b, t), generator=gen).masked_fill(~mask, PAD_ACTION)
    return obs, beliefs, mask, actions


class _Out:
    """The two fields of AgentOutput the CPC|A objectives read, plus the mask."""

    def __init__(self, obs: Tensor, beliefs: Tensor, mask: Tensor) -> None:
        self.obs_flat, self.beliefs, self.mask = obs, beliefs, mask


@pytest.mark.parametrize("cls, reference", [(CPCALoss, reference_cpca), (CPCASoftmaxLoss, reference_cpca_softmax)])
@pytest.mark.parametrize("horizon", [1, 4, 16])
def test_objective_matches_reference(cls, reference, horizon: int) -> None:
    lengths = (20, 1, 7, 13, 2, 18)
    loss = build_loss(cls(horizon=horizon), make_agent())
    obs, beliefs, mask, actions = _random_batch(lengths)
    batch = TrajectoryBatch(actions=actions, lengths=torch.tensor(lengths), mask=mask)
    with single_thread():
        results, grads = [], []
        for run in ("fast", "reference"):
            o, b = obs.clone().requires_grad_(), beliefs.clone().requires_grad_()
            loss.zero_grad(set_to_none=True)
            gen = torch.Generator().manual_seed(3)
            result = loss(_Out(o, b, mask), batch, gen) if run == "fast" else reference(loss, o, b, mask, actions, gen)
            result["loss"].backward()
            results.append(result)
            grads.append({"obs": o.grad, "beliefs": b.grad, **{n: p.grad for n, p in loss.named_parameters()}})
    fast, ref = results
    assert fast.keys() == ref.keys()
    for key in ref:
        torch.testing.assert_close(fast[key].detach(), ref[key].detach(), msg=f"{cls.__name__}: {key} differs")
    for key, want in grads[1].items():
        torch.testing.assert_close(grads[0][key], want, msg=f"{cls.__name__}: gradient of {key} differs")


# -- the blocked softmax cross-entropy ------------------------------------------------------------------
@pytest.mark.parametrize("block", [1 << 20, 50, 7])  # one block, several, a block narrower than a row
def test_blocked_cross_entropy_matches_f_cross_entropy(monkeypatch, block: int) -> None:
    """Values, arg-max hits and gradients of both factors as ``F.cross_entropy(q @ k.T)``'s, in float64,
    with an uneven upstream gradient, and again on a second backward through the same graph."""
    from embodied_aux_cpca import softmax_ce

    monkeypatch.setattr(softmax_ce, "_BLOCK", block)
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(37, 5, generator=gen, dtype=torch.double, requires_grad=True)
    k = torch.randn(11, 5, generator=gen, dtype=torch.double, requires_grad=True)
    target = torch.randint(0, 11, (37,), generator=gen)
    weight = torch.rand(37, generator=gen, dtype=torch.double) - 0.3
    ce, hit = softmax_ce.blocked_cross_entropy(q, k, target)
    logits = q @ k.T
    ref = F.cross_entropy(logits, target, reduction="none")
    torch.testing.assert_close(ce, ref)
    assert torch.equal(hit, logits.argmax(1) == target) and not hit.requires_grad
    want = torch.autograd.grad((ref * weight).sum(), (q, k))
    for _ in range(2):
        got = torch.autograd.grad((ce * weight).sum(), (q, k), retain_graph=True)
        for g, w in zip(got, want):
            torch.testing.assert_close(g, w)
    assert torch.autograd.gradcheck(lambda a, b: softmax_ce.blocked_cross_entropy(a, b, target)[0], (q, k))


def test_blocked_cross_entropy_without_rows() -> None:
    from embodied_aux_cpca.softmax_ce import blocked_cross_entropy

    q, k = torch.zeros(0, 4, requires_grad=True), torch.randn(6, 4, requires_grad=True)
    ce, hit = blocked_cross_entropy(q, k, torch.zeros(0, dtype=torch.long))
    assert ce.shape == hit.shape == (0,)
    ce.sum().backward()
    assert q.grad.shape == (0, 4) and torch.equal(k.grad, torch.zeros(6, 4))


@pytest.mark.parametrize("cls", [CPCALoss, CPCASoftmaxLoss])
def test_objective_trains_under_bf16_autocast(cls) -> None:
    """``--trainer.precision=bf16-mixed``: the rollout and the cross-entropy run in float32 inside
    autocast (they used to fail on mixed dtypes); the loss is near float32's and every gradient finite."""
    from embodied_aux.losses.testing import assert_trains_under_bf16_autocast, make_batch, run_loss

    agent = make_agent()
    loss = build_loss(cls(horizon=3), agent)
    batch = make_batch((9, 4, 1, 6))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        mixed, _ = run_loss(loss, agent, batch)
    assert mixed["loss"].dtype == torch.float32
    assert_trains_under_bf16_autocast(loss, agent, batch)
