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
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping

from embodied_aux.errors import UserError

if TYPE_CHECKING:  # imported when first used (`__getattr__`): naming and checking a backbone needs no torch
    from embodied_aux.backbones.base import FrozenBackbone


def __getattr__(name: str) -> Any:
    if name == "FrozenBackbone":
        from embodied_aux.backbones.base import FrozenBackbone

        return FrozenBackbone
    raise AttributeError(f"module 'embodied_aux.backbones' has no attribute {name!r}")

__all__ = ["BACKBONES", "BackboneSpec", "FrozenBackbone", "backbone_out_channels", "batch_features", "build_backbone",
           "feature_source", "normalize_backbone_args", "resolve_backbone"]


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


def normalize_backbone_args(name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``args`` with the backbone's defaults filled in, so that two spellings of one backbone compare
    equal (``{}`` and ``{"channels": 128, "seed": 0}`` for ``random_conv``); checked like `build_backbone`.

    >>> normalize_backbone_args("random_conv", {"channels": 64})
    {'channels': 64, 'seed': 0}
    """
    import importlib

    if name not in BACKBONES:
        raise UserError(f"unknown backbone {name!r} (available: {', '.join(BACKBONES)})")
    args = dict(args or {})
    _check_args(name, args)
    module, cls = _SIGNATURES[name]
    params = inspect.signature(getattr(importlib.import_module(module), cls).__init__).parameters
    out = {k: p.default for k, p in params.items() if k != "self" and p.default is not inspect.Parameter.empty}
    out.update(args)
    return out


def feature_source(name: str | None, args: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The frame backbone whose features a module consumes, ``{"name", "args"}`` (args normalised):
    the backbone itself for a frame backbone, the recorded ``source`` for ``precomputed``, None if unknown.

    >>> feature_source("precomputed", {"channels": 8, "source": {"name": "random_conv", "args": {}}})
    {'name': 'random_conv', 'args': {'channels': 128, 'seed': 0}}
    """
    name = name or "random_conv"
    args = dict(args or {})
    if name == "precomputed":
        src = args.get("source")
        if not isinstance(src, Mapping) or src.get("name") not in FRAME_BACKBONES:
            return None
        return {"name": src["name"], "args": normalize_backbone_args(src["name"], src.get("args"))}
    return {"name": name, "args": normalize_backbone_args(name, args)}


def _describe(source: Mapping[str, Any] | None) -> str:
    if not source:
        return "an unknown backbone"
    return f"{source.get('name')} {json.dumps(source.get('args') or {}, sort_keys=True)}"


def resolve_backbone(dataset_info: Mapping[str, Any], name: str | None = None, args: Mapping[str, Any] | None = None,
                     option: str = "--model.backbone") -> BackboneSpec:
    """Pick or check the backbone for a dataset (its ``dataset.json`` as a dict).

    ``name=None`` picks the default: ``random_conv`` for frame datasets, ``precomputed`` for
    feature datasets. A frame dataset with ``precomputed`` is a `UserError` naming ``option``.

    On a feature dataset the backbone is a fact of the data (``dataset.json``'s ``backbone``), so:

    - ``None`` or ``precomputed`` gives ``precomputed`` with the dataset's channels and, as its
      ``source``, the backbone that made the features; ``args`` meant for a frame backbone (a config's
      ``{channels: 128, seed: 0}`` for ``random_conv``) are ignored: they do not follow the user
      onto a feature dataset. Only an explicit ``precomputed`` ``channels`` is checked.
    - the frame backbone that made the features, with the same arguments (defaults filled in),
      also gives ``precomputed``: "this backbone, read from its cache". Another backbone, or other
      arguments, is a `UserError` that says what made the features.

    >>> resolve_backbone({"storage": "features", "feature_shape": [64, 7, 7]}).out_channels
    64
    >>> resolve_backbone({"storage": "frames", "frame_shape": [64, 64, 3]}, "random_conv", {"channels": 32})
    BackboneSpec(name='random_conv', args={'channels': 32}, out_channels=32)
    >>> feats = {"storage": "features", "feature_shape": [128, 7, 7], "backbone": {"name": "random_conv", "args": {"channels": 128, "seed": 0}}}
    >>> resolve_backbone(feats, "random_conv").args["source"]["name"]
    'random_conv'
    """
    args = dict(args or {})
    storage = dataset_info.get("storage", "frames")
    if storage == "features":
        shape = dataset_info.get("feature_shape")
        if not shape or len(shape) != 3:
            raise UserError(f"dataset.json: storage is 'features' but feature_shape is {shape!r} (expected [C, 7, 7])")
        channels = int(shape[0])
        recorded = dataset_info.get("backbone") or None
        source = None
        if isinstance(recorded, Mapping) and recorded.get("name") in FRAME_BACKBONES:
            try:
                source = {"name": recorded["name"], "args": normalize_backbone_args(recorded["name"], recorded.get("args"))}
            except UserError:  # made by another version's arguments: keep it as recorded
                source = {"name": recorded["name"], "args": dict(recorded.get("args") or {})}
        made_by = _describe(source) if source else (recorded or {}).get("name", "an unknown backbone")
        if name not in (None, "precomputed"):
            if name not in BACKBONES:
                raise UserError(f"unknown backbone {name!r} (available: {', '.join(BACKBONES)})")
            wanted = {"name": name, "args": normalize_backbone_args(name, args)}
            if source is None or wanted != source:
                raise UserError(f"{option}={name}: this dataset holds precomputed features (made with {made_by}), not frames "
                                f"nor features of {_describe(wanted)}; use {option}=precomputed (or leave it unset)")
        elif name == "precomputed":
            if args.get("channels") not in (None, channels):
                raise UserError(f"{option}=precomputed: channels={args['channels']} but the dataset's features have {channels}")
            wanted = feature_source("precomputed", args)
            if wanted is not None and source is not None and wanted != source:
                raise UserError(f"{option}=precomputed: trained on features of {_describe(wanted)}, but this dataset's "
                                f"features were made with {made_by}")
        out: dict[str, Any] = {"channels": channels}
        if source is not None:
            out["source"] = source
        return BackboneSpec("precomputed", out, channels)
    if storage != "frames":
        raise UserError(f"dataset.json: unknown storage {storage!r} (expected 'frames' or 'features')")
    name = name or "random_conv"
    if name == "precomputed":
        raise UserError(f"{option}=precomputed: this dataset holds frames, not features; choose one of "
                        f"{', '.join(FRAME_BACKBONES)} or make a feature dataset with 'embodied-aux embed'")
    return BackboneSpec(name, args, backbone_out_channels(name, **args))
