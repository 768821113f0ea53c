"""GRU belief over whole variable-length episodes (packed; no resets inside a sequence)."""
from __future__ import annotations

from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence


class StateEncoder(nn.Module):
    """One-layer GRU (512 hidden by default) run over padded episodes as packed sequences.

    Padded steps never influence real steps, and outputs at padded steps are zero.

    >>> import torch
    >>> enc = StateEncoder(input_size=10, hidden_size=4)
    >>> enc(torch.zeros(2, 5, 10), torch.tensor([5, 2])).shape
    torch.Size([2, 5, 4])
    """

    def __init__(self, input_size: int = 1568, hidden_size: int = 512) -> None:
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.gru = nn.GRU(input_size, hidden_size, num_layers=1, batch_first=True)

    def forward(self, inputs: Tensor, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """inputs [B, T, input_size], lengths [B] -> beliefs [B, T, hidden_size].

        Args:
            h0: optional initial state [B, hidden_size] (zeros when None).
        """
        packed = pack_padded_sequence(inputs, lengths.detach().cpu(), batch_first=True, enforce_sorted=False)
        out, _ = self.gru(packed, None if h0 is None else h0.unsqueeze(0).contiguous())
        out, _ = pad_packed_sequence(out, batch_first=True, total_length=inputs.shape[1])
        return out

    def final(self, inputs: Tensor, lengths: Tensor, h0: Tensor | None = None) -> Tensor:
        """The state after each sequence's last real step: [B, hidden_size]."""
        packed = pack_padded_sequence(inputs, lengths.detach().cpu(), batch_first=True, enforce_sorted=False)
        _, h = self.gru(packed, None if h0 is None else h0.unsqueeze(0).contiguous())
        return h[0]
