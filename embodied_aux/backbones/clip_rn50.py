"""`clip_rn50`: CLIP ResNet-50's visual trunk through open_clip, layer4 features 2048x7x7.

The reference study's backbone (after EmbCLIP): the attention pool is dropped and the layer4 map
is used as it is. Frames are resized to 224x224 (bicubic, antialiased when shrinking) and
normalised with CLIP's mean and std. Weights never come from the network here: a local file, or a
pretrained tag already in open_clip's cache (looked up with the Hugging Face hub offline).
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any, Iterator

import torch
import torch.nn.functional as F
from torch import Tensor

from embodied_aux.backbones.base import FrozenBackbone
from embodied_aux.errors import UserError

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
IMAGE_SIZE = 224
OUT_CHANNELS = 2048


def _import_open_clip() -> Any:
    try:
        import open_clip
    except ImportError:
        raise UserError("backbone 'clip_rn50' needs open_clip: pip install 'embodied-aux[clip]'") from None
    return open_clip


@contextlib.contextmanager
def _offline() -> Iterator[None]:
    keys = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")
    old = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: "1" for k in keys})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class ClipRN50Backbone(FrozenBackbone):
    """CLIP RN50 visual trunk up to layer4.

    Args:
        weights: a local checkpoint file; or an open_clip pretrained tag (``openai``) that must
            already be in open_clip's cache (nothing is downloaded); or None for random
            initialisation (tests only: the features mean nothing).
    """

    name = "clip_rn50"

    def __init__(self, weights: str | None = "openai") -> None:
        super().__init__(OUT_CHANNELS, {"weights": weights})
        open_clip = _import_open_clip()
        pretrained = weights
        if weights is not None and (os.sep in weights or weights.endswith((".pt", ".bin", ".safetensors", ".pth"))):
            if not Path(weights).expanduser().is_file():
                raise UserError(f"clip_rn50: weights file {weights} not found")
            pretrained = str(Path(weights).expanduser())
        try:
            with _offline():
                model = open_clip.create_model("RN50", pretrained=pretrained)
        except UserError:
            raise
        except Exception as exc:
            raise UserError(
                f"clip_rn50: could not load weights {weights!r} without downloading ({type(exc).__name__}: {exc}); "
                "pass --backbone_args.weights=/path/to/RN50.pt or fetch them into open_clip's cache first"
            ) from None
        visual = model.visual
        visual.attnpool = None  # pooled embedding unused: layer4 map is the feature
        self.visual = visual
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)
        self._freeze()

    def extract(self, images: Tensor) -> Tensor:
        if tuple(images.shape[-2:]) != (IMAGE_SIZE, IMAGE_SIZE):
            shrink = min(images.shape[-2:]) > IMAGE_SIZE
            images = F.interpolate(images, size=(IMAGE_SIZE, IMAGE_SIZE), mode="bicubic", align_corners=False, antialias=shrink)
            images = images.clamp_(0.0, 1.0)
        x = (images - self.mean) / self.std
        v = self.visual
        dtype = next(v.parameters()).dtype
        x = x.to(dtype)
        if hasattr(v, "stem"):
            x = v.stem(x)
        else:  # older open_clip
            x = v.avgpool(v.act3(v.bn3(v.conv3(v.act2(v.bn2(v.conv2(v.act1(v.bn1(v.conv1(x))))))))))
        x = v.layer4(v.layer3(v.layer2(v.layer1(x))))
        return x.float()
