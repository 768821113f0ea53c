"""What the scripts under ``benchmarks/`` share: interleaved timing, per-round ratios, the matmul floor.

Timing on a shared machine: only ratios measured in one run mean anything, so every benchmark
runs its candidates in interleaved rounds (`interleaved_times`) and reports, beside the ratio of
medians, the median and range of the per-round ratios (`round_ratios`): the two ran back to back
in each round, so the range is how far the machine moved the ratio within the run.

The matmul floor answers "how fast could this call possibly be": on CPUs nearly all of a training
step's arithmetic is matrix products, so count the FLOPs of every matmul and convolution the call
executes, forward and backward (`matmul_flops`, PyTorch's ``FlopCounterMode``), and divide by the
best rate a large float32 matmul reaches in the same run (`MatmulPeak`, sampled in every round,
since a shared machine's rate moves by a third within minutes). The same arithmetic
cannot run faster than that (elementwise work and memory traffic only add to it), so a speed
target that needs more than 100 % of the peak over the whole call is out of reach on the machine;
below 100 %, the percentage says how close to the peak the whole call would have to run.
``docs/performance.md`` quotes these figures.
"""
from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

__all__ = ["MatmulPeak", "interleaved_times", "round_ratios", "format_ratios", "matmul_flops", "matmul_peak"]

_aten = torch.ops.aten

#: what `matmul_peak` times: a 1024^3 and the agent GRU's input projection on a 2,048-frame batch
PEAK_SHAPES: tuple[tuple[int, int, int], ...] = ((1024, 1024, 1024), (2048, 1584, 1536))


def interleaved_times(fns: dict[str, Callable[[int], Any]], repeats: int, clock: Callable[[], float] = time.perf_counter) -> dict[str, list[float]]:
    """Seconds of each function in each of ``repeats`` rounds; round 0 (one call each) is a warm-up.

    Every round calls every function once, in the dict's order, with the round's index (a seed),
    so load on the machine spreads over all of them alike.

    >>> ticks = iter(range(100))
    >>> times = interleaved_times({"a": lambda i: None, "b": lambda i: None}, 2, clock=lambda: next(ticks))
    >>> {key: len(v) for key, v in times.items()}
    {'a': 2, 'b': 2}
    """
    times: dict[str, list[float]] = {key: [] for key in fns}
    for i in range(repeats + 1):
        for key, fn in fns.items():
            start = clock()
            fn(i)
            if i:
                times[key].append(clock() - start)
    return times


def round_ratios(slow: list[float], fast: list[float]) -> tuple[float, float, float]:
    """Median, min and max of ``slow[i] / fast[i]`` over the rounds.

    >>> round_ratios([2.0, 3.0, 2.2], [1.0, 2.0, 1.0])
    (2.0, 1.5, 2.2)
    """
    if not slow or len(slow) != len(fast):
        raise ValueError(f"round_ratios: need two equally long, non-empty lists, got {len(slow)} and {len(fast)}")
    ratios = sorted(a / b for a, b in zip(slow, fast))
    return statistics.median(ratios), ratios[0], ratios[-1]


def format_ratios(slow: list[float], fast: list[float]) -> str:
    """`round_ratios` as "median (min-max)".

    >>> format_ratios([2.0, 3.0, 2.2], [1.0, 2.0, 1.0])
    '2.00x (1.50-2.20x)'
    """
    mid, low, high = round_ratios(slow, fast)
    return f"{mid:.2f}x ({low:.2f}-{high:.2f}x)"


def _inplace_addmm(self_shape: Any, a_shape: Any, b_shape: Any, *args: Any, out_shape: Any = None, **kwargs: Any) -> int:
    return 2 * a_shape[0] * a_shape[1] * b_shape[1]


def _inplace_baddbmm(self_shape: Any, a_shape: Any, b_shape: Any, *args: Any, out_shape: Any = None, **kwargs: Any) -> int:
    return 2 * a_shape[0] * a_shape[1] * a_shape[2] * b_shape[2]


