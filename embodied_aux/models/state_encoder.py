"""GRU belief over whole variable-length episodes (no resets inside a sequence)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, Union

import torch
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from embodied_aux.models.gru import PackedLayout, gru_packed

Mode = Literal["auto", "fused", "packed", "padded"]
#: a GRU input given whole, or as its column blocks (see `input_projection`)
Inputs = Union[Tensor, Sequence[Tensor]]

#: the fused path pads the GRU's input width to a multiple of this many elements (64 bytes in float32)
ALIGN_INPUT = 16
#: with a frozen weight (a probe's GRU), padding pays from this many rows on (only d_rows gains)
PAD_MIN_ROWS = 1024


def _pad_width(width: int, num_rows: int, weight: Tensor, rows_need_grad: bool) -> int:
    """How many zero columns `input_projection` appends (0 where padding does not pay; see there)."""
    pad = -width % ALIGN_INPUT
    if pad and torch.is_grad_enabled() and (weight.requires_grad or (rows_need_grad and num_rows >= PAD_MIN_ROWS)):
        return pad
    return 0


def input_projection(rows: Inputs, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``rows @ weight.T + bias``, the inner width zero-padded to a multiple of `ALIGN_INPUT` where it pays.

    Why pad: with the previous-action embedding the GRU reads 1568 + 6 = 1574 columns, and MKL's
    backward matmuls write [N, 1574] and [1536, 1574] results with unaligned rows: on two AVX2
    cores they ran at ~133 GFLOP/s against ~170 for 1576 or 1584 columns (~35 ms of a 2,048-frame
    step; docs/performance.md). Zero columns add exact zeros, so values and gradients are the
    unpadded product's (bit for bit in the measurement). Only backward gains and the padding
    copies (~3 ms for the weight) are paid every call, so it pads only when the weight's
    gradient is wanted, or the rows' with at least `PAD_MIN_ROWS` of them (a frozen probe GRU
    on 512-frame batches ran 2 % slower padded); never without autograd.

    ``rows`` may also be given as its column blocks (``[observation, previous-action embedding]``),
    when some of them need no gradient: a probe's frozen observation beside its trained goal GRU's
    action embedding, or its frozen embedding beside the trained fusion's output. Autograd would
    compute the whole concatenation's gradient, a [N, 1536] x [1536, 1574] matmul, to keep 6 of
    its columns (~7 ms of a LeaveAndReturn probe step); here each block that needs one gets its
    own, ``grad @ weight[:, block]``. The forward, the weight's and the bias's gradients are
    computed exactly as for the concatenation, and a block's gradient over whole 16-column tiles,
    which with MKL gave its columns of the concatenation's bit for bit (measured at 7-1,100 rows,
    except the 1,568-column block against a frozen unpadded weight at 7 rows), so a probe trains
    as it did before.

    >>> import torch
    >>> x, w, b = torch.randn(3, 5), torch.randn(4, 5), torch.randn(4)
    >>> torch.allclose(input_projection(x, w, b), x @ w.T + b)
    True
    >>> torch.allclose(input_projection((x[:, :3], x[:, 3:]), w, b), x @ w.T + b)
    True
    """
    if not isinstance(rows, Tensor):
        parts = tuple(rows)
        needs = [p.requires_grad for p in parts]
        # under autocast the concatenation's autograd handles the casts (backward's dtypes follow them)
        if torch.is_grad_enabled() and any(needs) and not all(needs) and not torch.is_autocast_enabled(parts[0].device.type):
            pad = _pad_width(sum(p.shape[-1] for p in parts), parts[0].shape[0], weight, True)
            return _BlockProjection.apply(pad, weight, bias, *parts)
        rows = torch.cat(parts, dim=-1)
    pad = _pad_width(rows.shape[-1], rows.shape[0], weight, rows.requires_grad)
    if pad:
        rows, weight = nn.functional.pad(rows, (0, pad)), nn.functional.pad(weight, (0, pad))
    return nn.functional.linear(rows, weight, bias)


