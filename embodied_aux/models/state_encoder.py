"""GRU belief over whole variable-length episodes (no resets inside a sequence)."""
from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from embodied_aux.models.gru import PackedLayout, gru_packed

Mode = Literal["auto", "fused", "packed", "padded"]

#: the fused path pads the GRU's input width to a multiple of this many elements (64 bytes in float32)
ALIGN_INPUT = 16
#: with a frozen weight (a probe's GRU), padding pays from this many rows on (only d_rows gains)
PAD_MIN_ROWS = 1024


def input_projection(rows: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``rows @ weight.T + bias``, the inner width zero-padded to a multiple of `ALIGN_INPUT` where it pays.

    Why: with the previous-action embedding the GRU reads 1568 + 6 = 1574 columns, and MKL's
    backward matmuls write [N, 1574] and [1536, 1574] results with unaligned rows: on two AVX2
    cores they ran at ~133 GFLOP/s against ~170 for 1576 or 1584 columns (~35 ms of a 2,048-frame
    step; docs/performance.md). Zero columns add exact zeros, so values and gradients are the
    unpadded product's (bit for bit in the measurement). Only backward gains and the padding
    copies (~3 ms for the weight) are paid every call, so it pads only when the weight's
    gradient is wanted, or the rows' with at least `PAD_MIN_ROWS` of them (a frozen probe GRU
    on 512-frame batches ran 2 % slower padded); never without autograd.

    >>> import torch
    >>> x, w, b = torch.randn(3, 5), torch.randn(4, 5), torch.randn(4)
    >>> torch.allclose(input_projection(x, w, b), x @ w.T + b)
    True
    """
    pad = -rows.shape[-1] % ALIGN_INPUT
    if pad and torch.is_grad_enabled() and (weight.requires_grad or (rows.requires_grad and rows.shape[0] >= PAD_MIN_ROWS)):
        rows, weight = nn.functional.pad(rows, (0, pad)), nn.functional.pad(weight, (0, pad))
    return nn.functional.linear(rows, weight, bias)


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

    def forward(self, inputs: Tensor, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """inputs [B, T, input_size], lengths [B] -> beliefs [B, T, hidden_size] (zero where padded).

        Args:
            h0: optional initial state [B, hidden_size] (zeros when None).
        """
        mode = self._mode(inputs.device)
        mask = torch.arange(inputs.shape[1], device=inputs.device)[None, :] < lengths.to(inputs.device)[:, None]
        if mode == "fused":
            rows = self.forward_rows(inputs[mask], lengths, h0)
            out = rows.new_zeros((*mask.shape, self.hidden_size))
            out[mask] = rows
            return out
        h = None if h0 is None else h0.unsqueeze(0).contiguous()
        if mode == "packed":
            packed = pack_padded_sequence(inputs, lengths.detach().cpu(), batch_first=True, enforce_sorted=False)
            out, _ = self.gru(packed, h)
            out, _ = pad_packed_sequence(out, batch_first=True, total_length=inputs.shape[1])
            return out
        out, _ = self.gru(inputs, h)
        return out * mask[:, :, None].to(out.dtype)

    def forward_rows(self, rows: Tensor, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """The GRU over real steps only: rows [N, input_size] -> [N, hidden_size].

        ``rows`` are the real steps in batch-major order (``inputs[mask]`` of a padded batch with
        these ``lengths``), and so are the outputs. Nothing is ever computed for padding.
        """
        if self._mode(rows.device) != "fused":
            mask = torch.arange(int(lengths.max()), device=rows.device)[None, :] < lengths.to(rows.device)[:, None]
            padded = rows.new_zeros((*mask.shape, rows.shape[-1]))
            padded[mask] = rows
            return self.forward(padded, lengths, h0)[mask]
        layout = PackedLayout(lengths).to(rows.device)
        gru = self.gru
        gi = input_projection(rows, gru.weight_ih_l0, gru.bias_ih_l0).index_select(0, layout.unpack_index)
        h = rows.new_zeros(lengths.numel(), self.hidden_size) if h0 is None else h0.index_select(0, layout.order)
        # the recurrence runs in float32 (or wider): under autocast only the input projection is low precision
        dtype = torch.promote_types(gru.weight_hh_l0.dtype, torch.float32)
        with torch.autocast(device_type=rows.device.type, enabled=False):
            out = gru_packed(gi.to(dtype), gru.weight_hh_l0.to(dtype), gru.bias_hh_l0.to(dtype), h.to(dtype), layout.batch_sizes)
        return out.index_select(0, layout.packed_index)

    def final(self, inputs: Tensor, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """The state after each sequence's last real step: [B, hidden_size]."""
        out = self.forward(inputs, lengths, h0)
        idx = (lengths.to(out.device) - 1).clamp(min=0)
        return out[torch.arange(out.shape[0], device=out.device), idx]

    def step(self, inputs: Tensor, h: Tensor | None = None) -> Tensor:
        """One step for a batch of live episodes (closed-loop rollouts): inputs [B, input_size] and
        state [B, hidden_size] (zeros when None) -> the new state, which is also the belief B_t."""
        _, h_new = self.gru(inputs[:, None, :], None if h is None else h.unsqueeze(0).contiguous())
        return h_new.squeeze(0)
