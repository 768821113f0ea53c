"""A GRU recurrence over packed episodes with a hand-written backward pass (plain torch, CPU-fast).

Why it exists: on CPU, ``nn.GRU`` over a right-padded batch spends its time on padded steps and
on autograd's per-step bookkeeping (~10 recorded ops per step, each replayed in backward). Here

1. the input projection ``x W_ih^T + b_ih`` is one matmul over the *real* steps only, done by
   the caller (`StateEncoder`), so padding costs nothing;
2. episodes are sorted by length and laid out time-major, so the sequences alive at step t are a
   prefix of the batch (PyTorch's ``PackedSequence`` layout): step t is one ``[b_t, H] x [H, 3H]``
   matmul and five fused elementwise ops written into preallocated buffers; the step's matmul
   runs through oneDNN with ``W_hh`` reordered once per pass (`SmallRowsWeight`: 1.3-2x faster
   than ``addmm`` for the 4-34 rows a step has);
3. backward is back-propagation through time written out: per step one matmul for the carried
   gradient and ten elementwise ops (aten's fused tanh/sigmoid backward kernels); the weight
   gradient is one ``[3H, N] x [N, H]`` matmul over all steps at the end, instead of one small
   matmul per step.

The arithmetic is PyTorch's GRU (gate order r, z, n; ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``;
``h' = (1 - z) * n + z * h``), so it uses ``nn.GRU``'s parameters unchanged and checkpoints are
interchangeable. ``tests/test_models.py`` checks values and gradients against ``nn.GRU``.
"""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from embodied_aux.models.small_rows import SmallRowsWeight

# aten's fused backward kernels (one pass each: grad * (1 - y^2), grad * y * (1 - y)), as the rollouts use
_tanh_backward = torch.ops.aten.tanh_backward
_sigmoid_backward = torch.ops.aten.sigmoid_backward


class PackedLayout:
    """Where each real step of a right-padded batch goes in the time-major, length-sorted layout.

    Args:
        lengths: long [B], every length >= 1.

    Attributes:
        order: long [B], batch index of the i-th longest episode (stable for ties).
        batch_sizes: python list, ``batch_sizes[t]`` = episodes still running at step t.
        packed_index: long [N], for the real steps in batch-major order (``x[mask]``), their row
            in the packed layout: ``packed[packed_index] == x[mask]``.
        unpack_index: long [N], its inverse: ``packed == x[mask][unpack_index]``.
        num_steps: N, the number of real steps.

    >>> layout = PackedLayout(torch.tensor([2, 3]))
    >>> layout.order.tolist(), layout.batch_sizes, layout.packed_index.tolist()
    ([1, 0], [2, 2, 1], [1, 3, 0, 2, 4])
    """

    def __init__(self, lengths: Tensor) -> None:
        lengths = lengths.detach().to("cpu", torch.long)
        if lengths.numel() == 0 or int(lengths.min()) < 1:
            raise ValueError(f"every episode length must be >= 1, got {lengths.tolist()}")
        b, t = lengths.numel(), int(lengths.max())
        self.lengths = lengths
        self.order = torch.sort(lengths, descending=True, stable=True).indices
        sorted_lengths = lengths[self.order]
        steps = torch.arange(t)
        alive = steps[:, None] < sorted_lengths[None, :]  # [T, B] in sorted order
        self.batch_sizes: list[int] = alive.sum(1).tolist()
        offsets = torch.cumsum(torch.tensor([0] + self.batch_sizes[:-1]), 0)
        rank = torch.empty(b, dtype=torch.long)
        rank[self.order] = torch.arange(b)
        grid = offsets[None, :] + rank[:, None]  # [B, T]: packed row of (episode, step)
        mask = steps[None, :] < lengths[:, None]
        self.packed_index = grid[mask]
        self.num_steps = int(lengths.sum())
        self.unpack_index = torch.empty_like(self.packed_index)  # packed row -> batch-major real row
        self.unpack_index[self.packed_index] = torch.arange(self.num_steps)

    def to(self, device: torch.device | str) -> "PackedLayout":
        self.order = self.order.to(device)
        self.packed_index = self.packed_index.to(device)
        self.unpack_index = self.unpack_index.to(device)
        return self


