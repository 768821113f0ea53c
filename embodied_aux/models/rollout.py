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


def _forward_buffers(gates: Tensor, index: Tensor, h0: Tensor | None, w_hh: Tensor, b_hh: Tensor, sizes: list[int]) -> tuple[Tensor, Tensor, Tensor]:
    """The forward pass: every state [total, H], and the buffers backward reads, ``g`` [total, 3H] and ``n`` [total, H]."""
    hidden = w_hh.shape[1]
    total = sum(sizes)
    out = gates.new_empty(total, hidden)
    g = gates.new_empty(total, 3 * hidden)  # sigmoid(r), sigmoid(z), W_hn h + b_hn
    n = gates.new_empty(total, hidden)  # tanh(n)
    table = torch.cat([gates[:, : 2 * hidden] + b_hh[: 2 * hidden], b_hh[2 * hidden :].expand(gates.shape[0], hidden)], dim=1)
    gates_n = gates[:, 2 * hidden :].contiguous()
    w_t = w_hh.t().contiguous()  # [H, 3H]: a row-major operand runs faster than the transposed view
    h = h0
    offset = 0
    for s, m in enumerate(sizes):
        sl = slice(offset, offset + m)
        idx = index[s, :m]
        g_s, n_s = g[sl], n[sl]
        torch.index_select(table, 0, idx, out=g_s)
        if h is not None:  # a zero state adds nothing: W_hh h + b_hh is b_hh exactly
            g_s.addmm_(h[:m], w_t)
        rz = g_s[:, : 2 * hidden].sigmoid_()
        torch.index_select(gates_n, 0, idx, out=n_s)
        n_s.addcmul_(rz[:, :hidden], g_s[:, 2 * hidden :]).tanh_()
        if h is None:
            torch.addcmul(n_s, rz[:, hidden:], n_s, value=-1.0, out=out[sl])  # h' = (1 - z) * n + z * 0
        else:
            torch.lerp(n_s, h[:m], rz[:, hidden:], out=out[sl])  # n + z * (h - n)
        h = out[sl]
        offset += m
    return out, g, n


