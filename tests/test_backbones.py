"""Frozen backbones: shapes, frozen for good, deterministic from their arguments, chosen per dataset."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from embodied_aux.backbones import BACKBONES, FrozenBackbone, backbone_out_channels, build_backbone, resolve_backbone
from embodied_aux.errors import UserError
from embodied_aux.models.compressor import Compressor

FRAMES = {"storage": "frames", "frame_shape": [64, 64, 3]}
FEATURES = {"storage": "features", "feature_shape": [32, 7, 7], "backbone": {"name": "clip_rn50", "args": {}}}


def frames(n: int = 4, size: int = 64, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=g)


@pytest.mark.parametrize("size", [32, 64, 96, 224])
def test_random_conv_shapes(size: int) -> None:
    bb = build_backbone("random_conv", channels=24)
    out = bb(frames(3, size))
    assert out.shape == (3, 24, 7, 7) and out.dtype == torch.float32
    assert torch.isfinite(out).all() and 0.5 < float(out.std()) < 2.0  # O(1) features


def test_random_conv_rejects_tiny_or_wrong_frames() -> None:
    bb = build_backbone("random_conv", channels=8)
    with pytest.raises(ValueError, match="at least 32"):
        bb(frames(1, 16))
    with pytest.raises(ValueError, match="uint8"):
        bb(frames(1).float())


def test_random_conv_is_informative() -> None:
    bb = build_backbone("random_conv", channels=32)
    a, b = bb(frames(8, seed=1)), bb(frames(8, seed=2))
    assert (a - b).abs().mean() > 0.1  # different images, different features
    dark = torch.zeros(1, 64, 64, 3, dtype=torch.uint8)
    dark[:, :, 32:] = 255
    assert not torch.allclose(bb(dark), bb(dark.flip(2)))  # layout is kept, not only colour


def test_random_conv_deterministic_across_instances() -> None:
    x = frames()
    torch.manual_seed(123)
    a = build_backbone("random_conv", channels=16, seed=3)
    torch.manual_seed(456)
    b = build_backbone("random_conv", channels=16, seed=3)
    c = build_backbone("random_conv", channels=16, seed=4)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    assert torch.equal(a(x), b(x))
    assert not torch.allclose(a(x), c(x))


def test_global_rng_untouched() -> None:
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    build_backbone("random_conv", channels=8)
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("name,kwargs,inp", [
    ("random_conv", {"channels": 8}, lambda: frames(2)),
    ("precomputed", {"channels": 8}, lambda: torch.randn(2, 8, 7, 7).half()),
])
def test_frozen_for_good(name: str, kwargs: dict, inp) -> None:
    bb = build_backbone(name, **kwargs)
    assert isinstance(bb, FrozenBackbone) and not bb.training
    assert not any(p.requires_grad for p in bb.parameters())
    parent = nn.Sequential(bb)
    parent.train()
    assert not bb.training and all(not m.training for m in bb.modules())
    out = bb(inp())
    assert not out.requires_grad


def test_gradients_reach_the_compressor_not_the_backbone() -> None:
    bb = build_backbone("random_conv", channels=8)
    comp = Compressor(bb.out_channels)
    comp(bb(frames(2))).sum().backward()
    assert all(p.grad is not None for p in comp.parameters())
    assert all(p.grad is None for p in bb.parameters())


def test_weights_stay_out_of_checkpoints_and_load_strictly() -> None:
    parent = nn.ModuleDict({"backbone": build_backbone("random_conv", channels=8), "head": nn.Linear(2, 2)})
    state = parent.state_dict()
    assert sorted(state) == ["head.bias", "head.weight"]
    fresh = nn.ModuleDict({"backbone": build_backbone("random_conv", channels=8), "head": nn.Linear(2, 2)})
    fresh.load_state_dict(state, strict=True)
    x = frames(2)
    assert torch.equal(fresh["backbone"](x), parent["backbone"](x))
    # an older checkpoint holding backbone weights still loads
    legacy = {f"backbone.{k}": v.clone() for k, v in parent["backbone"].named_parameters()} | state
    fresh.load_state_dict(legacy, strict=True)


def test_follows_the_module_device() -> None:
    bb = build_backbone("random_conv", channels=8).to("cpu")
    assert bb.device.type == "cpu" and bb(frames(1)).device.type == "cpu"


def test_precomputed() -> None:
    bb = build_backbone("precomputed", channels=8)
    x = torch.randn(3, 8, 7, 7).half()
    assert torch.equal(bb(x), x.float())
    with pytest.raises(ValueError, match="expected 8 channels"):
        bb(torch.zeros(3, 9, 7, 7))
    assert build_backbone("precomputed").out_channels is None


def test_names_and_arguments() -> None:
    assert set(BACKBONES) == {"random_conv", "clip_rn50", "precomputed"}
    with pytest.raises(UserError, match="unknown backbone 'resnet'.*random_conv"):
        build_backbone("resnet")
    with pytest.raises(UserError, match="unknown argument.*chanels.*accepted: channels, seed"):
        build_backbone("random_conv", chanels=3)
    with pytest.raises(UserError, match="positive int"):
        build_backbone("random_conv", channels=0)
    assert backbone_out_channels("random_conv", channels=7) == 7
    assert backbone_out_channels("clip_rn50") == 2048


def test_resolve_backbone_for_datasets() -> None:
    assert resolve_backbone(FRAMES).name == "random_conv"
    assert resolve_backbone(FRAMES, "random_conv", {"channels": 64}).out_channels == 64
    assert resolve_backbone(FRAMES, "clip_rn50").out_channels == 2048
    spec = resolve_backbone(FEATURES)
    clip = {"name": "clip_rn50", "args": {"weights": "openai"}}  # the recorded backbone, defaults filled in
    assert (spec.name, spec.out_channels, spec.args) == ("precomputed", 32, {"channels": 32, "source": clip})
    assert spec.build().out_channels == 32 and spec.build().source == clip
    unknown = {"storage": "features", "feature_shape": [32, 7, 7]}  # features from some other tool
    assert resolve_backbone(unknown).args == {"channels": 32}
    with pytest.raises(UserError, match=r"--model.backbone=precomputed: this dataset holds frames"):
        resolve_backbone(FRAMES, "precomputed")
    with pytest.raises(UserError, match=r"--model.backbone=random_conv: this dataset holds precomputed features \(made with clip_rn50 "):
        resolve_backbone(FEATURES, "random_conv")
    with pytest.raises(UserError, match="channels=16 but"):
        resolve_backbone(FEATURES, "precomputed", {"channels": 16})


def test_frame_backbone_arguments_do_not_follow_onto_features() -> None:
    """``fit --config pretrain_small.yaml --data.root=FEATURES --model.backbone=null``: the config's
    random_conv arguments are not precomputed's, and must not make the run fail."""
    made = {"name": "random_conv", "args": {"channels": 128, "seed": 0}}
    feats = {"storage": "features", "feature_shape": [128, 7, 7], "backbone": made}
    for name in (None, "precomputed"):
        spec = resolve_backbone(feats, name, {"channels": 128, "seed": 0})
        assert spec.name == "precomputed" and spec.args == {"channels": 128, "source": made}
        assert spec.build().out_channels == 128
    assert resolve_backbone(feats, None, {"channels": 2048, "seed": 3}).out_channels == 128  # ignored, not followed
    # naming the backbone that made the features, in any spelling of its arguments, reads them
    for args in ({}, {"channels": 128}, {"channels": 128, "seed": 0}):
        assert resolve_backbone(feats, "random_conv", args).args == {"channels": 128, "source": made}
    with pytest.raises(UserError, match=r'made with random_conv \{"channels": 128, "seed": 0\}.*features of random_conv \{"channels": 128, "seed": 1\}'):
        resolve_backbone(feats, "random_conv", {"seed": 1})
    other = {"name": "random_conv", "args": {"channels": 128, "seed": 1}}
    with pytest.raises(UserError, match="trained on features of random_conv"):
        resolve_backbone(feats, "precomputed", {"channels": 128, "source": other})


