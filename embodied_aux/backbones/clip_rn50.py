"""`clip_rn50`: CLIP ResNet-50's visual trunk up to layer4, features 2048x7x7.

The reference study's backbone (after EmbCLIP): the attention pool is dropped and the layer4 map
is used as it is. Frames are resized to 224x224 (bicubic, antialiased when shrinking) and
normalised with CLIP's mean and std.

The trunk is CLIP's ``ModifiedResNet`` (Radford et al. 2021: a 3-conv stem with an average pool,
anti-aliased strided blocks), written here in plain torch with the parameter names of OpenAI's
``clip`` and of open_clip, so their RN50 weight files load as they are. It is not taken from
open_clip because open_clip needs torchvision, and the only torchvision that installs beside the
CPU torch build (PyPI's, CUDA-linked) fails to import there and breaks torchmetrics and Lightning
with it (docs/data.md, "CLIP RN50 weights"). Weights never come from the network: a local file,
or None for random initialisation (tests only).
"""
from __future__ import annotations

import os
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from embodied_aux.backbones.base import FrozenBackbone
from embodied_aux.errors import UserError

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
IMAGE_SIZE = 224
OUT_CHANNELS = 2048
LAYERS = (3, 4, 6, 3)  # RN50
WIDTH = 64
#: environment variable naming the weights file that ``weights="openai"`` loads
WEIGHTS_ENV = "EMBODIED_AUX_CLIP_RN50"
#: where ``weights="openai"`` looks when the variable is unset: where OpenAI's ``clip`` package caches RN50
DEFAULT_WEIGHTS = Path("~/.cache/clip/RN50.pt")


class Bottleneck(nn.Module):
    """CLIP's bottleneck: stride-1 convs; a stride > 1 is an average pool after conv2 (and before the
    downsampling 1x1 conv), which anti-aliases the subsampling."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.avgpool = nn.AvgPool2d(stride) if stride > 1 else nn.Identity()
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.downsample: nn.Module | None = None
        if stride > 1 or inplanes != planes * self.expansion:
            self.downsample = nn.Sequential(OrderedDict([
                ("-1", nn.AvgPool2d(stride)),  # the name OpenAI's weights use
                ("0", nn.Conv2d(inplanes, planes * self.expansion, 1, bias=False)),
                ("1", nn.BatchNorm2d(planes * self.expansion)),
            ]))

    def forward(self, x: Tensor) -> Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(self.avgpool(out)))
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity)


class ModifiedResNetTrunk(nn.Module):
    """CLIP's ModifiedResNet without its attention pool: images [N, 3, 224, 224] -> layer4 [N, 2048, 7, 7].

    >>> ModifiedResNetTrunk(layers=(1, 1, 1, 1), width=8)(torch.zeros(1, 3, 64, 64)).shape
    torch.Size([1, 256, 2, 2])
    """

    def __init__(self, layers: tuple[int, int, int, int] = LAYERS, width: int = WIDTH) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, width // 2, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width // 2)
        self.conv2 = nn.Conv2d(width // 2, width // 2, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width // 2)
        self.conv3 = nn.Conv2d(width // 2, width, 3, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(width)
        self.avgpool = nn.AvgPool2d(2)
        self._inplanes = width
        self.layer1 = self._make_layer(width, layers[0])
        self.layer2 = self._make_layer(width * 2, layers[1], stride=2)
        self.layer3 = self._make_layer(width * 4, layers[2], stride=2)
        self.layer4 = self._make_layer(width * 8, layers[3], stride=2)

    def _make_layer(self, planes: int, blocks: int, stride: int = 1) -> nn.Sequential:
        layers = [Bottleneck(self._inplanes, planes, stride)]
        self._inplanes = planes * Bottleneck.expansion
        layers += [Bottleneck(self._inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = self.avgpool(F.relu(self.bn3(self.conv3(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def _read_state_dict(path: Path) -> Mapping[str, Tensor]:
    """Tensors of a weights file: a torch state dict (open_clip's ``.bin``/``.pt``, or a training
    checkpoint with ``state_dict``), a TorchScript archive (OpenAI's ``RN50.pt``) or safetensors."""
    if path.suffix == ".safetensors":
        try:
            from safetensors.torch import load_file
        except ImportError:
            raise UserError(f"clip_rn50: {path} is a safetensors file; pip install 'embodied-aux[clip]' (safetensors) "
                            "or use the .bin/.pt file") from None
        return load_file(str(path))
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            scripted = any(n.endswith("/constants.pkl") or n == "constants.pkl" for n in zf.namelist())
        if scripted:  # OpenAI's archive: TorchScript, no pickled Python objects
            return torch.jit.load(str(path), map_location="cpu").state_dict()
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, Mapping) and isinstance(state.get("state_dict"), Mapping):
        state = state["state_dict"]
    if not isinstance(state, Mapping):
        raise UserError(f"clip_rn50: {path} holds a {type(state).__name__}, not a state dict")
    return state


