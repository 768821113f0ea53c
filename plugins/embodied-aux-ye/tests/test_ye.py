from __future__ import annotations

import io
import math

import pytest
import torch
from torch.nn import functional as F

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.losses.testing import AuxLossContract, build_loss, make_agent, make_batch, run_loss, single_thread
from embodied_aux_ye import ADPLoss, GIDLoss, PBLLoss, action_histogram, window_actions, window_mask


class TestGIDContract(AuxLossContract):
    loss_cls = GIDLoss


class TestGIDHorizon1Contract(AuxLossContract):
    loss_cls = GIDLoss
    loss_kwargs = {"horizon": 1}


class TestADPContract(AuxLossContract):
    loss_cls = ADPLoss


class TestADPHorizon2Contract(AuxLossContract):
    loss_cls = ADPLoss
    loss_kwargs = {"horizon": 2}


class TestPBLContract(AuxLossContract):
    loss_cls = PBLLoss


class TestPBLForwardOnlyContract(AuxLossContract):
    loss_cls = PBLLoss
    loss_kwargs = {"horizon": 3, "reverse_weight": 0.0}


class TestPBLEmaStartedContract(AuxLossContract):
    """The contract again once the EMA target is in use (after a first optimizer step)."""

    loss_cls = PBLLoss

    def make_setup(self, *, seed: int = 0):  # type: ignore[no-untyped-def]
        loss, agent, batch = super().make_setup(seed=seed)
        loss.after_optimizer_step(agent)
        with torch.no_grad():  # so the target differs from the online compressor
            for p in agent.compressor.parameters():
                p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
        return loss, agent, batch


# -- windows -------------------------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [1, 2, 4, 11])
def test_windows_never_cross_an_episode_end(horizon: int) -> None:
    batch = make_batch((6, 1, 3, 10, 2))
    valid = window_mask(batch.mask, horizon)
    for b, length in enumerate(batch.lengths.tolist()):
        expected = [t + horizon < length for t in range(batch.max_len)]
        assert valid[b].tolist() == expected
    qb, qt = valid.nonzero(as_tuple=True)
    acts = window_actions(batch.actions, qb, qt, horizon)
    assert bool((acts >= 0).all())  # never a padded step
    assert acts.shape == (int(valid.sum()), horizon)


def test_window_mask_rejects_bad_horizon() -> None:
    with pytest.raises(ValueError, match="0"):
        window_mask(torch.ones(1, 3, dtype=torch.bool), 0)


def _batch(actions: list[list[int]], lengths: list[int], channels: int = 8, seed: int = 0) -> TrajectoryBatch:
    t = max(lengths)
    lengths_t = torch.tensor(lengths)
    mask = torch.arange(t)[None, :] < lengths_t[:, None]
    acts = torch.tensor([a + [PAD_ACTION] * (t - len(a)) for a in actions])
    features = torch.rand(len(lengths), t, channels, 7, 7, generator=torch.Generator().manual_seed(seed))
    return TrajectoryBatch(actions=acts, lengths=lengths_t, mask=mask, features=features * mask[:, :, None, None, None])


# -- gid -------------------------------------------------------------------------------------------


def test_gid_value_matches_a_hand_computation() -> None:
    """One window (length 3, k = 2): the loss is the mean CE of head(h0) vs a_0 and head(GRU(h0, a_0)) vs a_1."""
    agent = make_agent()
    loss = build_loss(GIDLoss(horizon=2), agent)
    batch = _batch([[2, 4, 7], [1]], [3, 1])
    result, out = run_loss(loss, agent, batch)
    obs, b = out.obs_flat, out.beliefs
    h0 = loss.init(torch.cat([b[0, 0], obs[0, 0], obs[0, 2]]))
    _, h1 = loss.gru(loss.action_embed(torch.tensor([[2]])), h0[None, None])
    logits = loss.head(torch.stack([h0, h1[0, 0]]))
    expected = F.cross_entropy(logits, torch.tensor([2, 4]))
    torch.testing.assert_close(result["loss"], expected)
    assert float(result["action_acc"]) == float(logits[0].argmax() == 2)


def test_gid_target_actions_are_the_window_between_the_frames() -> None:
    """Changing a_{t+k} (outside every window of the second frame) leaves GID-2 unchanged; a_t changes it."""
    agent = make_agent()
    loss = build_loss(GIDLoss(horizon=2), agent)
    base = _batch([[0, 1, 2, 7]], [4])
    with torch.no_grad():
        ref = run_loss(loss, agent, base)[0]["loss"]
        last = _batch([[0, 1, 2, 5]], [4])  # a_3 is in no window (windows t = 0, 1 read a_0..a_2)
        torch.testing.assert_close(run_loss(loss, agent, last)[0]["loss"], ref)
        changed = _batch([[3, 1, 2, 7]], [4])
        assert not torch.allclose(run_loss(loss, agent, changed)[0]["loss"], ref)


