"""The recurrence's few-row matmuls and the optimizer step: the plain calls against what the package runs.

Three same-run comparisons, each in interleaved rounds (`embodied_aux.benchmarking.interleaved_times`):

1. one GRU step's product ``[rows, 512] x [512, 1536]`` by ``torch.addmm`` (MKL repacks the weight on
   every call) and by `SmallRowsWeight` (oneDNN, the weight reordered once), at the row counts of a
   probe step (4-16), of a pretraining step (34) and beyond the cut-off (64, 256);
2. the agent GRU's recurrence forward + backward (`gru_packed`) with the path off
   (``SMALL_ROWS = 0``: addmm) and on, for a LeaveAndReturn probe batch (8 episodes of 30-70
   steps), an ObjectNav one (21 of ~24) and a pretraining one (34 of ~64);
3. AdamW's step over the agent's trainable shapes (C=128) and a LeaveAndReturn probe's: the default
   (a per-tensor loop on CPU) against ``fused=True`` (`embodied_aux.pretrain.adamw`).

    python benchmarks/bench_recurrence.py [--repeats 7] [--threads N] [--hidden 512] [--record [PATH]]

``--record`` writes the run's record (`records`): ``figures.matmul`` (per ``rows``: ``addmm_us``,
``reordered_us``, ``round_median``), ``figures.recurrence`` and ``figures.adamw`` (per case
``what``, the two medians in ms and ``round_median``).
"""
from __future__ import annotations

import argparse
import contextlib
import random
import statistics
import sys
from typing import Callable, Iterator

from pathlib import Path

import torch

import embodied_aux.models.small_rows as small_rows
from embodied_aux.benchmarking import format_ratios, interleaved_times, round_ratios
from embodied_aux.cpu_memory import configure_cpu_memory
from embodied_aux.models.gru import PackedLayout, gru_packed
from embodied_aux.models.small_rows import SmallRowsWeight

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import add_record_option, recording  # noqa: E402

ROWS = (4, 8, 16, 34, 64, 256)
#: episode lengths of the timed batches: a LeaveAndReturn probe batch, an ObjectNav one, a pretraining one
BATCHES = {
    "leave_and_return probe (8 episodes)": [70, 66, 61, 57, 52, 49, 44, 31],
    "objectnav probe (21 episodes)": [40, 37, 33, 31, 30, 28, 27, 25, 24, 23, 22, 21, 20, 19, 18, 17, 16, 15, 14, 12, 9],
    "pretraining (34 episodes)": [64] * 34,
}


def _median_ms(times: list[float]) -> float:
    return statistics.median(times) * 1e3


@contextlib.contextmanager
def _small_rows(rows: int) -> Iterator[None]:
    """`small_rows.SMALL_ROWS` set to ``rows`` for the block (0: the recurrence's addmm path)."""
    keep, small_rows.SMALL_ROWS = small_rows.SMALL_ROWS, rows
    try:
        yield
    finally:
        small_rows.SMALL_ROWS = keep


def _compare(name: str, fns: dict[str, Callable[[int], object]], repeats: int, per: float = 1.0, unit: str = "ms") -> dict[str, float]:
    """Print one comparison; return its medians (in ``unit``, keyed ``NAME_UNIT``) and per-round ratios."""
    times = interleaved_times(fns, repeats)
    (a, plain), (b, ours) = times.items()
    print(f"{name:<40} {a} {_median_ms(plain) * per:8.3f} {unit}   {b} {_median_ms(ours) * per:8.3f} {unit}   "
          f"{b} faster by {format_ratios(plain, ours)}")
    mid, low, high = round_ratios(plain, ours)
    return {f"{a}_{unit}": round(_median_ms(plain) * per, 3), f"{b}_{unit}": round(_median_ms(ours) * per, 3),
            "round_median": round(mid, 3), "round_low": round(low, 3), "round_high": round(high, 3)}