def trunk_state(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """The trunk's tensors of a full CLIP state dict (``visual.*``; an open_clip training checkpoint's
    ``module.visual.*``) or of a bare visual one; the attention pool is dropped.

    >>> sorted(trunk_state({"visual.conv1.weight": 1, "visual.attnpool.c_proj.bias": 2, "token_embedding.weight": 3}))
    ['conv1.weight']
    """
    for prefix in ("module.visual.", "visual."):
        if any(k.startswith(prefix) for k in state):
            state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            break
    return {k: v for k, v in state.items() if not k.startswith("attnpool.")}


def resolve_weights(weights: str) -> Path:
    """The file ``weights`` names: a path, or ``"openai"`` for ``$EMBODIED_AUX_CLIP_RN50`` else ~/.cache/clip/RN50.pt."""
    if weights == "openai":
        path = Path(os.environ.get(WEIGHTS_ENV) or DEFAULT_WEIGHTS).expanduser()
        if not path.is_file():
            raise UserError(f"clip_rn50: no CLIP RN50 weights at {path}; put OpenAI's RN50.pt there, set {WEIGHTS_ENV}=FILE "
                            "or pass --backbone_args.weights=FILE (docs/data.md, 'CLIP RN50 weights')")
        return path
    path = Path(weights).expanduser()
    if not path.is_file():
        raise UserError(f"clip_rn50: weights file {weights} not found")
    return path


class ClipRN50Backbone(FrozenBackbone):
    """CLIP RN50 visual trunk up to layer4.

    Args:
        weights: a local weights file (OpenAI's ``RN50.pt``, or open_clip's RN50 ``openai``
            checkpoint); ``"openai"`` for the file at ``$EMBODIED_AUX_CLIP_RN50`` or
            ``~/.cache/clip/RN50.pt``; or None for random initialisation (tests only: the features
            mean nothing). Nothing is ever downloaded.
    """

    name = "clip_rn50"

    def __init__(self, weights: str | None = "openai") -> None:
        super().__init__(OUT_CHANNELS, {"weights": weights})
        self.visual = ModifiedResNetTrunk()
        if weights is not None:
            path = resolve_weights(weights)
            try:
                state = trunk_state(_read_state_dict(path))
            except UserError:
                raise
            except Exception as exc:
                raise UserError(f"clip_rn50: could not read weights {path} ({type(exc).__name__}: {exc})") from None
            missing, unexpected = _load(self.visual, state)
            if missing or unexpected:
                raise UserError(f"clip_rn50: {path} is not a CLIP RN50 checkpoint (missing {len(missing)} tensors, e.g. "
                                f"{missing[:2]}; unexpected {len(unexpected)}, e.g. {unexpected[:2]})")
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)
        self._freeze()

    def extract(self, images: Tensor) -> Tensor:
        if tuple(images.shape[-2:]) != (IMAGE_SIZE, IMAGE_SIZE):
            shrink = min(images.shape[-2:]) > IMAGE_SIZE
            images = F.interpolate(images, size=(IMAGE_SIZE, IMAGE_SIZE), mode="bicubic", align_corners=False, antialias=shrink)
            images = images.clamp_(0.0, 1.0)
        x = (images - self.mean) / self.std
        return self.visual(x.to(self.mean.dtype)).float()


def _load(module: nn.Module, state: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """Copy ``state`` into ``module`` (half-precision files are cast); shapes must match."""
    own = module.state_dict()
    optional = [k for k in own if k.endswith("num_batches_tracked")]  # unused in eval mode; not in every file
    missing = [k for k in own if k not in state and k not in optional]
    unexpected = [k for k in state if k not in own or tuple(state[k].shape) != tuple(own[k].shape)]
    if not missing and not unexpected:
        module.load_state_dict({k: state[k].to(own[k].dtype) if k in state else own[k] for k in own})
    return missing, unexpected