def test_gid_short_episodes_give_zero_loss_with_gradient() -> None:
    agent = make_agent()
    loss = build_loss(GIDLoss(horizon=4), agent)
    result, _ = run_loss(loss, agent, make_batch((4, 1, 2)))  # no episode reaches t + 4
    assert float(result["loss"].detach()) == 0.0 and result["loss"].requires_grad


def test_gid_learns_the_actions_on_an_easy_batch() -> None:
    agent = make_agent(hidden_size=64)
    loss = build_loss(GIDLoss(horizon=2), agent)
    batch = _batch([[0, 1, 3, 0, 1, 3, 7], [3, 3, 1, 0, 0, 7, 7][:6]], [7, 6])
    opt = torch.optim.Adam(list(agent.parameters()) + list(loss.parameters()), lr=3e-3)
    with single_thread():
        for _ in range(120):
            opt.zero_grad()
            result, _ = run_loss(loss, agent, batch)
            result["loss"].backward()
            opt.step()
        result, _ = run_loss(loss, agent, batch)
    assert float(result["window_acc"]) == 1.0, {k: float(v) for k, v in result.items()}


# -- adp -------------------------------------------------------------------------------------------


def test_action_histogram_counts_repeats() -> None:
    hist = action_histogram(torch.tensor([[1, 1, 1], [0, 2, 2]]), 4)
    torch.testing.assert_close(hist, torch.tensor([[0.0, 1.0, 0.0, 0.0], [1 / 3, 0.0, 2 / 3, 0.0]]))


def test_adp_value_is_the_kl_of_the_histogram_from_the_prediction() -> None:
    agent = make_agent()
    loss = build_loss(ADPLoss(horizon=3), agent)
    batch = _batch([[0, 0, 2, 7, 7], [5, 7]], [5, 2])  # windows t = 0 (a 0,0,2) and t = 1 (a 0,2,7)
    result, out = run_loss(loss, agent, batch)
    expected = []
    for t, acts in ((0, [0, 0, 2]), (1, [0, 2, 7])):
        q = F.softmax(loss.decoder(torch.cat([out.beliefs[0, t], out.obs_flat[0, t + 3]])), -1).detach()
        p = torch.bincount(torch.tensor(acts), minlength=8).float() / 3
        expected.append(sum(float(pi) * math.log(float(pi) / float(qi)) for pi, qi in zip(p, q) if pi > 0))
    assert float(result["loss"].detach()) == pytest.approx(sum(expected) / 2, rel=1e-5)


def test_adp_perfect_prediction_has_zero_loss() -> None:
    agent = make_agent()
    loss = build_loss(ADPLoss(horizon=2), agent)
    batch = _batch([[4, 4, 7]], [3])  # one window: a_0, a_1 = 4, 4 -> histogram one-hot on 4
    with torch.no_grad():
        last = loss.decoder[-1]
        last.weight.zero_()
        last.bias.fill_(-30.0)
        last.bias[4] = 30.0
    result, _ = run_loss(loss, agent, batch)
    assert float(result["loss"].detach()) < 1e-6 and float(result["mode_acc"]) == 1.0


# -- pbl -------------------------------------------------------------------------------------------


def test_pbl_forward_value_matches_a_hand_computation() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(horizon=2, reverse_weight=0.0), agent)
    batch = _batch([[1, 2, 7], [3]], [3, 1])  # queries t = 0 (targets 1, 2) and t = 1 (target 2)
    result, out = run_loss(loss, agent, batch)
    b, o = out.beliefs, out.obs_flat.detach()
    emb = loss.action_embed(torch.tensor([[1, 2], [2, 0]])) * torch.tensor([[1.0, 1.0], [1.0, 0.0]])[..., None]
    c, _ = loss.rollout(emb, torch.stack([b[0, 0], b[0, 1]])[None])
    pred = F.normalize(loss.forward_head(c), dim=-1)
    z = F.normalize(o[0], dim=-1)  # before the first EMA update: the online embedding, detached
    errs = [(pred[0, 0] - z[1]).pow(2).sum(), (pred[0, 1] - z[2]).pow(2).sum(), (pred[1, 0] - z[2]).pow(2).sum()]
    torch.testing.assert_close(result["loss"], torch.stack(errs).mean())
    torch.testing.assert_close(result["cos_h2"], 1 - errs[1].detach() / 2)


