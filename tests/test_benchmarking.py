"""`embodied_aux.benchmarking`: what the benchmarks' floors and ratios are computed from."""
from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from embodied_aux.benchmarking import format_ratios, interleaved_times, matmul_flops, matmul_peak, round_ratios
from embodied_aux.models.gru import PackedLayout, gru_packed


def test_a_linear_layer_counts_forward_and_only_the_gradients_asked_for() -> None:
    layer, x = nn.Linear(7, 5), torch.randn(11, 7)
    assert matmul_flops(lambda: layer(x)) == 2 * 11 * 7 * 5
    assert matmul_flops(lambda: layer(x).sum().backward()) == 2 * (2 * 11 * 7 * 5)  # d_W only: x needs no gradient
    x.requires_grad_()
    assert matmul_flops(lambda: layer(x).sum().backward()) == 3 * (2 * 11 * 7 * 5)


def test_in_place_and_out_variants_and_convolutions_are_counted() -> None:
    a, b, c = torch.randn(4, 6), torch.randn(6, 3), torch.zeros(4, 3)
    assert matmul_flops(lambda: c.addmm_(a, b)) == 2 * 4 * 6 * 3
    assert matmul_flops(lambda: torch.addmm(c, a, b, out=torch.empty(4, 3))) == 2 * 4 * 6 * 3
    assert matmul_flops(lambda: torch.baddbmm(torch.zeros(2, 4, 3), a.expand(2, 4, 6), b.expand(2, 6, 3)).sum()) == 2 * 2 * 4 * 6 * 3
    conv = nn.Conv2d(8, 16, 1)
    assert matmul_flops(lambda: conv(torch.randn(3, 8, 7, 7))) == 2 * 3 * 49 * 8 * 16
    assert matmul_flops(lambda: torch.relu(a).sum()) == 0


def test_matmuls_inside_a_hand_written_backward_are_counted() -> None:
    """The agent GRU's recurrence (a custom autograd Function): per real step one [H, 3H] product
    forward, one for the carried gradient, and its share of the weight gradient's single matmul."""
    hidden, lengths = 4, torch.tensor([3, 5, 2])
    layout = PackedLayout(lengths)
    n = layout.num_steps
    gi = torch.randn(n, 3 * hidden, requires_grad=True)
    w, b = torch.randn(3 * hidden, hidden, requires_grad=True), torch.randn(3 * hidden, requires_grad=True)
    h0 = torch.zeros(3, hidden)
    flops = matmul_flops(lambda: gru_packed(gi, w, b, h0, layout.batch_sizes).sum().backward())
    assert flops == 3 * (2 * n * hidden * 3 * hidden)
    assert w.grad is not None and gi.grad is not None  # it ran the real backward, not a dry run


def test_interleaved_rounds_call_every_function_once_per_round_after_a_warm_up() -> None:
    calls: list[tuple[str, int]] = []
    ticks = iter(float(t) for t in range(100))
    times = interleaved_times({"a": lambda i: calls.append(("a", i)), "b": lambda i: calls.append(("b", i))}, 3,
                              clock=lambda: next(ticks))
    assert calls == [("a", 0), ("b", 0), ("a", 1), ("b", 1), ("a", 2), ("b", 2), ("a", 3), ("b", 3)]
    assert times == {"a": [1.0, 1.0, 1.0], "b": [1.0, 1.0, 1.0]}  # each call spans one tick; round 0 not kept


def test_round_ratios_pair_the_rounds() -> None:
    assert round_ratios([3.0, 1.0, 4.0, 2.0], [1.0, 1.0, 2.0, 2.0]) == (1.5, 1.0, 3.0)
    assert format_ratios([3.0, 1.0], [1.0, 1.0]) == "2.00x (1.00-3.00x)"
    with pytest.raises(ValueError, match="equally long"):
        round_ratios([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="non-empty"):
        round_ratios([], [])


def test_the_peak_is_a_positive_finite_rate() -> None:
    peak = matmul_peak(shapes=((64, 64, 64), (128, 32, 64)), repeats=3)
    assert math.isfinite(peak) and peak > 0
