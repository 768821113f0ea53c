"""The fast CPU step computes what the straightforward one does: fused GRU, real-step compressor, layouts."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.models import Agent, Compressor, StateEncoder
from embodied_aux.models.gru import PackedLayout


def _grads(module: nn.Module, *inputs: torch.Tensor) -> list[torch.Tensor]:
    return [t.grad.clone() for t in inputs] + [p.grad.clone() for p in module.parameters()]


@pytest.mark.parametrize("lengths", [[7, 4, 1], [5], [3, 3, 3], [1, 6, 2, 6, 6]])
def test_fused_gru_matches_nn_gru_in_values_and_all_gradients(lengths: list[int]) -> None:
    """Float64 so that any formula slip shows: values and gradients of inputs, h0 and all four
    GRU parameters equal nn.GRU's to rounding."""
    torch.manual_seed(0)
    lens = torch.tensor(lengths)
    ref = StateEncoder(input_size=6, hidden_size=5, mode="padded").double()
    fused = StateEncoder(input_size=6, hidden_size=5, mode="fused").double()
    fused.load_state_dict(ref.state_dict())
    x = torch.randn(len(lengths), max(lengths), 6, dtype=torch.double, requires_grad=True)
    h0 = torch.randn(len(lengths), 5, dtype=torch.double, requires_grad=True)
    weight = torch.randn(len(lengths), max(lengths), 5, dtype=torch.double)
    outs, grads = [], []
    for enc in (ref, fused):
        out = enc(x, lens, h0)
        (out * weight).sum().backward()
        outs.append(out)
        grads.append(_grads(enc, x, h0))
        x.grad = h0.grad = None
    torch.testing.assert_close(outs[1], outs[0], rtol=0, atol=1e-12)
    assert torch.all(outs[1][torch.arange(max(lengths))[None, :] >= lens[:, None]] == 0)  # zero where padded
    for a, b in zip(grads[1], grads[0]):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_fused_gru_gradient_flows_through_frozen_weights_to_inputs() -> None:
    """The probe's case: a frozen GRU (no parameter gradients) still passes gradients to its inputs."""
    enc = StateEncoder(input_size=4, hidden_size=3, mode="fused").requires_grad_(False)
    x = torch.randn(2, 3, 4, requires_grad=True)
    enc(x, torch.tensor([3, 2])).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0 and all(p.grad is None for p in enc.parameters())
    assert torch.all(x.grad[1, 2] == 0)  # a padded step gets no gradient


def test_forward_rows_equals_padded_forward_on_real_steps() -> None:
    torch.manual_seed(0)
    enc = StateEncoder(input_size=4, hidden_size=3)
    x, lens = torch.randn(3, 5, 4), torch.tensor([2, 5, 3])
    mask = torch.arange(5)[None, :] < lens[:, None]
    torch.testing.assert_close(enc.forward_rows(x[mask], lens), enc(x, lens)[mask])
    padded = StateEncoder(input_size=4, hidden_size=3, mode="padded")
    padded.load_state_dict(enc.state_dict())
    torch.testing.assert_close(padded.forward_rows(x[mask], lens), enc(x, lens)[mask])


def test_packed_layout_orders_by_length_and_round_trips() -> None:
    lens = torch.tensor([2, 4, 1, 4])
    layout = PackedLayout(lens)
    assert layout.order.tolist() == [1, 3, 0, 2] and layout.batch_sizes == [4, 3, 2, 2]
    rows = torch.arange(int(lens.sum()))  # real steps in batch-major order
    packed = rows[layout.unpack_index]
    assert torch.equal(packed[layout.packed_index], rows)
    # time-major: the first four packed rows are step 0 of episodes 1, 3, 0, 2 (their batch-major row ids)
    assert packed[:4].tolist() == [2, 7, 0, 6]
    with pytest.raises(ValueError, match=">= 1"):
        PackedLayout(torch.tensor([3, 0]))