def test_pbl_reverse_term_predicts_the_detached_belief() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(horizon=1, reverse_weight=0.5), agent)
    batch = _batch([[1, 2, 7], [3]], [3, 1])
    result, out = run_loss(loss, agent, batch)
    recon = loss.reverse_head(F.normalize(out.obs_flat[out.mask], dim=-1))
    expected = (recon - out.beliefs[out.mask]).pow(2).mean()
    torch.testing.assert_close(result["reverse_loss"], expected.detach())
    torch.testing.assert_close(result["loss"], result["forward_loss"] + 0.5 * expected)


def test_pbl_reverse_gradient_reaches_the_compressor_not_the_gru() -> None:
    """Length-1 episodes have no future, so only the reverse term is left: its target B_t is detached."""
    agent = make_agent()
    loss = build_loss(PBLLoss(horizon=2), agent)
    result, _ = run_loss(loss, agent, make_batch((1, 1)))
    assert float(result["forward_loss"]) == 0.0 and float(result["reverse_loss"]) > 0
    result["loss"].backward()
    assert all(p.grad is None or float(p.grad.abs().sum()) == 0 for p in agent.state_encoder.parameters())
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in agent.compressor.parameters())


def test_pbl_target_gets_no_gradient_and_is_not_an_optimizer_parameter() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(horizon=3), agent)
    loss.after_optimizer_step(agent)
    result, _ = run_loss(loss, agent, make_batch())
    result["loss"].backward()
    assert all(not p.requires_grad and p.grad is None for p in loss.target.parameters())
    assert {n for n, p in loss.named_parameters() if not p.requires_grad} == {f"target.{n}" for n, _ in loss.target.named_parameters()}


@pytest.mark.parametrize(("make", "pairs"), [
    (lambda: GIDLoss(horizon=3), lambda n: max(n - 3, 0)),
    (lambda: ADPLoss(horizon=2), lambda n: max(n - 2, 0)),
    (lambda: PBLLoss(horizon=4, reverse_weight=0.0), lambda n: sum(max(n - j, 0) for j in range(1, 5))),
])
def test_batched_episodes_do_not_see_each_other(make, pairs) -> None:  # type: ignore[no-untyped-def]
    """The loss of a batch is the pair-weighted mean of each episode's loss alone: no window reaches
    past its episode's end into padding, and nothing is shared between episodes."""
    agent = make_agent()
    loss = build_loss(make(), agent)
    episodes = [([1, 2, 3, 0, 4, 7], 6), ([5, 0, 2, 7], 4), ([7], 1), ([2, 3, 7], 3)]
    t = max(n for _, n in episodes)
    together = _batch([a for a, _ in episodes], [n for _, n in episodes])
    with torch.no_grad():
        whole = float(run_loss(loss, agent, together)[0]["loss"])
        parts, weights = [], []
        for i, (acts, n) in enumerate(episodes):
            alone = TrajectoryBatch(actions=together.actions[i : i + 1, :n], lengths=together.lengths[i : i + 1],
                                    mask=together.mask[i : i + 1, :n], features=together.features[i : i + 1, :n])
            parts.append(float(run_loss(loss, agent, alone)[0]["loss"]))
            weights.append(pairs(n))
    assert t == 6 and sum(weights) > 0
    assert whole == pytest.approx(sum(p * w for p, w in zip(parts, weights)) / sum(weights), rel=1e-5)


def test_ema_first_call_copies_then_averages() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(ema_decay=0.9), agent)
    assert not bool(loss.ema_started)
    loss.after_optimizer_step(agent)
    for t, o in zip(loss.target.parameters(), agent.compressor.parameters()):
        torch.testing.assert_close(t, o.detach())
    before = [t.detach().clone() for t in loss.target.parameters()]
    with torch.no_grad():
        for p in agent.compressor.parameters():
            p.add_(1.0)
    loss.after_optimizer_step(agent)
    for t, b, o in zip(loss.target.parameters(), before, agent.compressor.parameters()):
        torch.testing.assert_close(t, 0.9 * b + 0.1 * o.detach())


def test_ema_decay_zero_tracks_the_online_compressor() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(ema_decay=0.0), agent)
    for _ in range(2):
        with torch.no_grad():
            for p in agent.compressor.parameters():
                p.mul_(1.5)
        loss.after_optimizer_step(agent)
        for t, o in zip(loss.target.parameters(), agent.compressor.parameters()):
            torch.testing.assert_close(t, o.detach())