class _BlockProjection(torch.autograd.Function):
    """`input_projection` of column blocks of which only some need a gradient (see there)."""

    @staticmethod
    def forward(ctx, pad: int, weight: Tensor, bias: Tensor | None, *parts: Tensor) -> Tensor:  # type: ignore[override]
        rows = torch.cat(parts, dim=-1)
        padded = weight
        if pad:
            rows, padded = nn.functional.pad(rows, (0, pad)), nn.functional.pad(weight, (0, pad))
        ctx.widths = [p.shape[-1] for p in parts]
        ctx.has_bias = bias is not None
        ctx.save_for_backward(rows if ctx.needs_input_grad[1] else None, weight)
        return nn.functional.linear(rows, padded, bias)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        rows, weight = ctx.saved_tensors
        # as autograd's linear backward computes them: grad^T rows for the weight, the column sums for the bias
        grad_weight = grad.t().mm(rows)[:, : weight.shape[1]] if ctx.needs_input_grad[1] else None
        grad_bias = grad.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        grads: list[Tensor | None] = []
        start = 0
        for i, width in enumerate(ctx.widths):
            stop = start + width
            if ctx.needs_input_grad[3 + i]:
                # over whole 16-column tiles, as in the concatenation's product: MKL then gives its
                # columns bit for bit (a bare 6-column product rounds differently)
                wide = -(-stop // ALIGN_INPUT) * ALIGN_INPUT
                if wide <= weight.shape[1]:
                    columns = weight[:, start:wide]
                else:
                    columns = nn.functional.pad(weight[:, start:stop], (0, wide - stop))
                grads.append(grad.mm(columns)[:, :width])
            else:
                grads.append(None)
            start = stop
        return (None, grad_weight, grad_bias, *grads)


class StateEncoder(nn.Module):
    """One-layer GRU (512 hidden by default) run over right-padded episodes.

    Padded steps never influence real steps, and outputs at padded steps are zero. Three
    equivalent ways to run it, all on ``nn.GRU``'s parameters (so checkpoints do not depend on it):

    - ``"fused"``: the input projection once over the real steps only (`input_projection`), then
      the recurrence over length-sorted packed steps with a hand-written backward
      (`embodied_aux.models.gru`); the fastest on CPU (``benchmarks/bench_train.py``; docs/performance.md);
    - ``"packed"``: PyTorch's ``PackedSequence`` GRU, cuDNN's fast path on GPU;
    - ``"padded"``: ``nn.GRU`` over the padded tensor with outputs masked afterwards (with right
      padding the padded steps come after every real step, so real outputs are identical).

    ``mode="auto"`` packs on CUDA and fuses elsewhere.

    Args:
        input_size: size of the fused observation embedding (1568, +6 with a previous-action embedding).
        hidden_size: belief size (512).
        mode: ``"auto"``, ``"fused"``, ``"packed"`` or ``"padded"``.

    >>> import torch
    >>> enc = StateEncoder(input_size=10, hidden_size=4)
    >>> enc(torch.zeros(2, 5, 10), torch.tensor([5, 2])).shape
    torch.Size([2, 5, 4])
    """

    def __init__(self, input_size: int = 1568, hidden_size: int = 512, mode: Mode = "auto") -> None:
        super().__init__()
        if mode not in ("auto", "fused", "packed", "padded"):
            raise ValueError(f"mode must be 'auto', 'fused', 'packed' or 'padded', got {mode!r}")
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.mode = mode
        self.gru = nn.GRU(input_size, hidden_size, num_layers=1, batch_first=True)

    def _mode(self, device: torch.device) -> str:
        if self.mode == "auto":
            return "packed" if device.type == "cuda" else "fused"
        return self.mode

    def forward(self, inputs: Inputs, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """inputs [B, T, input_size], lengths [B] -> beliefs [B, T, hidden_size] (zero where padded).

        Args:
            inputs: the padded input, or its column blocks (a sequence of [B, T, d_i] with the
                d_i summing to ``input_size``): a block that needs no gradient then gets none
                (`input_projection`; on the fused path, elsewhere they are concatenated).
            h0: optional initial state [B, hidden_size] (zeros when None).
        """
        blocks = (inputs,) if isinstance(inputs, Tensor) else tuple(inputs)
        device = blocks[0].device
        mode = self._mode(device)
        mask = torch.arange(blocks[0].shape[1], device=device)[None, :] < lengths.to(device)[:, None]
        if mode == "fused":
            rows = self.forward_rows(blocks[0][mask] if len(blocks) == 1 else [b[mask] for b in blocks], lengths, h0)
            out = rows.new_zeros((*mask.shape, self.hidden_size))
            out[mask] = rows
            return out
        inputs = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=-1)
        h = None if h0 is None else h0.unsqueeze(0).contiguous()
        if mode == "packed":
            packed = pack_padded_sequence(inputs, lengths.detach().cpu(), batch_first=True, enforce_sorted=False)
            out, _ = self.gru(packed, h)
            out, _ = pad_packed_sequence(out, batch_first=True, total_length=inputs.shape[1])
            return out
        out, _ = self.gru(inputs, h)
        return out * mask[:, :, None].to(out.dtype)

    def forward_rows(self, rows: Inputs, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """The GRU over real steps only: rows [N, input_size] (or its column blocks, as `forward`'s) -> [N, hidden_size].

        ``rows`` are the real steps in batch-major order (``inputs[mask]`` of a padded batch with
        these ``lengths``), and so are the outputs. Nothing is ever computed for padding.
        """
        first = rows if isinstance(rows, Tensor) else rows[0]
        if self._mode(first.device) != "fused":
            joined = rows if isinstance(rows, Tensor) else torch.cat(tuple(rows), dim=-1)
            mask = torch.arange(int(lengths.max()), device=first.device)[None, :] < lengths.to(first.device)[:, None]
            padded = joined.new_zeros((*mask.shape, joined.shape[-1]))
            padded[mask] = joined
            return self.forward(padded, lengths, h0)[mask]
        layout = PackedLayout(lengths).to(first.device)
        gru = self.gru
        gi = input_projection(rows, gru.weight_ih_l0, gru.bias_ih_l0).index_select(0, layout.unpack_index)
        h = first.new_zeros(lengths.numel(), self.hidden_size) if h0 is None else h0.index_select(0, layout.order)
        # the recurrence runs in float32 (or wider): under autocast only the input projection is low precision
        dtype = torch.promote_types(gru.weight_hh_l0.dtype, torch.float32)
        with torch.autocast(device_type=first.device.type, enabled=False):
            out = gru_packed(gi.to(dtype), gru.weight_hh_l0.to(dtype), gru.bias_hh_l0.to(dtype), h.to(dtype), layout.batch_sizes)
        return out.index_select(0, layout.packed_index)

    def final(self, inputs: Inputs, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """The state after each sequence's last real step: [B, hidden_size] (``inputs`` as `forward`'s)."""
        out = self.forward(inputs, lengths, h0)
        idx = (lengths.to(out.device) - 1).clamp(min=0)
        return out[torch.arange(out.shape[0], device=out.device), idx]

    def step(self, inputs: Tensor, h: Tensor | None = None) -> Tensor:
        """One step for a batch of live episodes (closed-loop rollouts): inputs [B, input_size] and
        state [B, hidden_size] (zeros when None) -> the new state, which is also the belief B_t."""
        _, h_new = self.gru(inputs[:, None, :], None if h is None else h.unsqueeze(0).contiguous())
        return h_new.squeeze(0)