class _FusedGRU(torch.autograd.Function):
    """gates [R, 3H], index [S, M] (row of ``gates`` read by sorted sequence m at step s), h0 [M, H] or None.

    Memory is the cost to watch on CPU: a fresh buffer of tens of MB is paid for in page faults
    when first written (on a loaded 2-core machine that cost as much as the arithmetic on it), so
    forward writes into three buffers only, and backward allocates nothing of the rows' size: it
    overwrites the forward's gate buffers with the gradients (a second backward through the same
    graph, as ``retain_graph=True`` or ``gradcheck`` make, recomputes them first).

    Forward (`_forward_buffers`), per step: gather ``[gi_r + b_hr, gi_z + b_hz, b_hn]`` for the step's rows into ``g``
    and add ``h W_hh^T`` into it in place, giving r/z pre-activations and ``W_hn h + b_hn`` from
    one matmul; then ``sigmoid``, ``n = tanh(gi_n + r * (W_hn h + b_hn))``, ``h' = lerp(n, h, z)``.
    """

    @staticmethod
    def forward(ctx, gates: Tensor, index: Tensor, h0: Tensor | None, w_hh: Tensor, b_hh: Tensor, sizes: list[int]) -> Tensor:  # type: ignore[override]
        out, g, n = _forward_buffers(gates, index, h0, w_hh, b_hh, sizes)
        ctx.sizes = sizes
        ctx.num_rows = gates.shape[0]
        ctx.zero_h0 = h0 is None
        ctx.buffers = (g, n)  # not saved tensors: backward overwrites them (see the class docstring)
        ctx.save_for_backward(gates, index, h0 if h0 is not None else out[:0], w_hh, b_hh, out)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        gates, index, h0, w_hh, b_hh, out = ctx.saved_tensors
        sizes: list[int] = ctx.sizes
        if ctx.buffers is None:  # a second backward through the same graph (retain_graph): recompute them
            _, g, n = _forward_buffers(gates, index, None if ctx.zero_h0 else h0, w_hh, b_hh, sizes)
        else:
            g, n = ctx.buffers
            ctx.buffers = None
        hidden = w_hh.shape[1]
        zero_h0 = ctx.zero_h0
        need_h0 = not zero_h0 and ctx.needs_input_grad[2]
        total = sum(sizes)
        offsets = [0]
        for m in sizes:
            offsets.append(offsets[-1] + m)
        width = sizes[0] if sizes else 0
        # per-step work space, reused by every step: the carried gradient (ping-pong) and two temporaries
        dh_bufs = [grad_out.new_empty(width, hidden), grad_out.new_empty(width, hidden)]
        tmp_a, tmp_c = grad_out.new_empty(width, hidden), grad_out.new_empty(width, hidden)
        grad_w = torch.zeros_like(w_hh)
        grad_h0 = None
        carry = None  # dL/dh_{s} from the steps after s: [sizes[s + 1], H], in a dh buffer
        for s in range(len(sizes) - 1, -1, -1):
            m, sl = sizes[s], slice(offsets[s], offsets[s + 1])
            dh = dh_bufs[s % 2][:m]
            if carry is None:
                dh.copy_(grad_out[sl])
            else:  # carry lives in the first rows of this very buffer
                k = carry.shape[0]
                dh[:k].add_(grad_out[offsets[s] : offsets[s] + k])
                dh[k:].copy_(grad_out[offsets[s] + k : offsets[s + 1]])
            g_s, n_s = g[sl], n[sl]
            r, z, ghn = g_s[:, :hidden], g_s[:, hidden : 2 * hidden], g_s[:, 2 * hidden :]
            hp = None if s == 0 and zero_h0 else (h0[:m] if s == 0 else out[offsets[s - 1] : offsets[s - 1] + m])
            a, c = tmp_a[:m], tmp_c[:m]
            torch.mul(dh, z, out=a)  # dh * z: the direct path to h_prev
            # z: dh * (h_prev - n) * z (1 - z), written over z
            if hp is None:
                torch.mul(n_s, dh, out=c).neg_()
            else:
                torch.sub(hp, n_s, out=c).mul_(dh)
            _sigmoid_backward.grad_input(c, z, grad_input=z)
            # n: d(pre-tanh n) = dh (1 - z) (1 - n^2), written over n (it is d(gi_n))
            torch.sub(dh, a, out=c)
            _tanh_backward.grad_input(c, n_s, grad_input=n_s)
            torch.mul(n_s, ghn, out=c)  # dn * (W_hn h + b_hn), for r
            torch.mul(n_s, r, out=ghn)  # d(W_hn h + b_hn) = dn * r, written over it
            _sigmoid_backward.grad_input(c, r, grad_input=r)  # r: dn * ghn * r (1 - r), written over r
            # g_s is now d(W_hh h + b_hh) of this step
            if hp is not None:
                grad_w.addmm_(g_s.t(), hp)
            if s > 0:
                carry = dh_bufs[(s - 1) % 2][:m]
                torch.addmm(a, g_s, w_hh, out=carry)
            elif need_h0:
                grad_h0 = torch.addmm(a, g_s, w_hh)
        if need_h0:
            if grad_h0 is None:
                grad_h0 = grad_out.new_zeros(h0.shape)
            if grad_h0.shape[0] < h0.shape[0]:  # sequences of length 0 keep their state: zero gradient here
                grad_h0 = torch.cat([grad_h0, grad_out.new_zeros(h0.shape[0] - grad_h0.shape[0], hidden)])
        grad_b = g.sum(0)
        rows = torch.cat([index[s, :m] for s, m in enumerate(sizes)]) if sizes else index.new_zeros(0)
        if ctx.num_rows <= _FEW_ROWS:  # a handful of distinct inputs (the actions): a one-hot matmul beats a serial scatter
            one_hot = torch.zeros(ctx.num_rows, total, dtype=grad_out.dtype, device=grad_out.device)
            one_hot[rows, torch.arange(total, device=rows.device)] = 1.0
            grad_gates = torch.cat([one_hot @ g[:, : 2 * hidden], one_hot @ n], dim=1)
        else:
            grad_gates = grad_out.new_zeros(ctx.num_rows, 3 * hidden)
            grad_gates[:, : 2 * hidden].index_add_(0, rows, g[:, : 2 * hidden])
            grad_gates[:, 2 * hidden :].index_add_(0, rows, n)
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
    # the recurrence runs in float32 (or wider), as the agent's own GRU does: under autocast only
    # whatever made ``gates`` is low precision
    dtype = torch.promote_types(w_hh.dtype, torch.float32)
    h0_sorted = None if h0 is None else h0[order].to(dtype)
    with torch.autocast(device_type=gates.device.type, enabled=False):
        data = _FusedGRU.apply(gates.to(dtype), index_sorted, h0_sorted, w_hh.to(dtype), b_hh.to(dtype), sizes)
    return PackedRollout(data=data, batch_sizes=sizes, order=order, lengths=lengths)