class _GRURecurrence(torch.autograd.Function):
    """h_t = GRUCell(gi_t, h_{t-1}) over the packed layout; gi already holds ``x W_ih^T + b_ih``."""

    @staticmethod
    def forward(ctx: Any, gi: Tensor, w_hh: Tensor, b_hh: Tensor, h0: Tensor, batch_sizes: list[int]) -> Tensor:
        n_rows, three_h = gi.shape
        hidden = three_h // 3
        out = gi.new_empty(n_rows, hidden)
        gates = gi.new_empty(n_rows, three_h)  # sigmoid(r), sigmoid(z), tanh(n)
        gh = gi.new_empty(n_rows, three_h)  # W_hh h + b_hh (its n part is needed in backward)
        w_mm = SmallRowsWeight(w_hh, batch_sizes[0])  # h W_hh^T for the few rows of each step
        h = h0
        off = 0
        for bs in batch_sizes:
            rows = slice(off, off + bs)
            h_prev = h[:bs]
            gh_t, g_t, gi_t = gh[rows], gates[rows], gi[rows]
            w_mm(h_prev, b_hh, out=gh_t)
            rz = g_t[:, : 2 * hidden]
            torch.add(gi_t[:, : 2 * hidden], gh_t[:, : 2 * hidden], out=rz)
            rz.sigmoid_()
            n = g_t[:, 2 * hidden:]
            torch.addcmul(gi_t[:, 2 * hidden:], rz[:, :hidden], gh_t[:, 2 * hidden:], out=n)
            n.tanh_()
            h = out[rows]
            torch.lerp(n, h_prev, rz[:, hidden:], out=h)  # (1 - z) * n + z * h_prev
            off += bs
        ctx.batch_sizes = batch_sizes
        ctx.save_for_backward(w_hh, h0, out, gates, gh)
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        w_hh, h0, out, gates, gh = ctx.saved_tensors
        batch_sizes: list[int] = ctx.batch_sizes
        n_rows, three_h = gates.shape
        hidden = three_h // 3
        grad_out = grad_out.contiguous()
        d_gh = gates.new_empty(n_rows, three_h)  # d(W_hh h + b_hh): [dr, dz, dn * r]
        d_gin = gates.new_empty(n_rows, hidden)  # d(gi_n) = dn (pre-tanh)
        dh = h0.new_zeros(h0.shape)  # gradient carried into each episode's state, sorted order
        offsets = [0]
        for bs in batch_sizes[:-1]:
            offsets.append(offsets[-1] + bs)
        w_mm = SmallRowsWeight(w_hh.t(), batch_sizes[0])  # d(gh) W_hh, the carried gradient of each step
        for t in range(len(batch_sizes) - 1, -1, -1):
            bs, off = batch_sizes[t], offsets[t]
            rows = slice(off, off + bs)
            h_prev = h0[:bs] if t == 0 else out[offsets[t - 1]: offsets[t - 1] + bs]
            g = gates[rows]
            r, z, n = g[:, :hidden], g[:, hidden: 2 * hidden], g[:, 2 * hidden:]
            ghn = gh[rows, 2 * hidden:]
            dht = grad_out[rows] + dh[:bs]
            dgh_t = d_gh[rows]
            dn = d_gin[rows]
            direct = dht * z  # the path to h_prev through z * h_prev
            # dn_pre = dht * (1 - z) * (1 - n^2): aten's tanh backward on dht - dht * z
            torch.sub(dht, direct, out=dn)
            _tanh_backward.grad_input(dn, n, grad_input=dn)
            # dz_pre = dht * (h_prev - n) * z * (1 - z)
            dz = dgh_t[:, hidden: 2 * hidden]
            torch.sub(h_prev, n, out=dz).mul_(dht)
            _sigmoid_backward.grad_input(dz, z, grad_input=dz)
            # dr_pre = dn_pre * ghn * r * (1 - r)
            dr = dgh_t[:, :hidden]
            torch.mul(dn, ghn, out=dr)
            _sigmoid_backward.grad_input(dr, r, grad_input=dr)
            torch.mul(dn, r, out=dgh_t[:, 2 * hidden:])
            w_mm(dgh_t, direct, out=dh[:bs])
        d_gi = torch.cat([d_gh[:, : 2 * hidden], d_gin], dim=1) if ctx.needs_input_grad[0] else None
        d_w = d_b = None
        if ctx.needs_input_grad[1]:
            h_prev_all = torch.cat([h0[: batch_sizes[0]]] + [out[offsets[t - 1]: offsets[t - 1] + batch_sizes[t]]
                                                             for t in range(1, len(batch_sizes))])
            d_w = d_gh.t().mm(h_prev_all)
        if ctx.needs_input_grad[2]:
            d_b = d_gh.sum(0)
        return d_gi, d_w, d_b, dh if ctx.needs_input_grad[3] else None, None


def gru_packed(gi: Tensor, w_hh: Tensor, b_hh: Tensor, h0: Tensor, batch_sizes: list[int]) -> Tensor:
    """Run the GRU recurrence over a packed, length-sorted layout.

    Args:
        gi: [N, 3H], the input projection ``x W_ih^T + b_ih`` of every real step, packed rows.
        w_hh, b_hh: ``nn.GRU``'s ``weight_hh_l0`` [3H, H] and ``bias_hh_l0`` [3H].
        h0: [B, H] initial states in *sorted* order (longest episode first).
        batch_sizes: episodes alive at each step (non-increasing).

    Returns:
        [N, H], the hidden state after every real step, packed rows.
    """
    return _GRURecurrence.apply(gi, w_hh, b_hh, h0, batch_sizes)
