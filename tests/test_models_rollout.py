"""``embodied_aux.models.gru_rollout`` (the packed GRU recurrence the rollout objectives share)
against ``nn.GRU``: every state and every gradient. The plugins that call it test their own
objectives against references; the recurrence itself is tested here, once."""
from __future__ import annotations

import pytest
import torch
from torch.nn import functional as F

from embodied_aux.models import gru_rollout


# -- the rollout --------------------------------------------------------------------------------------
@pytest.mark.parametrize("rows", [9, 40])  # the input-gate gradient's one-hot and scatter paths
@pytest.mark.parametrize("zero_h0", [False, True])
def test_gru_rollout_matches_nn_gru(zero_h0: bool, rows: int) -> None:
    """Every state and every gradient (inputs, initial state, all four GRU tensors) as nn.GRU's, in float64."""
    torch.manual_seed(0)
    seqs, steps, size, hidden = 6, 5, 3, 7
    gru = torch.nn.GRU(size, hidden, batch_first=True).double()
    x = torch.randn(rows, size, dtype=torch.double, requires_grad=True)
    h0 = None if zero_h0 else torch.randn(seqs, hidden, dtype=torch.double, requires_grad=True)
    index = torch.randint(0, rows, (seqs, steps))
    lengths = torch.tensor([5, 1, 3, 5, 0, 2])
    gates = F.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)
    packed = gru_rollout(gates, index, lengths, h0, gru.weight_hh_l0, gru.bias_hh_l0)
    ours = torch.zeros(seqs, steps, hidden, dtype=torch.double).index_put((packed.sequence_of_rows(), packed.step_of_rows()), packed.data)
    ref, _ = gru(x[index], None if h0 is None else h0[None])
    ref = ref * (torch.arange(steps)[None, :] < lengths[:, None])[..., None]
    torch.testing.assert_close(ours, ref)
    weight = torch.randn_like(ref)
    leaves = [x] + ([] if h0 is None else [h0]) + list(gru.parameters())
    for got, want in zip(torch.autograd.grad((ours * weight).sum(), leaves), torch.autograd.grad((ref * weight).sum(), leaves)):
        torch.testing.assert_close(got, want)
    # the final states: each sequence's last real step
    finals = gru_rollout(gates, index, lengths.clamp(min=1), h0, gru.weight_hh_l0, gru.bias_hh_l0).final()
    ref_all, _ = gru(x[index], None if h0 is None else h0[None])
    torch.testing.assert_close(finals, ref_all[torch.arange(seqs), lengths.clamp(min=1) - 1])


def test_gru_rollout_gradcheck() -> None:
    torch.manual_seed(1)
    gru = torch.nn.GRU(2, 3).double()
    gates = torch.randn(4, 9, dtype=torch.double, requires_grad=True)
    h0 = torch.randn(3, 3, dtype=torch.double, requires_grad=True)
    w_hh = gru.weight_hh_l0.detach().clone().requires_grad_()
    b_hh = gru.bias_hh_l0.detach().clone().requires_grad_()
    index = torch.tensor([[0, 1, 2], [3, 3, 0], [1, 0, 0]])
    lengths = torch.tensor([3, 2, 1])
    assert torch.autograd.gradcheck(lambda g, h, w, b: gru_rollout(g, index, lengths, h, w, b).data, (gates, h0, w_hh, b_hh))
