"""A GRU over many short sequences at once, from precomputed input gates, with a written-out backward.

Why: the CPC|A rollout (from every query step's belief over its next k actions) and the hindsight
window encoder (over the next n + 1 frames of every step) run a 512-unit GRU over ~1,000 short
sequences per batch. ``nn.GRU`` on CPU would run every sequence to the longest one's length,
project the input again for every (sequence, step), and its autograd backward launches ~20
elementwise kernels per step. Here the sequences are sorted by length so that each step works on
a shrinking prefix (as in a ``PackedSequence``: no step whose output is unused is computed), the
input projection is done once per distinct input row (a frame, or one of the 8 actions), and the
backward pass is BPTT written out with the GRU's closed-form gate derivatives: fewer kernels, the
weight gradient as one large matmul, the same recurrent matmuls. The arithmetic is
``torch.nn.GRU``'s:

    r = sigmoid(gi_r + W_hr h + b_hr),  z = sigmoid(gi_z + W_hz h + b_hz)
    n = tanh(gi_n + r * (W_hn h + b_hn)),  h' = (1 - z) * n + z * h

with ``gi = W_ih x + b_ih`` the precomputed input-gate row. The plugin's tests compare it with
``nn.GRU`` (values and gradients) on random inputs.

Public (``embodied_aux.models``) so objective plugins share it: ``cpca``/``cpca_softmax`` and
``hindsight_traj`` use it. The agent's own belief GRU uses the sibling `embodied_aux.models.gru`
(whole episodes from a zero state, input rows given directly).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

_tanh_backward = torch.ops.aten.tanh_backward
_sigmoid_backward = torch.ops.aten.sigmoid_backward

__all__ = ["PackedRollout", "gru_rollout"]

_FEW_ROWS = 32  # up to this many input-gate rows, their gradient is a one-hot matmul


@dataclass
class PackedRollout:
    """Every state a rollout produced, step-major, laid out as a ``PackedSequence``'s data.

    Attributes:
        data: [sum(batch_sizes), H]: the state after step 0 of every sequence (longest first, in
            ``order``), then after step 1 of those still running, ...
        batch_sizes: how many sequences run at each step (non-increasing; its length is the
            longest sequence's).
        order: long [M]: the sequences sorted by length, longest first (ties in input order).
        lengths: long [M]: each sequence's length, in input order.
    """

    data: Tensor
    batch_sizes: list[int]
    order: Tensor
    lengths: Tensor

    def step_of_rows(self) -> Tensor:
        """long [sum(batch_sizes)]: the step s of every row of ``data``."""
        sizes = torch.tensor(self.batch_sizes, dtype=torch.long, device=self.order.device)
        return torch.repeat_interleave(torch.arange(sizes.numel(), device=sizes.device), sizes)

    def sequence_of_rows(self) -> Tensor:
        """long [sum(batch_sizes)]: which input sequence m every row of ``data`` belongs to."""
        if not self.batch_sizes:
            return self.order[:0]
        return torch.cat([self.order[:m] for m in self.batch_sizes])

    def final(self) -> Tensor:
        """[M, H]: each sequence's last state, in input order (every length must be >= 1)."""
        sizes = torch.tensor([0] + self.batch_sizes[:-1], dtype=torch.long, device=self.order.device)
        starts = torch.cumsum(sizes, 0)  # first row of each step
        lengths = self.lengths[self.order]
        if lengths.numel() and int(lengths[-1]) < 1:
            raise ValueError("final(): every sequence needs at least one step")
        rows = starts[lengths - 1] + torch.arange(lengths.numel(), device=lengths.device)
        last = self.data[rows]
        return torch.empty_like(last).index_copy(0, self.order, last)


class _FusedGRU(torch.autograd.Function):
    """gates [R, 3H], index [S, M] (row of ``gates`` read by sorted sequence m at step s), h0 [M, H] or None."""

    @staticmethod
    def forward(ctx, gates: Tensor, index: Tensor, h0: Tensor | None, w_hh: Tensor, b_hh: Tensor, sizes: list[int]) -> Tensor:  # type: ignore[override]
        hidden = w_hh.shape[1]
        total = sum(sizes)
        out = gates.new_empty(total, hidden)
        rz = gates.new_empty(total, 2 * hidden)
        n = gates.new_empty(total, hidden)
        ghs: list[Tensor] = []  # W_hh h + b_hh of every step (its n part is needed backward)
        w_t = w_hh.t()
        h = h0
        offset = 0
        for s, m in enumerate(sizes):
            sl = slice(offset, offset + m)
            if h is None:  # a zero state: W_hh h + b_hh is b_hh exactly, no matmul
                gh = b_hh.expand(m, 3 * hidden)
            else:
                gh = torch.addmm(b_hh, h[:m], w_t)
            gi = gates.index_select(0, index[s, :m])
            torch.add(gi[:, : 2 * hidden], gh[:, : 2 * hidden], out=rz[sl]).sigmoid_()
            torch.addcmul(gi[:, 2 * hidden :], rz[sl, :hidden], gh[:, 2 * hidden :], out=n[sl]).tanh_()
            if h is None:
                torch.mul(n[sl], 1.0 - rz[sl, hidden:], out=out[sl])  # h' = (1 - z) * n + z * 0
            else:
                torch.lerp(n[sl], h[:m], rz[sl, hidden:], out=out[sl])  # n + z * (h - n)
            ghs.append(gh)
            h = out[sl]
            offset += m
        ctx.sizes = sizes
        ctx.num_rows = gates.shape[0]
        ctx.zero_h0 = h0 is None
        ctx.ghs = ghs
        ctx.save_for_backward(index, h0 if h0 is not None else out[:0], w_hh, out, rz, n)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        index, h0, w_hh, out, rz, n = ctx.saved_tensors
        ghs: list[Tensor] = ctx.ghs
        sizes: list[int] = ctx.sizes
        hidden = w_hh.shape[1]
        zero_h0 = ctx.zero_h0
        need_h0 = not zero_h0 and ctx.needs_input_grad[2]
        total = sum(sizes)
        offsets = [0]
        for m in sizes:
            offsets.append(offsets[-1] + m)
        # d(pre-activations) of every step, gathered so that the weight and gate gradients are one
        # large matmul / scatter each instead of one per step
        dgh_all = grad_out.new_empty(total, 3 * hidden)  # [dr, dz, dn * r]: gradient of W_hh h + b_hh
        dn_all = grad_out.new_empty(total, hidden)  # dn: gradient of the input gates' n part
        carry: Tensor | None = None  # dL/dh entering step s from the steps after it, [sizes[s + 1], H]
        grad_h0 = None
        for s in range(len(sizes) - 1, -1, -1):
            m, sl = sizes[s], slice(offsets[s], offsets[s + 1])
            hp = out[offsets[s - 1] : offsets[s - 1] + m] if s > 0 else (None if zero_h0 else h0[:m])
            r, z = rz[sl, :hidden], rz[sl, hidden:]
            dh = grad_out[sl]
            if carry is not None:
                dh = dh + carry if carry.shape[0] == m else torch.cat([dh[: carry.shape[0]] + carry, dh[carry.shape[0] :]])
            dgh = dgh_all[sl]
            dn = dn_all[sl]
            dh_z = dh * z
            torch.ops.aten.tanh_backward.grad_input(dh - dh_z, n[sl], grad_input=dn)  # through n's tanh
            torch.mul(dn, ghs[s][:, 2 * hidden :], out=dgh[:, :hidden])  # r
            if hp is None:
                torch.mul(dh, n[sl], out=dgh[:, hidden : 2 * hidden]).neg_()  # z: dh * (0 - n)
            else:
                torch.mul(dh, hp - n[sl], out=dgh[:, hidden : 2 * hidden])
            torch.ops.aten.sigmoid_backward.grad_input(dgh[:, : 2 * hidden], rz[sl], grad_input=dgh[:, : 2 * hidden])
            torch.mul(dn, r, out=dgh[:, 2 * hidden :])
            if s > 0 or need_h0:
                carry = torch.addmm(dh_z, dgh, w_hh)
        if need_h0:
            grad_h0 = carry if carry is not None else grad_out.new_zeros(h0.shape)
            if grad_h0.shape[0] < h0.shape[0]:  # sequences of length 0 keep their state: zero gradient here
                grad_h0 = torch.cat([grad_h0, grad_out.new_zeros(h0.shape[0] - grad_h0.shape[0], hidden)])
        # states each step read: h0 (unless zero), then the first sizes[s] states of step s - 1
        first = sizes[0] if (zero_h0 and sizes) else 0
        prev = ([] if zero_h0 or not sizes else [h0[: sizes[0]]]) + [out[offsets[s - 1] : offsets[s - 1] + sizes[s]] for s in range(1, len(sizes))]
        grad_w = dgh_all[first:].t() @ torch.cat(prev) if prev else torch.zeros_like(w_hh)
        grad_b = dgh_all.sum(0)
        rows = torch.cat([index[s, :m] for s, m in enumerate(sizes)]) if sizes else index.new_zeros(0)
        if ctx.num_rows <= _FEW_ROWS:  # a handful of distinct inputs (the actions): a one-hot matmul beats a serial scatter
            one_hot = torch.zeros(ctx.num_rows, total, dtype=grad_out.dtype, device=grad_out.device)
            one_hot[rows, torch.arange(total, device=rows.device)] = 1.0
            grad_gates = torch.cat([one_hot @ dgh_all[:, : 2 * hidden], one_hot @ dn_all], dim=1)
        else:
            grad_gates = grad_out.new_zeros(ctx.num_rows, 3 * hidden)
            grad_gates[:, : 2 * hidden].index_add_(0, rows, dgh_all[:, : 2 * hidden])
            grad_gates[:, 2 * hidden :].index_add_(0, rows, dn_all)
        return grad_gates, None, grad_h0, grad_w, grad_b, None


def gru_rollout(gates: Tensor, index: Tensor, lengths: Tensor, h0: Tensor | None, w_hh: Tensor, b_hh: Tensor) -> PackedRollout:
    """Run a GRU over M sequences; sequence m reads input-gate row ``gates[index[m, s]]`` at step s.

    Args:
        gates: [R, 3H] input-gate rows ``W_ih x + b_ih`` (gradients flow back into them).
        index: long [M, S]: the row sequence m reads at step s (entries at s >= lengths[m] unused).
        lengths: long [M], each in [0, S]: how many steps each sequence runs.
        h0: [M, H] initial states, or None for zeros (which saves the first step's matmuls).
        w_hh, b_hh: the recurrent weight [3H, H] and bias [3H] (``nn.GRU``'s ``*_hh_l0``).

    >>> import torch
    >>> gru = torch.nn.GRU(3, 4, batch_first=True)
    >>> x, lengths = torch.randn(2, 5, 3), torch.tensor([5, 2])
    >>> gates = torch.nn.functional.linear(x.flatten(0, 1), gru.weight_ih_l0, gru.bias_ih_l0)
    >>> index = torch.arange(10).view(2, 5)
    >>> packed = gru_rollout(gates, index, lengths, None, gru.weight_hh_l0, gru.bias_hh_l0)
    >>> packed.batch_sizes, torch.allclose(packed.final()[1], gru(x[1:, :2])[0][0, -1], atol=1e-6)
    ([2, 2, 1, 1, 1], True)
    """
    lengths = lengths.to(torch.long)
    order = torch.sort(lengths, descending=True, stable=True).indices
    longest = int(lengths.max()) if lengths.numel() else 0
    sizes = (lengths[None, :] > torch.arange(longest, device=lengths.device)[:, None]).sum(1).tolist()
    index_sorted = index[order].t()[:longest].contiguous()
    h0_sorted = None if h0 is None else h0[order]
    data = _FusedGRU.apply(gates, index_sorted, h0_sorted, w_hh, b_hh, sizes)
    return PackedRollout(data=data, batch_sizes=sizes, order=order, lengths=lengths)