def test_fused_recurrence_runs_in_float32_under_bf16_autocast() -> None:
    torch.manual_seed(0)
    enc = StateEncoder(input_size=8, hidden_size=4)
    x, lens = torch.randn(2, 5, 8, requires_grad=True), torch.tensor([5, 3])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = enc(x, lens)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, enc(x, lens), atol=3e-2, rtol=0)  # only the input projection is bf16
    out.sum().backward()
    assert x.grad is not None and enc.gru.weight_hh_l0.grad is not None


def test_compressor_channels_last_equals_plain_convolutions() -> None:
    torch.manual_seed(0)
    comp = Compressor(16)
    x = torch.randn(5, 16, 7, 7)
    torch.testing.assert_close(comp(x), comp.net(x))
    torch.testing.assert_close(comp(x.half()), comp.net(x.half().float()))  # fp16 features are converted


@pytest.mark.parametrize("channels_last", [True, False])
def test_compressor_matmul_path_matches_the_convolutions_in_values_and_every_gradient(channels_last: bool) -> None:
    """The CPU path (two matmuls over the cells, ReLU gradients in place) against ``net``'s plain
    convolutions, float64: O, the gradient of V and of all four parameters; O comes out contiguous."""
    torch.manual_seed(0)
    comp = Compressor(12, hidden_channels=10, out_channels=6).double()
    x = torch.randn(5, 12, 7, 7, dtype=torch.double)
    x = x.to(memory_format=torch.channels_last) if channels_last else x
    weight = torch.randn(5, 6, 7, 7, dtype=torch.double)
    outs, grads = [], []
    for run in (comp.net, comp):
        comp.zero_grad()
        v = x.clone().requires_grad_()
        out = run(v)
        (out * weight).sum().backward()
        outs.append(out)
        grads.append(_grads(comp, v))
    assert outs[1].is_contiguous() and (outs[1] == 0).any() and (outs[1] > 0).any()  # both sides of the ReLU hit
    torch.testing.assert_close(outs[1], outs[0], rtol=0, atol=1e-12)
    for fast, ref in zip(grads[1], grads[0]):
        torch.testing.assert_close(fast, ref, rtol=0, atol=1e-12)


