"""GRU belief over whole variable-length episodes (no resets inside a sequence)."""
from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence


class StateEncoder(nn.Module):
    """One-layer GRU (512 hidden by default) run over right-padded episodes.

    Padded steps never influence real steps, and outputs at padded steps are zero. Two equivalent
    ways to run it: as packed sequences (cuDNN's fast path on GPU), or over the padded tensor with
    the outputs masked afterwards. With right padding the padded steps come after every real step,
    so real outputs, and gradients through them, are identical either way; on CPU the padded path
    is ~3x faster than PyTorch's packed GRU (``benchmarks/bench_train.py``), so ``mode="auto"``
    packs only on CUDA.

    Args:
        input_size: size of the fused observation embedding (1568).
        hidden_size: belief size (512).
        mode: ``"auto"``, ``"packed"`` or ``"padded"``.

    >>> import torch
    >>> enc = StateEncoder(input_size=10, hidden_size=4)
    >>> enc(torch.zeros(2, 5, 10), torch.tensor([5, 2])).shape
    torch.Size([2, 5, 4])
    """

    def __init__(self, input_size: int = 1568, hidden_size: int = 512, mode: Literal["auto", "packed", "padded"] = "auto") -> None:
        super().__init__()
        if mode not in ("auto", "packed", "padded"):
            raise ValueError(f"mode must be 'auto', 'packed' or 'padded', got {mode!r}")
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.mode = mode
        self.gru = nn.GRU(input_size, hidden_size, num_layers=1, batch_first=True)

    def _packed(self, inputs: Tensor) -> bool:
        return self.mode == "packed" or (self.mode == "auto" and inputs.is_cuda)

    def forward(self, inputs: Tensor, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """inputs [B, T, input_size], lengths [B] -> beliefs [B, T, hidden_size] (zero where padded).

        Args:
            h0: optional initial state [B, hidden_size] (zeros when None).
        """
        h = None if h0 is None else h0.unsqueeze(0).contiguous()
        if self._packed(inputs):
            packed = pack_padded_sequence(inputs, lengths.detach().cpu(), batch_first=True, enforce_sorted=False)
            out, _ = self.gru(packed, h)
            out, _ = pad_packed_sequence(out, batch_first=True, total_length=inputs.shape[1])
            return out
        out, _ = self.gru(inputs, h)
        mask = torch.arange(inputs.shape[1], device=inputs.device)[None, :] < lengths.to(inputs.device)[:, None]
        return out * mask[:, :, None].to(out.dtype)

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
