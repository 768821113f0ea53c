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

The training steps themselves (`pretrain_step`, `probe_step`: forward, backward and AdamW as the
Lightning loop runs them, without its logging) and `time_steps`, which times one over a stream of
batches in wall and CPU time, are shared by ``benchmarks/`` and by the study's bench stage
(`embodied_aux.study.bench`), so "the bench step" is one piece of code wherever it is quoted.
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import torch
from torch.utils.flop_counter import FlopCounterMode

__all__ = ["MatmulPeak", "StepTiming", "interleaved_times", "round_ratios", "format_ratios", "matmul_flops", "matmul_peak",
           "pretrain_step", "probe_step", "time_steps"]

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


@dataclass
class StepTiming:
    """Real frames, steps, wall and CPU seconds (this process, all its threads) of timed steps."""

    frames: int = 0
    steps: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def frames_per_cpu_s(self) -> float:
        return self.frames / self.cpu_s if self.cpu_s > 0 else float("nan")


def time_steps(step: Callable[[Any], Any], batches: Iterable[Any], warmup: int = 3, min_steps: int | None = None,
               min_frames: int | None = None, max_steps: int | None = None) -> StepTiming:
    """Run ``step`` on each batch in turn; time all but the first ``warmup`` calls.

    Only the calls are timed (fetching the next batch is not), in wall time and in this process's
    CPU time (``time.process_time``: every thread, the figure a job's ``wait4`` CPU-seconds compare
    with). Stops once the timed steps reach ``min_steps`` and ``min_frames`` real frames (those of
    the two that are given), after ``max_steps`` timed steps, or when the batches run out.

    >>> class B: num_frames = 10
    >>> t = time_steps(lambda b: sum(range(1000)), [B()] * 5, warmup=1)
    >>> (t.steps, t.frames)
    (4, 40)
    >>> time_steps(lambda b: None, [B()] * 9, warmup=1, min_steps=2, min_frames=25).steps
    3
    """
    timing = StepTiming()
    for i, batch in enumerate(batches):
        t0, c0 = time.perf_counter(), time.process_time()
        step(batch)
        if i < warmup:
            continue
        timing.wall_s += time.perf_counter() - t0
        timing.cpu_s += time.process_time() - c0
        timing.frames += int(batch.num_frames)
        timing.steps += 1
        enough = (min_steps is not None or min_frames is not None) and timing.steps >= (min_steps or 0) \
            and timing.frames >= (min_frames or 0)
        if enough or (max_steps is not None and timing.steps >= max_steps):
            break
    return timing


def pretrain_step(module: Any, seed: int = 0) -> Callable[[Any], None]:
    """One `PretrainModule` training step on a batch: forward with a seeded generator, backward,
    AdamW, the objective's post-step update (``AuxLoss.after_optimizer_step``), grads cleared."""
    opt = module.configure_optimizers()
    gen = torch.Generator().manual_seed(seed)

    def step(batch: Any) -> None:
        _, result = module(batch, gen)
        result["loss"].backward()
        opt.step()
        module.loss.after_optimizer_step(module.agent)
        opt.zero_grad(set_to_none=True)

    return step


def probe_step(module: Any) -> Callable[[Any], None]:
    """One `ProbeModule` training step on a batch: the k-step targets, forward, cross-entropy over the
    scored steps, backward, AdamW. A frozen probe's pretrained modules are frozen first, as its
    Trainer's `FreezePretrained` does; metrics and logging (the loop's, not the step's) are left out."""
    import torch.nn.functional as F

    from embodied_aux.probe.module import batch_targets
    from embodied_aux.probe.vocab import IGNORE

    if not module.hparams.get("end_to_end", False):
        module.net.freeze()
    module.train()
    opt = module.configure_optimizers()

    def step(batch: Any) -> None:
        targets = batch_targets(batch, module.net)
        valid = targets != IGNORE
        logits = module(batch)[valid]
        if logits.shape[0]:
            F.cross_entropy(logits, targets[valid]).backward()
            opt.step()
        opt.zero_grad(set_to_none=True)

    return step
