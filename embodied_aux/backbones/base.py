"""`FrozenBackbone`: the contract every frozen visual backbone keeps.

A backbone maps uint8 frames [N, H, W, 3] to float features [N, C, 7, 7]. It is frozen for good:
no parameter requires a gradient, it stays in eval mode even when a parent module calls
``.train()`` (batch-norm statistics never move), and its forward runs under ``torch.no_grad()``.
``torch.inference_mode()`` is deliberately *not* used: its outputs cannot be saved for backward,
and the trainable compressor consumes them.

Its weights are a pure function of its constructor arguments (a seed, or a weights file), so they
are left out of ``state_dict()``: a pretraining checkpoint records only the backbone's name and
arguments and `build_backbone` rebuilds the same module. Loading a state dict that lacks them (or
an older one that has them) works either way.
"""
from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import Tensor, nn

from embodied_aux.data.schema import FEATURE_GRID


class FrozenBackbone(nn.Module):
    """Base class: frames uint8 [N, H, W, 3] -> features float32 [N, out_channels, 7, 7].

    Subclasses build their layers in ``__init__``, call ``self._freeze()`` at its end and
    implement :meth:`extract` on a float tensor already on the module's device.

    Attributes:
        name: the registered name (``random_conv``, ...).
        out_channels: C of the output, or None when only the data can tell (``precomputed``).
        args: the constructor arguments, plain data (what a checkpoint records).
    """

    name: str = ""
    #: whether ``forward`` takes frames (True) or already-computed features (False)
    takes_frames: bool = True

    def __init__(self, out_channels: int | None, args: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        self.out_channels = out_channels
        self.args: dict[str, Any] = dict(args or {})
        self._register_state_dict_hook(_drop_own_state)
        self._register_load_state_dict_pre_hook(_fill_own_state, with_module=True)

    def _freeze(self) -> None:
        self.requires_grad_(False)
        super().train(False)

    def train(self, mode: bool = True) -> "FrozenBackbone":
        """Stay in eval mode whatever ``mode`` is: the backbone is frozen."""
        return super().train(False)

    @property
    def device(self) -> torch.device:
        for t in self.parameters():
            return t.device
        for t in self.buffers():
            return t.device
        return torch.device("cpu")

    def forward(self, frames: Tensor) -> Tensor:
        """uint8 frames [N, H, W, 3] (any device) -> float32 features [N, C, 7, 7] on the module's device."""
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"{self.name}: expected frames [N, H, W, 3], got {list(frames.shape)}")
        if frames.dtype != torch.uint8:
            raise ValueError(f"{self.name}: expected uint8 frames, got {frames.dtype}")
        with torch.no_grad():
            x = frames.to(self.device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)
            out = self.extract(x)
        return out

    def extract(self, images: Tensor) -> Tensor:
        """images float [N, 3, H, W] in [0, 1] -> features [N, C, 7, 7]."""
        raise NotImplementedError

    def extra_repr(self) -> str:
        return f"name={self.name!r}, out_channels={self.out_channels}, args={self.args}"


def _drop_own_state(module: nn.Module, state_dict: dict[str, Any], prefix: str, local_metadata: Any) -> None:
    # Weights are rebuilt from the arguments: keep them out of checkpoints (CLIP RN50 is ~100 MB).
    for key in [k for k in state_dict if k.startswith(prefix)]:
        del state_dict[key]


def _fill_own_state(module: nn.Module, state_dict: dict[str, Any], prefix: str, *args: Any) -> None:
    # A checkpoint without backbone weights loads strictly: fill the missing keys with the current values.
    for name, value in _persistent_state(module, prefix).items():
        state_dict.setdefault(name, value)


def _persistent_state(module: nn.Module, prefix: str) -> dict[str, Tensor]:
    """What ``state_dict()`` would hold without the drop hook (parameters and persistent buffers)."""
    out: dict[str, Tensor] = {}
    for mod_name, mod in module.named_modules(prefix=prefix.rstrip(".")):
        head = f"{mod_name}." if mod_name else ""
        for name, p in mod.named_parameters(recurse=False):
            out[head + name] = p.detach()
        for name, b in mod.named_buffers(recurse=False):
            if name not in mod._non_persistent_buffers_set:
                out[head + name] = b.detach()
    return out


def check_features(features: Tensor, name: str) -> Tensor:
    if features.ndim != 4 or tuple(features.shape[2:]) != (FEATURE_GRID, FEATURE_GRID):
        raise ValueError(f"{name}: expected features [N, C, 7, 7], got {list(features.shape)}")
    return features