def test_ema_target_replaces_the_online_embedding_once_started() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(horizon=2), agent)
    batch = make_batch()
    with torch.no_grad():
        _, out = run_loss(loss, agent, batch)
        z0 = loss.target_embedding(out)
        torch.testing.assert_close(z0, F.normalize(out.obs_flat[out.mask], dim=-1))
        loss.after_optimizer_step(agent)
        for p in agent.compressor.parameters():
            p.add_(0.1)
        _, out = run_loss(loss, agent, batch)
        z1 = loss.target_embedding(out)
        # the target still has the old weights: it is the old online embedding, not the new one
        torch.testing.assert_close(z1, z0)
        assert not torch.allclose(z1, F.normalize(out.obs_flat[out.mask], dim=-1))


def test_ema_state_round_trips_through_a_weights_only_checkpoint() -> None:
    agent = make_agent()
    loss = build_loss(PBLLoss(ema_decay=0.5), agent)
    loss.after_optimizer_step(agent)
    with torch.no_grad():
        for p in agent.compressor.parameters():
            p.add_(0.3)
    loss.after_optimizer_step(agent)
    buffer = io.BytesIO()
    torch.save(loss.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    assert "ema_started" in state and any(k.startswith("target.") for k in state)
    fresh = build_loss(PBLLoss(ema_decay=0.5), agent, seed=42)
    fresh.load_state_dict(state)
    assert bool(fresh.ema_started)
    for a, b in zip(fresh.target.parameters(), loss.target.parameters()):
        assert torch.equal(a, b)
    # and the next update continues the average instead of re-copying the online weights
    loss.after_optimizer_step(agent)
    fresh.after_optimizer_step(agent)
    for a, b in zip(fresh.target.parameters(), loss.target.parameters()):
        assert torch.equal(a, b)


def test_ema_shape_mismatch_is_a_clear_error() -> None:
    loss = build_loss(PBLLoss(), make_agent(channels=8))
    with pytest.raises(ValueError, match="pbl: the agent's compressor and the target"):
        loss.after_optimizer_step(make_agent(channels=16))


@pytest.mark.parametrize(("cls", "kwargs", "needle"), [
    (GIDLoss, {"horizon": 0}, "horizon must be >= 1, got 0"),
    (ADPLoss, {"hidden": -2}, "hidden must be >= 1, got -2"),
    (PBLLoss, {"ema_decay": 1.0}, "ema_decay must be in \\[0, 1\\), got 1.0"),
    (PBLLoss, {"reverse_weight": -1.0}, "reverse_weight must be >= 0, got -1.0"),
])
def test_bad_arguments_quote_the_value(cls, kwargs, needle) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=needle):
        cls(**kwargs)


def _fit(module, batches, tmp_path, max_steps: int, ckpt_path=None):  # type: ignore[no-untyped-def]
    import lightning.pytorch as pl

    trainer = pl.Trainer(max_steps=max_steps, accelerator="cpu", logger=False, enable_progress_bar=False,
                         enable_model_summary=False, default_root_dir=tmp_path, enable_checkpointing=False)
    loader = torch.utils.data.DataLoader(batches, batch_size=None, collate_fn=lambda b: b)
    trainer.fit(module, train_dataloaders=loader, ckpt_path=ckpt_path)
    return trainer