def few_row_matmuls(hidden: int, repeats: int) -> list[dict[str, float]]:
    print(f"\n1. one step's [rows, {hidden}] x [{hidden}, {3 * hidden}] (us per call, 50 calls a round)")
    torch.manual_seed(0)
    w, b = torch.randn(3 * hidden, hidden), torch.randn(3 * hidden)
    out: list[dict[str, float]] = []
    for rows in ROWS:
        x = torch.randn(rows, hidden)
        mm = SmallRowsWeight(w, rows)
        if not mm.reordered:
            print("   oneDNN's reordered linear is not available in this torch: nothing to compare")
            return out

        def plain(_: int, x: torch.Tensor = x) -> None:
            for _ in range(50):
                torch.addmm(b, x, w.t())

        def ours(_: int, x: torch.Tensor = x, mm: SmallRowsWeight = mm) -> None:
            with _small_rows(max(ROWS)):  # the reordered call itself at every height, past the cut-off too
                for _ in range(50):
                    mm(x, b)

        out.append({"rows": rows, **_compare(f"   {rows} rows", {"addmm": plain, "reordered": ours}, repeats, per=1e3 / 50, unit="us")})
    return out


def recurrences(hidden: int, repeats: int) -> list[dict[str, object]]:
    print(f"\n2. GRU recurrence forward + backward, H={hidden} (ms), SMALL_ROWS=0 (addmm) against {small_rows.SMALL_ROWS}")
    rng = random.Random(0)
    out: list[dict[str, object]] = []
    for name, lengths in BATCHES.items():
        layout = PackedLayout(torch.tensor(lengths))
        torch.manual_seed(rng.randrange(1000))
        gi = torch.randn(layout.num_steps, 3 * hidden, requires_grad=True)
        w = (torch.randn(3 * hidden, hidden) * hidden ** -0.5).requires_grad_()
        b, h0 = torch.zeros(3 * hidden, requires_grad=True), torch.zeros(len(lengths), hidden)

        def run(rows: int) -> Callable[[int], None]:
            def step(_: int) -> None:
                with _small_rows(rows):
                    gru_packed(gi, w, b, h0, layout.batch_sizes).sum().backward()
            return step

        out.append({"batch": name, **_compare(f"   {name}", {"addmm": run(0), "reordered": run(small_rows.SMALL_ROWS)}, repeats)})
    return out


def optimizer_steps(hidden: int, repeats: int) -> list[dict[str, object]]:
    from embodied_aux.pretrain import adamw

    print("\n3. AdamW step (ms): torch's default on this device against fused (embodied_aux.pretrain.adamw)")
    gru = [(3 * hidden, 1568 + 6), (3 * hidden, hidden), (3 * hidden,), (3 * hidden,)]
    shapes = {
        "agent, C=128 (compressor, GRU, embedding, head)": [(128, 128), (128,), (32, 128), (32,), *gru, (9, 6), (8, hidden), (8,)],
        "leave_and_return probe (goal GRU, fusion, readout)": [*gru, (9, 6), (128, 64), (128,), (32, 128), (32,), (259, hidden), (259,),
                                                               (32, hidden), (32,)],
    }
    out: list[dict[str, object]] = []
    for name, sizes in shapes.items():
        opts = {}
        for kind in ("default", "fused"):
            params = [torch.nn.Parameter(torch.randn(s)) for s in sizes]
            for p in params:
                p.grad = torch.randn(p.shape)
            opts[kind] = torch.optim.AdamW(params, lr=1e-3) if kind == "default" else adamw(params, lr=1e-3, weight_decay=0.0)
        out.append({"what": name, **_compare(f"   {name}", {k: (lambda _, o=o: o.step()) for k, o in opts.items()}, repeats)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="interleaved rounds of each comparison (after a warm-up round)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--hidden", type=int, default=512, help="GRU hidden size (the agent's 512)")
    add_record_option(ap)
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.hidden < 1:
        ap.error("--repeats and --hidden must be >= 1")
    memory = configure_cpu_memory()  # as the embodied-aux command does (embodied_aux.cpu_memory)
    if args.threads:
        torch.set_num_threads(args.threads)
    with recording("bench_recurrence", argv, args.record) as rec:
        print(f"threads={torch.get_num_threads()} {memory} oneDNN={torch.backends.mkldnn.is_available()} SMALL_ROWS={small_rows.SMALL_ROWS} "
              f"torch={torch.__version__}; medians of {args.repeats} rounds, ratio = median of per-round ratios (min-max)")
        rec.figures["matmul"] = few_row_matmuls(args.hidden, args.repeats)
        rec.figures["recurrence"] = recurrences(args.hidden, args.repeats)
        rec.figures["adamw"] = optimizer_steps(args.hidden, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