def _clip_weights(seed: int = 1) -> dict[str, torch.Tensor]:
    """A full CLIP-style state dict (visual trunk with non-trivial batch-norm statistics, an attention
    pool and a text tower key), as OpenAI's and open_clip's RN50 files lay it out."""
    from embodied_aux.backbones.clip_rn50 import ModifiedResNetTrunk

    torch.manual_seed(seed)
    trunk = ModifiedResNetTrunk()
    with torch.no_grad():
        for m in trunk.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.1, 0.1)
    state = {f"visual.{k}": v for k, v in trunk.state_dict().items()}
    state["visual.attnpool.c_proj.weight"] = torch.zeros(1024, 2048)
    state["token_embedding.weight"] = torch.zeros(4, 8)
    return state


def test_clip_rn50_random_init_maps_224_frames_to_layer4() -> None:
    bb = build_backbone("clip_rn50", weights=None)  # random weights, nothing read or downloaded
    assert bb.out_channels == 2048 and not bb.training
    assert not hasattr(bb.visual, "attnpool")
    out = bb(frames(1, 224))
    assert out.shape == (1, 2048, 7, 7) and out.dtype == torch.float32 and torch.isfinite(out).all()
    assert bb(frames(1, 64)).shape == (1, 2048, 7, 7)  # other sizes are resized to 224 first
    assert not any(p.requires_grad for p in bb.parameters())
    assert bb.state_dict() == {}  # rebuilt from (name, args), never checkpointed


