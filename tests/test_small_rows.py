"""The recurrences' few-row matmuls through oneDNN's reordered weight (`embodied_aux.models.small_rows`)
and the fused AdamW the modules train with: same arithmetic as the plain calls, where each applies."""
from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

import embodied_aux.models.small_rows as small_rows
import embodied_aux.models.gru as gru_module
from embodied_aux.models.gru import PackedLayout, gru_packed
from embodied_aux.models.small_rows import SmallRowsWeight
from embodied_aux.pretrain import PretrainModule, adamw


class _OpNames(TorchDispatchMode):
    """The names of the ops a block runs (``namespace.name``), in order."""

    def __enter__(self) -> list[str]:  # type: ignore[override]
        self.names: list[str] = []
        super().__enter__()
        return self.names

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        self.names.append(func._overloadpacket._qualified_op_name.replace("::", "."))
        return func(*args, **(kwargs or {}))

ONEDNN = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_reorder_linear_weight")
needs_onednn = pytest.mark.skipif(not ONEDNN, reason="this torch has no oneDNN linear")


@needs_onednn
@pytest.mark.parametrize("rows", [1, 5, 17, 48])
def test_reordered_weight_gives_the_plain_product_with_bias_addend_and_out(rows: int) -> None:
    torch.manual_seed(0)
    w, b = torch.randn(96, 40), torch.randn(96)
    x, extra = torch.randn(rows, 40), torch.randn(rows, 96)
    mm = SmallRowsWeight(w, rows)
    assert mm.reordered
    torch.testing.assert_close(mm(x), x @ w.t(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(mm(x, b), torch.addmm(b, x, w.t()), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(mm(x, extra), torch.addmm(extra, x, w.t()), rtol=1e-5, atol=1e-5)
    out = torch.full((rows, 96), float("nan"))
    assert mm(x, b, out=out) is out
    torch.testing.assert_close(out, torch.addmm(b, x, w.t()), rtol=1e-5, atol=1e-5)


@needs_onednn
def test_a_transposed_view_is_reordered_as_the_matrix_it_shows() -> None:
    """The GRU's backward multiplies by W_hh itself: the weight given is the view ``w_hh.t()``."""
    torch.manual_seed(1)
    w_hh, g = torch.randn(48, 16), torch.randn(6, 48)
    torch.testing.assert_close(SmallRowsWeight(w_hh.t(), 6)(g), g @ w_hh, rtol=1e-5, atol=1e-5)


def test_more_rows_than_the_threshold_run_addmm_bit_for_bit() -> None:
    torch.manual_seed(2)
    w, b = torch.randn(64, 32), torch.randn(64)
    x = torch.randn(small_rows.SMALL_ROWS + 1, 32)
    assert torch.equal(SmallRowsWeight(w, x.shape[0])(x, b), torch.addmm(b, x, w.t()))


@pytest.mark.parametrize("case", ["switched off", "float64", "autocast", "no oneDNN"])
def test_where_the_path_does_not_apply_it_is_addmm_bit_for_bit(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(3)
    dtype = torch.float64 if case == "float64" else torch.float32
    w, b, x = torch.randn(64, 32, dtype=dtype), torch.randn(64, dtype=dtype), torch.randn(4, 32, dtype=dtype)
    if case == "switched off":
        monkeypatch.setattr(small_rows, "SMALL_ROWS", 0)
    if case == "no oneDNN":
        monkeypatch.setattr(small_rows, "_available", False)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=case == "autocast"):
        mm = SmallRowsWeight(w, 4)
    assert not mm.reordered
    assert torch.equal(mm(x, b), torch.addmm(b, x, w.t()))


@needs_onednn
def test_gru_recurrence_on_the_reordered_weight_matches_addmm_in_values_and_gradients(monkeypatch: pytest.MonkeyPatch) -> None:
    """float32, episodes of different lengths (steps of 5 down to 1 rows): outputs and the gradients
    of the input gates, W_hh, b_hh and h0 agree with the addmm recurrence to float32 rounding."""
    torch.manual_seed(4)
    hidden, lengths = 32, torch.tensor([9, 3, 7, 1, 9])
    layout = PackedLayout(lengths)
    gi = torch.randn(layout.num_steps, 3 * hidden)
    w, b, h0 = torch.randn(3 * hidden, hidden) * 0.3, torch.randn(3 * hidden) * 0.1, torch.randn(5, hidden) * 0.5
    weights = torch.randn(layout.num_steps, hidden)
    results, kernels = [], []
    # the cut-off where the recurrence reads it: the globals of the SmallRowsWeight gru.py imported
    # (a run naming small_rows.py itself imports that file a second time as its own module)
    recurrence_globals = gru_module.SmallRowsWeight.__call__.__globals__
    for rows in (0, 48):
        monkeypatch.setitem(recurrence_globals, "SMALL_ROWS", rows)
        leaves = [t.clone().requires_grad_(True) for t in (gi, w, b, h0)]
        with _OpNames() as ops:
            out = gru_packed(*leaves, layout.batch_sizes)
            (out * weights).sum().backward()
        results.append([out.detach(), *(t.grad for t in leaves)])
        kernels.append(ops.count("mkldnn._linear_pointwise"))
    assert kernels == [0, 2 * len(layout.batch_sizes)]  # every step, forward and backward (h0's gradient too)
    for plain, reordered in zip(*results):
        torch.testing.assert_close(reordered, plain, rtol=1e-4, atol=1e-5)


def test_modules_train_with_fused_adamw_on_cpu_and_it_updates_as_the_default_does() -> None:
    module = PretrainModule(loss_name="imitation", backbone="precomputed", backbone_args={"channels": 8}, hidden_size=16)
    opt = module.configure_optimizers()
    assert isinstance(opt, torch.optim.AdamW) and opt.param_groups[0]["fused"] is True
    trainable = [p for p in module.parameters() if p.requires_grad]
    assert sum(len(g["params"]) for g in opt.param_groups) == len(trainable)

    torch.manual_seed(5)
    start = [torch.randn(7, 3), torch.randn(3)]
    runs = []
    for make in (lambda ps: adamw(ps, lr=1e-2, weight_decay=0.1), lambda ps: torch.optim.AdamW(ps, lr=1e-2, weight_decay=0.1)):
        params = [nn.Parameter(t.clone()) for t in start]
        opt = make(params)
        gen = torch.Generator().manual_seed(6)
        for _ in range(10):
            for p in params:
                p.grad = torch.randn(p.shape, generator=gen)
            opt.step()
        runs.append(params)
    for fused, default in zip(*runs):
        assert not torch.equal(fused.detach(), start[0] if fused.dim() == 2 else start[1])  # it moved
        torch.testing.assert_close(fused.detach(), default.detach(), rtol=1e-5, atol=1e-6)


def test_adamw_falls_back_to_the_default_where_no_fused_kernel_exists(monkeypatch: pytest.MonkeyPatch) -> None:
    real = torch.optim.AdamW

    def no_fused(params, **kwargs):  # type: ignore[no-untyped-def]
        if kwargs.get("fused"):
            raise RuntimeError("`fused=True` requires all the params to be floating point Tensors of supported devices")
        return real(params, **kwargs)

    monkeypatch.setattr(torch.optim, "AdamW", no_fused)
    opt = adamw([nn.Parameter(torch.zeros(3))], lr=1e-3, weight_decay=0.0)
    assert isinstance(opt, real) and not opt.param_groups[0]["fused"]
