"""Frozen visual backbones, selected by name: frames uint8 [N, H, W, 3] -> features [N, C, 7, 7].

========================  =====================================================================
``random_conv``           seeded frozen random CNN (``channels=128``, ``seed=0``); default for frames
``clip_rn50``             CLIP ResNet-50 layer4 (``weights``: a local file, ``openai`` or None)
``precomputed``           identity for feature datasets (``channels`` from ``feature_shape``)
========================  =====================================================================

Every backbone is frozen (no gradients, always eval mode) and deterministic given its arguments,
so checkpoints store ``(name, args)`` rather than its weights (see `FrozenBackbone`).

>>> bb = build_backbone("random_conv", channels=8)
>>> bb.out_channels, bb.training, any(p.requires_grad for p in bb.parameters())
(8, False, False)
"""
from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from embodied_aux.backbones.base import FrozenBackbone
from embodied_aux.errors import UserError

__all__ = ["BACKBONES", "BackboneSpec", "FrozenBackbone", "backbone_out_channels", "batch_features", "build_backbone",
           "resolve_backbone"]


def batch_features(backbone: Any, batch: Any) -> Any:
    """Backbone features V [B, T, C, 7, 7] of a `TrajectoryBatch`: its precomputed features, or the
    frozen backbone run (without gradients) on the real frames only, zeros at padded steps."""
    import torch

    if batch.features is not None:
        return batch.features.float()
    if batch.frames is None:
        raise UserError("batch holds neither frames nor features")
    with torch.no_grad():
        real = backbone(batch.frames[batch.mask])
    out = real.new_zeros((*batch.mask.shape, *real.shape[1:]))
    out[batch.mask] = real
    return out


def _random_conv(**kw: Any) -> FrozenBackbone:
    from embodied_aux.backbones.random_conv import RandomConvBackbone

    return RandomConvBackbone(**kw)


def _clip_rn50(**kw: Any) -> FrozenBackbone:
    from embodied_aux.backbones.clip_rn50 import ClipRN50Backbone

    return ClipRN50Backbone(**kw)


def _precomputed(**kw: Any) -> FrozenBackbone:
    from embodied_aux.backbones.precomputed import PrecomputedFeatures

    return PrecomputedFeatures(**kw)


#: name -> factory (imports lazily: a backbone's module is imported only when it is built)
BACKBONES: dict[str, Callable[..., FrozenBackbone]] = {
    "random_conv": _random_conv,
    "clip_rn50": _clip_rn50,
    "precomputed": _precomputed,
}
_SIGNATURES: dict[str, tuple[str, str]] = {
    "random_conv": ("embodied_aux.backbones.random_conv", "RandomConvBackbone"),
    "clip_rn50": ("embodied_aux.backbones.clip_rn50", "ClipRN50Backbone"),
    "precomputed": ("embodied_aux.backbones.precomputed", "PrecomputedFeatures"),
}
FRAME_BACKBONES = ("random_conv", "clip_rn50")


def _check_args(name: str, args: Mapping[str, Any]) -> None:
    import importlib

    module, cls = _SIGNATURES[name]
    params = inspect.signature(getattr(importlib.import_module(module), cls).__init__).parameters
    allowed = [p for p in params if p != "self"]
    bad = [k for k in args if k not in allowed]
    if bad:
        raise UserError(f"backbone {name!r}: unknown argument(s) {', '.join(bad)} (accepted: {', '.join(allowed) or 'none'})")


def build_backbone(name: str, **kwargs: Any) -> FrozenBackbone:
    """Build the frozen backbone ``name`` with its keyword arguments.

    Raises:
        UserError: unknown name (the message lists the known ones) or unknown argument.
    """
    if name not in BACKBONES:
        raise UserError(f"unknown backbone {name!r} (available: {', '.join(BACKBONES)})")
    _check_args(name, kwargs)
    try:
        return BACKBONES[name](**kwargs)
    except (TypeError, ValueError) as exc:
        raise UserError(f"backbone {name!r}: {exc}") from None


def backbone_out_channels(name: str, **kwargs: Any) -> int | None:
    """Feature channels C of a backbone without building it (None: ``precomputed`` without ``channels``).

    >>> backbone_out_channels("random_conv"), backbone_out_channels("clip_rn50")
    (128, 2048)
    """
    if name not in BACKBONES:
        raise UserError(f"unknown backbone {name!r} (available: {', '.join(BACKBONES)})")
    _check_args(name, kwargs)
    if name == "random_conv":
        return int(kwargs.get("channels", 128))
    if name == "clip_rn50":
        return 2048
    ch = kwargs.get("channels")
    return None if ch is None else int(ch)


@dataclass(frozen=True)
class BackboneSpec:
    """A backbone choice checked against a dataset: build it with ``build_backbone(spec.name, **spec.args)``."""

    name: str
    args: dict[str, Any] = field(default_factory=dict)
    out_channels: int | None = None

    def build(self) -> FrozenBackbone:
        return build_backbone(self.name, **self.args)


def resolve_backbone(dataset_info: Mapping[str, Any], name: str | None = None, args: Mapping[str, Any] | None = None,
                     option: str = "--model.backbone") -> BackboneSpec:
    """Pick or check the backbone for a dataset (its ``dataset.json`` as a dict).

    ``name=None`` picks the default: ``random_conv`` for frame datasets, ``precomputed`` for
    feature datasets. A frame dataset with ``precomputed``, or a feature dataset with a frame
    backbone, is a `UserError` naming ``option``. For feature datasets the channels come from
    ``feature_shape``, so the compressor's input channels follow the backbone either way.

    >>> resolve_backbone({"storage": "features", "feature_shape": [64, 7, 7]}).out_channels
    64
    >>> resolve_backbone({"storage": "frames", "frame_shape": [64, 64, 3]}, "random_conv", {"channels": 32})
    BackboneSpec(name='random_conv', args={'channels': 32}, out_channels=32)
    """
    args = dict(args or {})
    storage = dataset_info.get("storage", "frames")
    if storage == "features":
        shape = dataset_info.get("feature_shape")
        if not shape or len(shape) != 3:
            raise UserError(f"dataset.json: storage is 'features' but feature_shape is {shape!r} (expected [C, 7, 7])")
        made_by = dataset_info.get("backbone", {}).get("name", "an unknown backbone")
        if name not in (None, "precomputed"):
            raise UserError(f"{option}={name}: this dataset holds precomputed features (made with {made_by}), not frames; "
                            f"use {option}=precomputed (or leave it unset)")
        channels = int(shape[0])
        if args.get("channels") not in (None, channels):
            raise UserError(f"{option}=precomputed: channels={args['channels']} but the dataset's features have {channels}")
        args["channels"] = channels
        return BackboneSpec("precomputed", args, channels)
    if storage != "frames":
        raise UserError(f"dataset.json: unknown storage {storage!r} (expected 'frames' or 'features')")
    name = name or "random_conv"
    if name == "precomputed":
        raise UserError(f"{option}=precomputed: this dataset holds frames, not features; choose one of "
                        f"{', '.join(FRAME_BACKBONES)} or make a feature dataset with 'embodied-aux embed'")
    return BackboneSpec(name, args, backbone_out_channels(name, **args))
