"""PretrainModule: gradients reach the right modules, padding invariance, checkpoints as plain data."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from embodied_aux.data.datamodule import TrajectoryDataModule
from embodied_aux.errors import UserError
from embodied_aux.pretrain import PretrainModule, build_loss


@pytest.fixture(scope="module")
def explore_batch(tiny_data: Path):
    dm = TrajectoryDataModule(root=str(tiny_data), tasks="explore", max_frames_per_batch=400, num_workers=0)
    batches = iter(dm.train_dataloader())  # what fit trains on (seeded: the same batches every time)
    batch = next(b for b in batches if not bool(b.mask.all()))  # the first with padding
    batches.close()
    assert batch.frames is not None and batch.batch_size > 1 and not bool(batch.mask.all())
    return batch


def _small(loss_name: str = "imitation", **kw) -> PretrainModule:
    torch.manual_seed(0)
    return PretrainModule(loss_name=loss_name, backbone="random_conv", backbone_args={"channels": 16}, hidden_size=32, **kw)


def test_gradients_reach_compressor_gru_and_heads_not_backbone(explore_batch) -> None:
    module = _small().train()
    _, result = module(explore_batch, torch.Generator().manual_seed(0))
    result["loss"].backward()
    for name in ("agent.compressor", "agent.action_embedding", "agent.state_encoder", "loss"):
        grads = [p.grad for n, p in module.named_parameters() if n.startswith(name)]
        assert grads and all(g is not None and g.abs().sum() > 0 for g in grads), name
    backbone = list(module.backbone.parameters())
    assert backbone and all(not p.requires_grad and p.grad is None for p in backbone)
    assert not module.backbone.training  # stays in eval mode inside a training module


def test_padding_does_not_change_the_loss(explore_batch) -> None:
    module = _small().eval()
    _, a = module(explore_batch, torch.Generator().manual_seed(0))
    noisy = explore_batch.to("cpu")
    frames = noisy.frames.clone()
    frames[~noisy.mask] = 255  # garbage in every padded step
    noisy.frames = frames
    _, b = module(noisy, torch.Generator().manual_seed(0))
    assert torch.allclose(a["loss"], b["loss"]) and torch.allclose(a["action_acc"], b["action_acc"])


def test_backbone_runs_on_real_frames_only(explore_batch) -> None:
    module = _small()
    feats = module.features(explore_batch)
    assert feats.shape == (*explore_batch.mask.shape, 16, 7, 7)
    assert torch.all(feats[~explore_batch.mask] == 0) and feats[explore_batch.mask].abs().sum() > 0


def test_bad_loss_args_name_the_objective() -> None:
    with pytest.raises(UserError, match="imitation.*label_smoothin"):
        build_loss("imitation", {"label_smoothin": 0.1})
    with pytest.raises(UserError, match="unknown loss 'nope'.*imitation"):
        build_loss("nope", {})


def test_cli_strings_are_converted_to_declared_types() -> None:
    loss = build_loss("cpca", {"horizon": "8"})
    assert loss.horizon == 8


@pytest.mark.parametrize("embed", [0, 6])
def test_checkpoint_rebuilds_the_agent_with_its_action_embedding(explore_batch, tmp_path: Path, embed: int) -> None:
    from embodied_aux.pretrain import load_pretrained_agent

    module = _small(prev_action_embed=embed).eval()
    path = tmp_path / "m.ckpt"
    torch.save({"hyper_parameters": dict(module.hparams), "state_dict": module.state_dict()}, path)
    loaded = load_pretrained_agent(path)
    assert loaded.agent.prev_action_embed == embed
    assert loaded.agent.state_encoder.input_size == 1568 + embed
    with torch.no_grad():
        feats = module.features(explore_batch)
        a = module.agent(feats, explore_batch.lengths, explore_batch.mask, actions=explore_batch.actions).beliefs
        b = loaded.agent(feats, explore_batch.lengths, explore_batch.mask, actions=explore_batch.actions).beliefs
    assert torch.equal(a, b)


def test_negative_prev_action_embed_is_a_user_error() -> None:
    with pytest.raises(UserError, match="prev_action_embed"):
        _small(prev_action_embed=-1)


# trains on a bare loader on purpose (no validation), which Lightning points out
@pytest.mark.filterwarnings("ignore:You defined a `validation_step` but have no `val_dataloader`")
def test_objective_hook_runs_after_each_optimizer_step_only(explore_batch, tmp_path: Path) -> None:
    """`AuxLoss.after_optimizer_step` sees the post-step weights, once per step (not per accumulated batch)."""
    import lightning.pytorch as pl

    module = _small()
    initial = module.agent.compressor.net[0].weight.detach().clone()
    seen: list[torch.Tensor] = []
    module.loss.after_optimizer_step = lambda agent: seen.append(agent.compressor.net[0].weight.detach().clone())  # type: ignore[method-assign]
    trainer = pl.Trainer(max_steps=2, accumulate_grad_batches=2, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path)
    loader = torch.utils.data.DataLoader([explore_batch] * 4, batch_size=None, collate_fn=lambda b: b)
    trainer.fit(module, train_dataloaders=loader)
    assert trainer.global_step == 2 and len(seen) == 2
    assert not torch.equal(seen[0], initial) and not torch.equal(seen[1], seen[0])
    assert torch.equal(seen[1], module.agent.compressor.net[0].weight.detach())