def test_clip_rn50_loads_a_weights_file(tmp_path: Path) -> None:
    """open_clip's layout (a torch state dict of the whole CLIP model), stored in half precision."""
    state = _clip_weights()
    path = tmp_path / "open_clip_pytorch_model.bin"
    torch.save({k: v.half() if v.is_floating_point() else v for k, v in state.items()}, path)
    bb = build_backbone("clip_rn50", weights=str(path))
    for name, value in bb.visual.state_dict().items():
        assert value.dtype == state[f"visual.{name}"].dtype
        torch.testing.assert_close(value, state[f"visual.{name}"].half().to(value.dtype))
    assert bb.args == {"weights": str(path)}  # what a checkpoint or dataset.json records


# OpenAI's RN50.pt is a TorchScript archive: the test must write one, and torch 2.13 deprecates jit.script
@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_clip_rn50_loads_a_torchscript_archive(tmp_path: Path) -> None:
    """OpenAI's RN50.pt is a TorchScript archive of the whole model (its weights under ``visual.``)."""
    from embodied_aux.backbones.clip_rn50 import ModifiedResNetTrunk

    class Clip(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.visual = ModifiedResNetTrunk()

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.visual(x)

    model = Clip()
    model.visual.load_state_dict({k[len("visual."):]: v for k, v in _clip_weights(2).items() if k.startswith("visual.") and "attnpool" not in k})
    path = tmp_path / "RN50.pt"
    torch.jit.script(model.eval()).save(str(path))
    bb = build_backbone("clip_rn50", weights=str(path))
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(bb.visual(x), model.visual(x))


def test_clip_rn50_openai_tag_reads_the_documented_place(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.backbones.clip_rn50 import WEIGHTS_ENV

    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path / "absent.pt"))
    with pytest.raises(UserError, match=rf"no CLIP RN50 weights at .*absent.pt; put OpenAI's RN50.pt there, set {WEIGHTS_ENV}"):
        build_backbone("clip_rn50")  # weights="openai" is the default
    path = tmp_path / "RN50.bin"
    torch.save(_clip_weights(), path)
    monkeypatch.setenv(WEIGHTS_ENV, str(path))
    assert build_backbone("clip_rn50").args == {"weights": "openai"}


def test_clip_rn50_bad_weights_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        build_backbone("clip_rn50", weights="/nonexistent/RN50.pt")
    other = tmp_path / "resnet18.pt"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "fc.weight": torch.zeros(10, 512)}, other)
    with pytest.raises(UserError, match=r"resnet18.pt is not a CLIP RN50 checkpoint \(missing"):
        build_backbone("clip_rn50", weights=str(other))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="could not read weights"):
        build_backbone("clip_rn50", weights=str(junk))


def test_clip_rn50_safetensors(tmp_path: Path) -> None:
    """open_clip's ``open_clip_model.safetensors`` needs the [clip] extra (safetensors)."""
    safetensors = pytest.importorskip("safetensors.torch")
    path = tmp_path / "open_clip_model.safetensors"
    safetensors.save_file(_clip_weights(), str(path))
    bb = build_backbone("clip_rn50", weights=str(path))
    torch.testing.assert_close(bb.visual.conv1.weight, _clip_weights()["visual.conv1.weight"])