def test_compressor_runs_the_convolutions_under_autocast() -> None:
    """bf16 autocast keeps ``net`` (oneDNN's low-precision convolutions), not the float matmul path."""
    comp = Compressor(16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = comp(torch.randn(3, 16, 7, 7))
    assert out.dtype == torch.bfloat16


def _reference_agent_forward(agent: Agent, features: torch.Tensor, lengths: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The straightforward agent: compressor and nn.GRU over the padded batch, outputs masked."""
    b, t = features.shape[:2]
    mask = torch.arange(t)[None, :] < lengths[:, None]
    obs = agent.compressor.net(features.flatten(0, 1)).unflatten(0, (b, t)) * mask[:, :, None, None, None]
    gru_in = torch.cat([obs.flatten(2), agent.action_embedding(actions, mask)], dim=-1)
    out, _ = agent.state_encoder.gru(gru_in)
    return out * mask[:, :, None]


def test_agent_fast_path_matches_the_straightforward_agent_in_values_and_gradients() -> None:
    torch.manual_seed(0)
    agent = Agent(in_channels=8, hidden_size=16, prev_action_embed=6).double()
    lengths = torch.tensor([6, 2, 4])
    features = torch.randn(3, 6, 8, 7, 7, dtype=torch.double)
    actions = torch.randint(0, 8, (3, 6))
    weight = torch.randn(3, 6, 16, dtype=torch.double)
    fast = agent(features, lengths, actions=actions).beliefs
    (fast * weight).sum().backward()
    fast_grads = [p.grad.clone() for p in agent.parameters()]
    agent.zero_grad()
    ref = _reference_agent_forward(agent, features, lengths, actions)
    (ref * weight).sum().backward()
    torch.testing.assert_close(fast, ref, rtol=0, atol=1e-10)
    for a, (name, p) in zip(fast_grads, agent.named_parameters()):
        torch.testing.assert_close(a, p.grad, rtol=0, atol=1e-10, msg=name)


def test_collate_writes_features_channels_last_with_the_same_values() -> None:
    import numpy as np

    eps = [{"actions": np.zeros(n, np.int8), "features": np.random.default_rng(n).standard_normal((n, 4, 7, 7)).astype(np.float16),
            "key": f"e{n}"} for n in (3, 1)]
    batch = TrajectoryBatch.collate(eps)
    assert batch.features.shape == (2, 3, 4, 7, 7) and batch.features.dtype == torch.float32
    assert batch.features.flatten(0, 1).is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(batch.features[0], torch.from_numpy(eps[0]["features"]).float())
    assert torch.all(batch.features[1, 1:] == 0)


def _padded_channels_last(lengths: list[int], channels: int, pad_value: float) -> tuple[torch.Tensor, torch.Tensor]:
    t = max(lengths)
    v = torch.randn(len(lengths), t, 7, 7, channels, dtype=torch.double)
    mask = torch.arange(t)[None, :] < torch.tensor(lengths)[:, None]
    v[~mask] = pad_value
    return v.permute(0, 1, 4, 2, 3), mask  # [B, T, C, 7, 7] view, channels-last memory as collate writes it


@pytest.mark.parametrize("lengths", [[7, 4, 1, 6], [3], [2, 5]])
def test_wide_compressor_reads_padded_features_in_place_with_the_same_values_and_gradients(lengths: list[int]) -> None:
    """At C >= SLAB_MIN_CHANNELS the first conv reads each episode's real steps in place; float64,
    padding full of NaN (it must never be read): the same O and weight/bias gradients as gathering
    the real steps and running the plain convolutions on them."""
    from embodied_aux.models.agent import _gather
    from embodied_aux.models.compressor import SLAB_MIN_CHANNELS

    torch.manual_seed(0)
    v, mask = _padded_channels_last(lengths, SLAB_MIN_CHANNELS, float("nan"))
    comp = Compressor(SLAB_MIN_CHANNELS).double()
    assert comp.reads_in_place(v)
    weight = torch.randn(sum(lengths), 32, 7, 7, dtype=torch.double)
    outs, grads = [], []
    for run in (lambda: comp.net(_gather(v, mask)), lambda: comp.forward_padded(v, lengths)):  # plain convolutions first
        comp.zero_grad()
        out = run()
        (out * weight).sum().backward()
        outs.append(out)
        grads.append([p.grad.clone() for p in comp.parameters()])
    assert torch.isfinite(outs[1]).all()
    torch.testing.assert_close(outs[1], outs[0])
    for fast, ref in zip(grads[1], grads[0]):
        torch.testing.assert_close(fast, ref)


def test_agent_reads_wide_features_in_place_only_where_it_applies(monkeypatch: pytest.MonkeyPatch) -> None:
    """The agent takes the in-place path for wide channels-last CPU features and gives what the
    gathering path gives (values, every gradient); narrow, NCHW or gradient-carrying V are gathered."""
    from embodied_aux.models import compressor as compressor_module

    torch.manual_seed(1)
    c = compressor_module.SLAB_MIN_CHANNELS
    lengths = [5, 2, 4]
    v, _ = _padded_channels_last(lengths, c, 0.0)
    agent = Agent(c, hidden_size=8).double()
    assert agent.compressor.reads_in_place(v)
    assert not agent.compressor.reads_in_place(v.contiguous())  # NCHW memory
    assert not agent.compressor.reads_in_place(v.detach().requires_grad_())
    assert not Compressor(c // 2).double().reads_in_place(_padded_channels_last(lengths, c // 2, 0.0)[0])
    lens = torch.tensor(lengths)
    acts = torch.zeros(3, 5, dtype=torch.long)
    called = []
    real = compressor_module.Compressor.forward_padded
    monkeypatch.setattr(compressor_module.Compressor, "forward_padded", lambda self, *a: called.append(1) or real(self, *a))
    results = []
    for threshold in (c, c + 1):  # in place, then (threshold above C) gathered
        monkeypatch.setattr(compressor_module, "SLAB_MIN_CHANNELS", threshold)
        agent.zero_grad()
        out = agent(v, lens, actions=acts)
        out.beliefs.square().sum().backward()
        results.append((out.beliefs.detach(), [p.grad.clone() for p in agent.parameters() if p.grad is not None]))
    assert called == [1]
    torch.testing.assert_close(results[0][0], results[1][0])
    assert len(results[0][1]) == len(results[1][1])
    for fast, ref in zip(results[0][1], results[1][1]):
        torch.testing.assert_close(fast, ref)


def test_frozen_wide_compressor_in_place_needs_no_gradients() -> None:
    from embodied_aux.models.compressor import SLAB_MIN_CHANNELS

    v, _ = _padded_channels_last([3, 1], SLAB_MIN_CHANNELS, 0.0)
    comp = Compressor(SLAB_MIN_CHANNELS).double().requires_grad_(False)
    out = comp.forward_padded(v, [3, 1])
    assert out.shape == (4, 32, 7, 7) and not out.requires_grad


@pytest.mark.parametrize("width", [6, 16, 21, 1574])
def test_input_projection_pads_without_changing_values_or_gradients(width: int) -> None:
    """The zero columns `input_projection` adds (to a multiple of 16) change nothing: float64
    values and the gradients of rows, weight and bias equal F.linear's, in their own shapes."""
    from embodied_aux.models.state_encoder import input_projection

    torch.manual_seed(0)
    rows = torch.randn(9, width, dtype=torch.double, requires_grad=True)
    weight = torch.randn(12, width, dtype=torch.double, requires_grad=True)
    bias = torch.randn(12, dtype=torch.double, requires_grad=True)
    upstream = torch.randn(9, 12, dtype=torch.double)
    results = []
    for fn in (torch.nn.functional.linear, input_projection):
        out = fn(rows, weight, bias)
        (out * upstream).sum().backward()
        results.append([out.detach()] + [t.grad.clone() for t in (rows, weight, bias)])
        rows.grad = weight.grad = bias.grad = None
    for got, want in zip(results[1], results[0]):
        assert got.shape == want.shape
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)


def _graph_ops(tensor: torch.Tensor) -> set[str]:
    seen, stack = set(), [tensor.grad_fn]
    while stack:
        fn = stack.pop()
        if fn is not None and type(fn).__name__ not in seen:
            seen.add(type(fn).__name__)
            stack.extend(next_fn for next_fn, _ in fn.next_functions)
    return seen


def test_input_projection_pads_only_where_backward_gains() -> None:
    """Padding pays in backward only: with the weight's gradient wanted, or the rows' from
    PAD_MIN_ROWS rows on; never for a frozen weight on a small batch, nor without autograd."""
    from embodied_aux.models.state_encoder import PAD_MIN_ROWS, input_projection

    weight, bias = torch.randn(8, 21, requires_grad=True), torch.randn(8)
    few, many = torch.randn(4, 21, requires_grad=True), torch.randn(PAD_MIN_ROWS, 21, requires_grad=True)
    assert any("Pad" in op for op in _graph_ops(input_projection(few, weight, bias)))
    frozen = weight.detach()
    assert not any("Pad" in op for op in _graph_ops(input_projection(few, frozen, bias)))
    assert any("Pad" in op for op in _graph_ops(input_projection(many, frozen, bias)))
    with torch.no_grad():
        assert input_projection(many, weight, bias).grad_fn is None
    aligned = torch.randn(4, 32, requires_grad=True)
    assert not any("Pad" in op for op in _graph_ops(input_projection(aligned, torch.randn(8, 32, requires_grad=True), bias)))


def _block_inputs(frozen: int, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Two column blocks, [7, 1568] and [7, 6], the first or the second (``frozen``) without gradient."""
    gen = torch.Generator().manual_seed(0)
    blocks = [torch.randn(7, 1568, generator=gen, dtype=dtype), torch.randn(7, 6, generator=gen, dtype=dtype)]
    blocks[1 - frozen].requires_grad_()
    return blocks[0], blocks[1]


@pytest.mark.parametrize("frozen", [0, 1])
def test_input_projection_of_blocks_equals_the_concatenations(frozen: int) -> None:
    """Column blocks with one frozen: the output and the weight's and bias's gradients are the
    concatenation's bit for bit (the same ops), the trained block's gradient its columns of the
    concatenation's (up to float32 rounding), the frozen block gets none."""
    from embodied_aux.models.state_encoder import input_projection

    torch.manual_seed(1)
    weight = torch.randn(48, 1574, requires_grad=True)
    bias = torch.randn(48, requires_grad=True)
    upstream = torch.randn(7, 48)
    obs, prev = _block_inputs(frozen)
    out = input_projection((obs, prev), weight, bias)
    (out * upstream).sum().backward()
    got = [out.detach(), weight.grad.clone(), bias.grad.clone()]
    trained = prev if frozen == 0 else obs
    got_block = trained.grad.clone()
    weight.grad = bias.grad = None
    joined = torch.cat([obs.detach(), prev.detach()], dim=1).requires_grad_()
    want = input_projection(joined, weight, bias)
    (want * upstream).sum().backward()
    for g, w in zip(got, [want.detach(), weight.grad, bias.grad]):
        assert g.shape == w.shape and torch.equal(g, w)
    columns = joined.grad[:, 1568:] if frozen == 0 else joined.grad[:, :1568]
    torch.testing.assert_close(got_block, columns)
    assert (obs if frozen == 0 else prev).grad is None


def test_input_projection_of_blocks_skips_the_frozen_blocks_matmul() -> None:
    """The frozen observation's input gradient, a [7, 48] x [48, 1568+] matmul, is not computed:
    backward runs exactly the weight's gradient and the 6-column block's (over one 16-column tile)."""
    from embodied_aux.benchmarking import matmul_flops
    from embodied_aux.models.state_encoder import input_projection

    weight, bias = torch.randn(48, 1574, requires_grad=True), torch.randn(48, requires_grad=True)
    obs, prev = _block_inputs(frozen=0)
    blocks = matmul_flops(lambda: input_projection((obs, prev), weight, bias).sum().backward())
    joined = torch.cat([obs, prev], dim=1)  # requires grad through prev
    whole = matmul_flops(lambda: input_projection(joined, weight, bias).sum().backward())
    forward_and_weight = 2 * (2 * 7 * 48 * 1584)  # both padded to 1584 columns: the weight's gradient is wanted
    assert blocks == forward_and_weight + 2 * 7 * 48 * 16
    assert whole == forward_and_weight + 2 * 7 * 48 * 1584


@pytest.mark.parametrize("mode", ["fused", "padded"])
def test_state_encoder_reads_column_blocks_as_their_concatenation(mode: str) -> None:
    """StateEncoder.forward / final on column blocks (frozen observation, trained embedding) give
    the concatenation's beliefs and gradients, on the fused path and the nn.GRU one alike."""
    torch.manual_seed(0)
    enc = StateEncoder(input_size=14, hidden_size=8, mode=mode).double()  # type: ignore[arg-type]
    obs = torch.randn(3, 5, 10, dtype=torch.double)
    prev = torch.randn(3, 5, 4, dtype=torch.double, requires_grad=True)
    lengths = torch.tensor([5, 2, 4])
    got = enc.final((obs, prev), lengths)
    got.sum().backward()
    got_grads = [prev.grad.clone()] + [p.grad.clone() for p in enc.parameters()]
    prev.grad = None
    enc.zero_grad()
    want = enc.final(torch.cat([obs, prev], dim=-1), lengths)
    want.sum().backward()
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    for g, w in zip(got_grads, [prev.grad] + [p.grad for p in enc.parameters()]):
        torch.testing.assert_close(g, w, rtol=0, atol=1e-12)