def _onednn_linear(x_shape: Any, w_shape: Any, *args: Any, out_shape: Any = None, **kwargs: Any) -> int:
    """``torch.ops.mkldnn._linear_pointwise``: x [..., in] times a reordered weight [out, in]."""
    rows = 1
    for d in x_shape[:-1]:
        rows *= d
    return 2 * rows * x_shape[-1] * w_shape[0]


def _custom_flop_formulas() -> dict[Any, Callable[..., int]]:
    formulas: dict[Any, Callable[..., int]] = {_aten.addmm_: _inplace_addmm, _aten.baddbmm_: _inplace_baddbmm}
    if hasattr(torch.ops.mkldnn, "_linear_pointwise"):  # the recurrences' few-row matmuls (models/small_rows.py)
        formulas[torch.ops.mkldnn._linear_pointwise] = _onednn_linear
    return formulas


def matmul_flops(fn: Callable[[], Any]) -> int:
    """FLOPs (2 per multiply-add) of every matmul and convolution one call of ``fn`` runs, backward included.

    PyTorch's ``FlopCounterMode`` sees every op at the dispatcher, also inside custom autograd
    functions (the GRU rollouts' hand-written backward); its table covers ``mm``, ``addmm`` (also
    with ``out=``), ``bmm``, ``baddbmm`` and convolutions; the in-place ``addmm_`` /
    ``baddbmm_`` the rollouts accumulate with, and oneDNN's linear the recurrences' few-row
    matmuls run (`embodied_aux.models.small_rows`), are added here.

    >>> layer, x = torch.nn.Linear(3, 4), torch.randn(5, 3, requires_grad=True)
    >>> matmul_flops(lambda: layer(x).sum().backward())  # forward, d_x and d_W: 3 x 2 x 5 x 3 x 4
    360
    """
    with FlopCounterMode(display=False, custom_mapping=_custom_flop_formulas()) as counter:
        fn()
    return int(counter.get_total_flops())


def matmul_peak(shapes: tuple[tuple[int, int, int], ...] = PEAK_SHAPES, repeats: int = 7,
                device: torch.device | str = "cpu") -> float:
    """The fastest float32 matmul rate (FLOP/s) this process reaches: the best of ``repeats`` calls of each [m, k] x [k, n].

    The best, not the median: a floor computed from it is a bound no run can beat. The second
    shape is the agent GRU's input projection on a 2,048-frame batch, the step's largest matmul.
    On CUDA each call is timed between two synchronizations.
    """
    device = torch.device(device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    best = 0.0
    for m, k, n in shapes:
        a, b = torch.randn(m, k, device=device), torch.randn(k, n, device=device)
        out = torch.empty(m, n, device=device)
        torch.mm(a, b, out=out)
        for _ in range(repeats):
            sync()
            start = time.perf_counter()
            torch.mm(a, b, out=out)
            sync()
            best = max(best, 2.0 * m * k * n / (time.perf_counter() - start))
    return best


class MatmulPeak:
    """The best `matmul_peak` seen so far in a run; each call samples it again.

    Pass it as one more function of `interleaved_times`'s rounds, so the peak is taken over the
    same minutes as the timings: a VM's matmul rate moved between 117 and 182 GFLOP/s from one
    run to the next here, and a floor from a slow moment would call reachable targets out of reach.

    >>> peak = MatmulPeak(shapes=((32, 32, 32),), repeats=1)
    >>> peak(0); peak.best > 0
    True
    """

    def __init__(self, shapes: tuple[tuple[int, int, int], ...] = PEAK_SHAPES, repeats: int = 3,
                 device: torch.device | str = "cpu") -> None:
        self.shapes, self.repeats, self.device = shapes, repeats, device
        self.best = 0.0

    def __call__(self, i: int = 0) -> None:
        self.best = max(self.best, matmul_peak(self.shapes, self.repeats, self.device))
