"""Public API for pretraining objectives: the `AuxLoss` base class and the plugin registry.

Plugins import only from here and from :mod:`embodied_aux.models` (and the data schema).
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    **{n: "embodied_aux.losses.anchors" for n in ("AnchorSample", "anchor_mean", "check_anchor_fraction", "sample_anchors")},
    **{n: "embodied_aux.losses.base" for n in ("AgentDims", "AuxLoss", "action_cross_entropy", "check_range", "masked_mean")},
    **{n: "embodied_aux.losses.registry" for n in ("ENTRY_POINT_GROUP", "AUTOLOAD_ENV", "LossEntry", "PluginError", "create_loss",
                                                   "discover_losses", "get_loss_class", "register_loss")},
}


def __getattr__(name: str) -> Any:
    """The public names, imported when first used: listing the installed objectives (entry-point
    metadata) or checking ``--loss`` needs no torch."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'embodied_aux.losses' has no attribute {name!r}")


__all__ = [
    "AUTOLOAD_ENV",
    "AgentDims",
    "AnchorSample",
    "AuxLoss",
    "ENTRY_POINT_GROUP",
    "LossEntry",
    "PluginError",
    "action_cross_entropy",
    "anchor_mean",
    "check_anchor_fraction",
    "check_range",
    "create_loss",
    "discover_losses",
    "get_loss_class",
    "masked_mean",
    "register_loss",
    "sample_anchors",
]
