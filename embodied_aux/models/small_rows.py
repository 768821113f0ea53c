"""Few-row matmuls against one weight, as a recurrence runs them: oneDNN with the weight reordered once.

A GRU step multiplies the ``b_t`` states still running (4-34 rows in the probe and in pretraining)
by the same 3 MB ``W_hh``, and its backward does the same with the carried gradient. MKL's sgemm,
which ``torch.addmm`` calls on CPU, repacks the whole weight into its panel layout on every call:
at 4 rows a [4, 512] x [512, 1536] product ran at ~30 GFLOP/s and 14 GB/s of weight, a sixth of
the matmul peak and a fifth of the rate at which this machine merely reads the weight. oneDNN's
linear with the weight reordered *once* into its blocked layout
(``torch.ops.mkldnn._reorder_linear_weight``, the call Inductor uses for frozen CPU linears) runs
the same products 1.9x (4 rows), 1.7-1.8x (8), 1.3-1.4x (16 and 34) and 1.1-1.3x (64) faster on
the project's 2-core machine, and 0.9-1.0x at 256 (``benchmarks/bench_recurrence.py``;
docs/performance.md, *Few-row matmuls*); in the whole recurrence, where the small elementwise ops
of a step cost about as much again, that is 1.07-1.16x. So each recurrence reorders its weight once per forward (and once per backward,
the transposed product) and sends the steps of at most `SMALL_ROWS` rows through it; bigger
steps keep ``addmm``.

Only float32 on CPU with oneDNN built and enabled (``torch.backends.mkldnn``); anything else, or an
op this torch lacks, runs ``addmm`` exactly as before. The two kernels sum in different orders, so
float32 results differ in the last bits (tests bound it); float64 never takes this path.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["SMALL_ROWS", "SmallRowsWeight"]

#: steps of at most this many rows use the reordered weight (set 0 to turn the path off, as A/B tests do)
SMALL_ROWS = 48

_available: bool | None = None  # None: not tried yet; False after a failed reorder (an unusual build)


def _onednn_linear_usable(weight: Tensor) -> bool:
    global _available
    if _available is None:
        _available = (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_reorder_linear_weight")
                      and hasattr(torch.ops.mkldnn, "_linear_pointwise"))
    return (_available and SMALL_ROWS > 0 and torch.backends.mkldnn.enabled and weight.device.type == "cpu"
            and weight.dtype == torch.float32 and not torch.is_autocast_enabled("cpu"))


class SmallRowsWeight:
    """``bias + x @ weight.T`` for many small ``x`` against one ``weight`` [out, in] (a view is fine).

    Args:
        weight: [out, in], fixed while this object is used (one forward or one backward pass).
        rows: the most rows any call will have (oneDNN's layout hint; at least 8 is used).

    >>> w = torch.randn(6, 4)
    >>> mm = SmallRowsWeight(w, rows=3)
    >>> x = torch.randn(3, 4)
    >>> torch.allclose(mm(x), x @ w.t(), atol=1e-5)
    True
    """

    def __init__(self, weight: Tensor, rows: int) -> None:
        global _available
        self.weight_t = weight.t()
        self.packed: Tensor | None = None
        if _onednn_linear_usable(weight):
            try:
                self.packed = torch.ops.mkldnn._reorder_linear_weight(weight.detach(), max(int(rows), 8))
            except RuntimeError:  # a build whose oneDNN cannot: addmm from now on
                _available = False

    @property
    def reordered(self) -> bool:
        """Whether calls of up to `SMALL_ROWS` rows go through oneDNN."""
        return self.packed is not None

    def __call__(self, x: Tensor, add: Tensor | None = None, out: Tensor | None = None) -> Tensor:
        """``add + x @ weight.T`` (``add`` [out] or [rows, out], or None), into ``out`` when given."""
        if self.packed is not None and x.shape[0] <= SMALL_ROWS:
            if add is not None and add.dim() == 1:  # a bias: oneDNN adds it in the same pass
                y = torch.ops.mkldnn._linear_pointwise(x, self.packed, add, "none", [], "")
            else:
                y = torch.ops.mkldnn._linear_pointwise(x, self.packed, None, "none", [], "")
                if add is not None:
                    y.add_(add)
            if out is None:
                return y
            return out.copy_(y)
        if add is None:
            return torch.mm(x, self.weight_t) if out is None else torch.mm(x, self.weight_t, out=out)
        return torch.addmm(add, x, self.weight_t) if out is None else torch.addmm(add, x, self.weight_t, out=out)