# trains without validation on purpose (only the EMA after each optimizer step matters here)
@pytest.mark.filterwarnings("ignore:You defined a `validation_step` but have no `val_dataloader`")
# and resumes mid-epoch on purpose: the EMA must continue from the checkpoint whatever the data order
@pytest.mark.filterwarnings("ignore:You're resuming from a checkpoint that ended before the epoch ended")
def test_pbl_ema_under_the_trainer_checkpoint_and_resume(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Through `PretrainModule`: the target follows the EMA of the post-step online weights, is not
    trained, is saved in the checkpoint, and a resumed run continues the same average."""
    from embodied_aux.pretrain import PretrainModule

    def module() -> PretrainModule:
        torch.manual_seed(0)
        return PretrainModule(loss_name="pbl", loss_args={"horizon": 2, "ema_decay": 0.5}, backbone="precomputed",
                              in_channels=8, hidden_size=16, lr=1e-2)

    batches = [_batch([[1, 2, 3, 0, 7], [4, 7]], [5, 2], seed=i) for i in range(6)]
    online: list[list[torch.Tensor]] = []

    def record(m: PretrainModule) -> None:
        hook = m.loss.after_optimizer_step
        m.loss.after_optimizer_step = lambda agent: (online.append([p.detach().clone() for p in agent.compressor.parameters()]),
                                                     hook(agent))[1]

    first = module()
    record(first)
    trainer = _fit(first, batches[:3], tmp_path / "a", max_steps=3)
    assert len(online) == 3
    expected = online[0]
    for step in online[1:]:
        expected = [0.5 * e + 0.5 * o for e, o in zip(expected, step)]
    for t, e in zip(first.loss.target.parameters(), expected):
        torch.testing.assert_close(t, e)
        assert not t.requires_grad
    optimised = {id(p) for g in trainer.optimizers[0].param_groups for p in g["params"]}
    assert not any(id(p) in optimised for p in first.loss.target.parameters())
    assert not torch.equal(next(first.loss.target.parameters()), next(first.agent.compressor.parameters()))

    path = tmp_path / "pbl.ckpt"
    trainer.save_checkpoint(path)
    state = torch.load(path, weights_only=True)["state_dict"]
    assert bool(state["loss.ema_started"])
    for (name, t) in first.loss.target.named_parameters():
        assert torch.equal(state[f"loss.target.{name}"], t)

    # resume for two more steps: the first update after resuming averages the *restored* target
    resumed = module()
    restored_target: list[list[torch.Tensor]] = []
    hook = resumed.loss.after_optimizer_step
    resumed.loss.after_optimizer_step = lambda agent: (  # type: ignore[method-assign]
        restored_target.append([t.detach().clone() for t in resumed.loss.target.parameters()]), hook(agent))[1]
    _fit(resumed, batches, tmp_path / "b", max_steps=5, ckpt_path=str(path))
    assert len(restored_target) == 2
    for r, t in zip(restored_target[0], first.loss.target.parameters()):
        assert torch.equal(r, t.detach())


DDP_SCRIPT = r'''
import copy, sys, torch
import lightning.pytorch as pl
from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.pretrain import PretrainModule

out = sys.argv[1]
def batch(seed):
    g = torch.Generator().manual_seed(seed)
    lengths = torch.tensor([5, 3])
    mask = torch.arange(5)[None, :] < lengths[:, None]
    actions = torch.randint(0, 6, (2, 5), generator=g).masked_fill(~mask, -1)
    feats = torch.rand(2, 5, 8, 7, 7, generator=g) * mask[:, :, None, None, None]
    return TrajectoryBatch(actions=actions, lengths=lengths, mask=mask, features=feats)

torch.manual_seed(0)
module = PretrainModule(loss_name="pbl", loss_args={"horizon": 2, "ema_decay": 0.5}, backbone="precomputed",
                        in_channels=8, hidden_size=16, lr=1e-2)
# a different batch on each rank (Lightning's distributed sampler splits the list)
loader = torch.utils.data.DataLoader([batch(i) for i in range(8)], batch_size=None, collate_fn=copy.copy)
trainer = pl.Trainer(max_steps=3, accelerator="cpu", devices=2, strategy="ddp", logger=False, enable_progress_bar=False,
                     enable_model_summary=False, enable_checkpointing=False, default_root_dir=out)
trainer.fit(module, train_dataloaders=loader)
torch.save({"target": [p.detach() for p in module.loss.target.parameters()],
            "online": [p.detach() for p in module.agent.compressor.parameters()],
            "step": trainer.global_step}, f"{out}/rank{trainer.global_rank}.pt")
'''


@pytest.mark.slow
def test_pbl_ema_stays_identical_across_ddp_ranks(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Two CPU DDP ranks on different data: after the steps, both hold the same EMA target, which is
    not the online compressor (each rank applied the same update after the same averaged step)."""
    import os
    import signal
    import socket
    import subprocess
    import sys

    script = tmp_path / "ddp_pbl.py"
    script.write_text(DDP_SCRIPT)
    with socket.socket() as sock:  # a free port for the rendezvous
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
                             f"--master_port={port}", str(script), str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env={**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"})
    try:
        _, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the launcher and both ranks
        _, stderr = proc.communicate()
        pytest.fail(f"DDP run timed out: {stderr[-3000:]}")
    assert proc.returncode == 0, stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["step"] == r1["step"] == 3
    for a, b in zip(r0["online"], r1["online"]):
        assert torch.equal(a, b)
    for a, b in zip(r0["target"], r1["target"]):
        assert torch.equal(a, b)
    assert not all(torch.equal(t, o) for t, o in zip(r0["target"], r0["online"]))
